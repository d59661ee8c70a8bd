"""Helpers shared by the writers: atomic writes and the point source of a writer call."""

from __future__ import annotations

from typing import Any

import numpy as np

from railcert.harness.errors import RailcertError
from railcert.harness.fileio import atomic_write_bytes  # noqa: F401  (re-exported for the writers)

from ..frame import POINT_DTYPE, LidarFrame

__all__ = ["atomic_write_bytes", "points_of", "LidarIOError"]


class LidarIOError(RailcertError, ValueError):
    """A point-cloud file cannot be read or written as asked; the message names file and field."""


def points_of(source: Any) -> np.ndarray:
    """The structured points of a :class:`LidarFrame` or a POINT_DTYPE array."""
    points = source.points if isinstance(source, LidarFrame) else np.asarray(source)
    if points.dtype != POINT_DTYPE:
        raise LidarIOError(f"expected a LidarFrame or an array of POINT_DTYPE, got dtype {points.dtype}")
    return points
