"""The firing table every scanning LiDAR builds: one scan's rays in scan-line order, their timing and blocks.

A Velodyne (:mod:`railcert.sensors.lidar.velodyne_firing`) and an Ibeo
(:mod:`railcert.sensors.lidar.ibeo_firing`) compute the spec-only constants
of a scan once (their cached ``_geometry``) and hand them out as a
:class:`ScanTable` subclass holding their own units (lasers and sequences,
layers and mirror steps) besides the fields here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from .errors import RangeSensorError

__all__ = ["ScanTable", "firing_order", "readonly"]


def readonly(*arrays: np.ndarray) -> None:
    """Mark the arrays of a cached geometry read-only (they are shared by every frame of the spec)."""
    for a in arrays:
        a.setflags(write=False)


def firing_order(unit_id: np.ndarray, time_offset_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Firing order of a scan's rays (N,) in scan-line order: by time, simultaneous ones by ascending unit id.

    Returns
    -------
    firing_order : ndarray of shape (N,), intp
        Scan-line indices of the rays in firing order.
    scanline_position : ndarray of shape (N,), intp
        Its inverse: the firing position of scan-line ray ``i``.
    """
    order = np.lexsort((unit_id, time_offset_s)).astype(np.intp)
    position = np.empty(len(order), dtype=np.intp)
    position[order] = np.arange(len(order), dtype=np.intp)
    return order, position


@dataclass(frozen=True, eq=False)
class ScanTable:
    """The rays of one scan in **scan-line order** (one unit's sweep contiguous), with their timing.

    ``time_s[firing_order]`` is non-decreasing (simultaneous rays by ascending laser or layer id).

    Attributes
    ----------
    start_time_s : float
        Start of the scan (rotation), s.
    time_offset_s : ndarray of shape (N,), float64
        Firing time after the scan start, s.
    yaw_rad, pitch_rad : ndarray of shape (N,), float64
        REP 103 azimuth, ``(-pi, pi]``, and elevation of the beam direction.
    origin_sensor : ndarray of shape (N, 3), float64
        Beam origin in the sensor frame, m.
    direction_sensor : ndarray of shape (N, 3), float64
        Unit beam direction in the sensor frame.
    block_index : ndarray of shape (N,), int32
        Simulation interval (thesis §6.4.1) of each ray.
    block_start_time_s, block_pose_time_s : ndarray of shape (B,), float64
        Start of each simulation interval and the time its sensor pose is evaluated, s.
    firing_order : ndarray of shape (N,), intp
        Scan-line indices of the rays in firing order.
    scanline_position : ndarray of shape (N,), intp
        Inverse of ``firing_order``: position in firing order of scan-line ray i.
    """

    start_time_s: float
    time_offset_s: np.ndarray
    yaw_rad: np.ndarray
    pitch_rad: np.ndarray
    origin_sensor: np.ndarray
    direction_sensor: np.ndarray
    block_index: np.ndarray
    block_start_time_s: np.ndarray
    block_pose_time_s: np.ndarray
    firing_order: np.ndarray
    scanline_position: np.ndarray

    @classmethod
    def of_geometry(cls, geo: Any, start_time_s: float, *, error: type[Exception] = RangeSensorError,
                    **fields: Any) -> Self:
        """The table of the scan starting at ``start_time_s`` (finite) from a sensor's cached geometry.

        ``geo`` holds the per-ray ``time_offset_s``, ``yaw_rad``, ``pitch_rad``,
        ``block_index``, ``firing_order``, ``scanline_position`` and the blocks'
        ``block_start_offset_s`` and ``block_pose_offset_s`` after the scan
        start; ``fields`` are the others (origins, directions, the sensor's units).
        """
        start = float(start_time_s)
        if not math.isfinite(start):
            raise error(f"start_time_s must be finite, got {start_time_s!r}")
        return cls(start_time_s=start, time_offset_s=geo.time_offset_s, yaw_rad=geo.yaw_rad, pitch_rad=geo.pitch_rad,
                   block_index=geo.block_index, block_start_time_s=start + geo.block_start_offset_s,
                   block_pose_time_s=start + geo.block_pose_offset_s, firing_order=geo.firing_order,
                   scanline_position=geo.scanline_position, **fields)

    def __len__(self) -> int:
        return len(self.time_offset_s)

    @property
    def time_s(self) -> np.ndarray:
        """Absolute firing time of each ray, ndarray of shape (N,) float64, s."""
        return self.start_time_s + self.time_offset_s
