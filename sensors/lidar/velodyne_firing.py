"""The Velodyne firing table: every pulse of one rotation in scan-line order (thesis §6.3.1, §6.4.1).

Geometry, firing pattern and timing are described in the module docstring of
:mod:`railcert.sensors.lidar.velodyne`; the per-spec constants are computed
once (:func:`_geometry`, cached) and shared read-only by :func:`fire` and
:func:`railcert.sensors.lidar.velodyne.simulate`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from railcert.sensors.range import simulation_blocks
from railcert.sensors.range.firing import ScanTable, firing_order, readonly

from .scan import ScanTables, columns_f32
from .velodyne_model import LidarSpecError, VelodyneSpec

__all__ = ["FiringTable", "fire"]

# ---------------------------------------------------------------------------------------------
# Firing table
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Geometry(ScanTables):
    """Everything about a rotation that depends on the spec only (cached per spec): the fused kernels'
    :class:`~railcert.sensors.lidar.scan.ScanTables` and the general path's own."""

    laser_id: np.ndarray  # (N,) int16, scan-line order
    sequence_index: np.ndarray  # (N,) int32
    azimuth_rad: np.ndarray  # (N,) float64
    yaw_rad: np.ndarray  # (N,) float64
    pitch_rad: np.ndarray  # (N,) float64
    origin: np.ndarray  # (N, 3) float64
    direction: np.ndarray  # (N, 3) float64
    firing_order: np.ndarray  # (N,) intp: scan-line index of the k-th pulse in firing order
    sequence_block: np.ndarray  # (S,) int32
    block_start_offset_s: np.ndarray  # (B,)


@functools.lru_cache(maxsize=4)
def _geometry(spec: VelodyneSpec) -> _Geometry:
    cal = spec.calibration
    n_lasers, n_seq = spec.num_lasers, spec.firings_per_rotation
    lasers = np.arange(n_lasers)
    seq_offset = np.arange(n_seq) / spec.firing_rate_hz
    if spec.sector_deg is not None:
        # keep the sequences whose encoder yaw (REP 103: -azimuth) lies in the sector
        encoder = np.mod(spec.start_azimuth_rad + 2.0 * math.pi * spec.rate_hz * seq_offset, 2.0 * math.pi)
        encoder_yaw_deg = np.degrees(-np.angle(np.exp(1j * encoder)))
        low, high = spec.sector_deg
        seq_offset = seq_offset[(encoder_yaw_deg >= low) & (encoder_yaw_deg <= high)]
        n_seq = len(seq_offset)
        if n_seq == 0:
            raise LidarSpecError(f"option 'sector_deg' = {spec.sector_deg!r} contains no firing sequence")
    laser_offset = np.asarray(spec.laser_firing_offset_s)
    time_ls = laser_offset[:, None] + seq_offset[None, :]  # (L, S)
    azimuth = np.mod(spec.start_azimuth_rad + 2.0 * math.pi * spec.rate_hz * time_ls, 2.0 * math.pi)
    theta = azimuth - cal.rot_correction_rad[:, None]
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    v = cal.vert_correction_rad[:, None]
    cos_v, sin_v = np.cos(v), np.sin(v)
    direction = np.stack(np.broadcast_arrays(cos_v * cos_t, -cos_v * sin_t, sin_v), axis=-1)  # (L, S, 3)
    vo = cal.vert_offset_correction_m[:, None]
    ho = cal.horiz_offset_correction_m[:, None]
    origin = np.stack(
        np.broadcast_arrays(-vo * sin_v * cos_t + ho * sin_t, vo * sin_v * sin_t + ho * cos_t, vo * cos_v), axis=-1
    )
    has_offsets = bool(np.any(cal.vert_offset_correction_m != 0) or np.any(cal.horiz_offset_correction_m != 0))
    yaw = -np.angle(np.exp(1j * theta))  # wrap theta to (-pi, pi], then REP 103 sign
    yaw = np.where(yaw <= -math.pi, yaw + 2 * math.pi, yaw)
    n = n_lasers * n_seq
    laser_id = np.repeat(lasers, n_seq).astype(np.int16)
    sequence_index = np.tile(np.arange(n_seq, dtype=np.int32), n_lasers)
    time_flat = time_ls.reshape(n)
    order, scanline_position = firing_order(laser_id, time_flat)
    # laser offsets lie in [0, 1 / firing_rate_hz) (VelodyneSpec validates it), so firing order is
    # sequence-major: sequence j occupies firing positions [j L, (j + 1) L) (time slicing relies on it)
    assert np.array_equal(sequence_index[order], np.repeat(np.arange(n_seq, dtype=np.int32), n_lasers))
    sequence_block, block_start, block_pose = simulation_blocks(
        seq_offset, period_s=spec.rotation_period_s, interval_s=spec.simulation_interval_s,
        pose_sample=spec.pose_sample)
    block_index = np.tile(sequence_block, n_lasers)
    u32 = tuple(np.ascontiguousarray(direction[..., k], dtype=np.float32) for k in range(3))
    o32 = tuple(np.ascontiguousarray(origin[..., k], dtype=np.float32) for k in range(3)) if has_offsets else ()
    geo = _Geometry(
        n_lasers=n_lasers,
        n_sequences=n_seq,
        laser_id=laser_id,
        sequence_index=sequence_index,
        time_offset_s=time_flat.copy(),
        azimuth_rad=azimuth.reshape(n).copy(),
        yaw_rad=yaw.reshape(n).copy(),
        pitch_rad=np.repeat(cal.vert_correction_rad, n_seq),
        origin=origin.reshape(n, 3).copy(),
        direction=direction.reshape(n, 3).copy(),
        has_offsets=has_offsets,
        u_components=u32,
        o_components=o32,
        firing_order=order,
        scanline_position=scanline_position,
        sequence_block=sequence_block,
        block_index=block_index,
        block_start_offset_s=block_start,
        block_pose_offset_s=block_pose,
        f_time_offset_s=time_flat[order],
        f_yaw32=yaw.reshape(n)[order].astype(np.float32),
        f_pitch32=np.repeat(cal.vert_correction_rad, n_seq)[order].astype(np.float32),
        f_laser_id=laser_id[order].astype(np.uint16),
        f_direction32=columns_f32(direction.reshape(n, 3)[order]),
        f_origin32=columns_f32(origin.reshape(n, 3)[order]) if has_offsets else (),
        f_block_index=block_index[order].astype(np.int32),
    )
    readonly(
        geo.laser_id, geo.sequence_index, geo.time_offset_s, geo.azimuth_rad, geo.yaw_rad, geo.pitch_rad,
        geo.origin, geo.direction, geo.firing_order, geo.scanline_position, geo.sequence_block, geo.block_index,
        geo.block_start_offset_s, geo.block_pose_offset_s, geo.f_time_offset_s, geo.f_yaw32, geo.f_pitch32,
        geo.f_laser_id, geo.f_block_index, *geo.f_direction32, *geo.f_origin32,
        *geo.u_components, *geo.o_components,
    )
    return geo


