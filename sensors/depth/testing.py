"""Helpers for the depth cameras' tests (analytic scenes are in :mod:`railcert.sensors.lidar.testing`).

Nothing here is used by the sensor models themselves.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from railcert.sensors.range.frame_header import same_array

from .frame import DepthFrame

__all__ = ["assert_same_frame", "numpy_and_fused_frames"]


def numpy_and_fused_frames(frame_of: Callable[[Any], DepthFrame], general: Any, fused: Any,
                           monkeypatch: Any) -> tuple[DepthFrame, DepthFrame]:
    """``frame_of(engine)`` on the numpy path (``general``, a ``fused=False`` engine) and on the fused one.

    The fused engine's ``cast`` is taken away for its frame (pytest's ``monkeypatch``), so that frame cannot go
    through the numpy rays.  Returns ``(numpy_frame, fused_frame)``.
    """
    expected = frame_of(general)
    with monkeypatch.context() as patch:
        patch.setattr(fused, "cast", None)
        got = frame_of(fused)
    return expected, got


def assert_same_frame(got: DepthFrame, expected: DepthFrame) -> None:
    """Assert two depth frames are the same: every image (``extras`` too) byte for byte with its dtype and
    shape, every other field equal, the header byte-wise (:meth:`~railcert.sensors.range.FrameHeader.differences`)."""
    assert not got.header.differences(expected.header), got.header.differences(expected.header)
    for field in dataclasses.fields(DepthFrame):
        if field.name in ("header", "extras"):
            continue
        mine, theirs = getattr(got, field.name), getattr(expected, field.name)
        assert same_array(mine, theirs) if hasattr(theirs, "dtype") else mine == theirs, field.name
    assert sorted(got.extras) == sorted(expected.extras)
    for name, image in expected.extras.items():
        assert same_array(got.extras[name], image), name