@dataclass(frozen=True, eq=False)
class FiringTable(ScanTable):
    """Every laser pulse of one rotation, in **scan-line order** (one laser's sweep contiguous).

    Ray ``i`` of the table is laser ``laser_id[i]``'s pulse number
    ``sequence_index[i]``; ``i = laser_id * n_sequences + sequence_index``.
    ``firing_order`` restores the true firing order: ``table.time_s[table.firing_order]``
    is non-decreasing (simultaneous pulses by ascending laser id).  The timing,
    directions and blocks are :class:`railcert.sensors.range.firing.ScanTable`'s
    (``time_offset_s < rotation_period_s``; ``pitch_rad`` is the laser's
    ``vert_correction``; ``origin_sensor`` the offset corrections).

    Attributes
    ----------
    n_lasers, n_sequences : int
        ``L`` and the firing sequences ``S`` per rotation; ``N = L * S`` rays.
    laser_id : ndarray of shape (N,), int16
    sequence_index : ndarray of shape (N,), int32
    azimuth_rad : ndarray of shape (N,), float64
        Encoder azimuth (rotor angle, clockwise from +x) at the firing, ``[0, 2 pi)``.
    """

    n_lasers: int
    n_sequences: int
    laser_id: np.ndarray
    sequence_index: np.ndarray
    azimuth_rad: np.ndarray


def fire(spec: VelodyneSpec, start_time_s: float = 0.0) -> FiringTable:
    """All pulses of the rotation that starts at ``start_time_s``.

    Parameters
    ----------
    spec : VelodyneSpec
    start_time_s : float
        Start of the rotation, s (the encoder azimuth is ``spec.start_azimuth_rad`` then).

    Returns
    -------
    FiringTable
        ``spec.points_per_rotation`` rays (those of the sector with ``sector_deg``) in scan-line order (arrays shared with
        a per-spec cache, read-only).
    """
    geo = _geometry(spec)
    return FiringTable.of_geometry(geo, start_time_s, error=LidarSpecError, n_lasers=geo.n_lasers,
                                   n_sequences=geo.n_sequences, laser_id=geo.laser_id,
                                   sequence_index=geo.sequence_index, azimuth_rad=geo.azimuth_rad,
                                   origin_sensor=geo.origin, direction_sensor=geo.direction)
