"""The Ibeo LUX firing table: every beam of one scan off the rotating mirror (thesis §6.3.2, Figure 54).

The geometry (the 45 degree mirror, the Householder reflection, the
image rotation of the fan) and the timing are described in the module
docstring of :mod:`railcert.sensors.lidar.ibeo`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from railcert.harness.frames import rotation_rpy
from railcert.sensors.range import simulation_blocks
from railcert.sensors.range.firing import ScanTable, firing_order, readonly

from .ibeo_model import IbeoSpec, LidarSpecError, _step_angles_deg
from .scan import ScanTables, columns_f32

__all__ = ["mirror_normal", "reflect", "emitter_direction", "beam_direction", "IbeoFiringTable", "fire"]

#: Unit normal of the mirror at mirror angle 0: 45 degrees between +x and +z.
_N0 = np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0)

# ---------------------------------------------------------------------------------------------
# Mirror geometry
# ---------------------------------------------------------------------------------------------


def mirror_normal(mirror_angle_rad: float | np.ndarray) -> np.ndarray:
    """Unit normal of the 45 degree mirror at ``mirror_angle_rad``: ``R_z(alpha) (1, 0, 1) / sqrt 2``.

    Parameters
    ----------
    mirror_angle_rad : float or ndarray

    Returns
    -------
    ndarray of shape ``np.shape(mirror_angle_rad) + (3,)``
    """
    alpha = np.asarray(mirror_angle_rad, dtype=np.float64)
    return rotation_rpy(0.0, 0.0, alpha) @ _N0


def reflect(directions: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Householder reflection ``d - 2 (d . n) n`` of directions at mirror normals (broadcasting, last axis 3)."""
    d = np.asarray(directions, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    return d - 2.0 * np.sum(d * n, axis=-1, keepdims=True) * n


def emitter_direction(pitch_rad: float | np.ndarray, d_yaw_rad: float | np.ndarray = 0.0) -> np.ndarray:
    """Fixed direction of an emitter whose beam leaves at ``(yaw d_yaw, pitch)`` in the mirror's initial position.

    ``H(n(0)) R_z(d_yaw) R_y(-pitch) x``: for ``d_yaw = 0`` this is ``(-sin p, 0, -cos p)``,
    pointing down at the mirror.  ``d_yaw`` (and a pitch offset) place sub-rays across the beam footprint.

    Returns
    -------
    ndarray of shape broadcast(pitch, d_yaw) + (3,)
    """
    pitch = np.asarray(pitch_rad, dtype=np.float64)
    d_yaw = np.asarray(d_yaw_rad, dtype=np.float64)
    out_at_zero = rotation_rpy(0.0, -pitch, d_yaw)[..., :, 0]  # R @ (1, 0, 0)
    return reflect(out_at_zero, _N0)


def beam_direction(pitch_rad: float | np.ndarray, mirror_angle_rad: float | np.ndarray,
                   d_yaw_rad: float | np.ndarray = 0.0) -> np.ndarray:
    """Outgoing beam of the emitter of ``pitch_rad`` (see :func:`emitter_direction`) at ``mirror_angle_rad``.

    Parameters
    ----------
    pitch_rad, d_yaw_rad : float or ndarray
        Beam pitch (and yaw offset) at mirror angle 0.
    mirror_angle_rad : float or ndarray
        Broadcast against the others.

    Returns
    -------
    ndarray of shape broadcast(...) + (3,), unit vectors in the sensor frame
    """
    return reflect(emitter_direction(pitch_rad, d_yaw_rad), mirror_normal(mirror_angle_rad))


# ---------------------------------------------------------------------------------------------
# Firing table
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Geometry:
    """Everything about a scan that depends on the spec only (cached per spec)."""

    n_layers: int  # active layers L
    n_steps: int  # K
    n_subrays: int  # S
    mirror_angle_rad: np.ndarray  # (K,)
    step_time_offset_s: np.ndarray  # (K,)
    step_block: np.ndarray  # (K,) int32
    block_start_offset_s: np.ndarray  # (B,)
    block_pose_offset_s: np.ndarray  # (B,)
    layer_id: np.ndarray  # (N,) int16, scan-line order (N = L K)
    step_index: np.ndarray  # (N,) int32
    time_offset_s: np.ndarray  # (N,)
    direction: np.ndarray  # (N, 3) float64 beam axes
    subray_direction: np.ndarray  # (L, K, S, 3) float64
    subray_components: tuple  # 3 x (L, K, S) float32, contiguous (for the per-step rotation)
    yaw_rad: np.ndarray  # (N,)
    pitch_rad: np.ndarray  # (N,)
    block_index: np.ndarray  # (N,) int32
    firing_order: np.ndarray  # (N,) intp
    scanline_position: np.ndarray  # (N,) intp


def _subray_offsets_rad(spec: IbeoSpec) -> tuple[np.ndarray, np.ndarray]:
    """Yaw and pitch offsets (S,) of the sub-rays: cell centres of an n_h x n_v grid over the footprint."""
    n_h, n_v = spec.subray_grid
    div_h, div_v = np.radians(spec.beam_divergence_deg)
    h = ((np.arange(n_h) + 0.5) / n_h - 0.5) * div_h
    v = ((np.arange(n_v) + 0.5) / n_v - 0.5) * div_v
    dv, dh = np.meshgrid(v, h, indexing="ij")  # vertical outer, horizontal inner
    return dh.ravel(), dv.ravel()


@functools.lru_cache(maxsize=8)
def _geometry(spec: IbeoSpec) -> _Geometry:
    layers = np.asarray(spec.layer_ids)
    n_layers = len(layers)
    angles_deg = _step_angles_deg(spec)
    n_steps = len(angles_deg)
    alpha = np.radians(angles_deg)
    step_t = np.radians(angles_deg - spec.field_deg[0]) / (2.0 * math.pi * spec.rate_hz)
    # Directions: emitters (L, S) reflected at the mirror of each step (K) -> (L, K, S, 3).
    dh, dv = _subray_offsets_rad(spec)
    pitch0 = spec.layer_pitch_rad[layers]
    emitters = emitter_direction(pitch0[:, None] + dv[None, :], dh[None, :])  # (L, S, 3)
    normals = mirror_normal(alpha)  # (K, 3)
    dots = np.einsum("lsj,kj->lks", emitters, normals)
    sub = emitters[:, None, :, :] - 2.0 * dots[..., None] * normals[None, :, None, :]
    axis = reflect(emitter_direction(pitch0)[:, None, :], normals[None, :, :])  # (L, K, 3)
    n = n_layers * n_steps
    direction = axis.reshape(n, 3)
    yaw = np.arctan2(direction[:, 1], direction[:, 0])
    pitch = np.arcsin(np.clip(direction[:, 2], -1.0, 1.0))
    layer_id = np.repeat(layers, n_steps).astype(np.int16)
    step_index = np.tile(np.arange(n_steps, dtype=np.int32), n_layers)
    time_offset = step_t[step_index]
    order, scanline_position = firing_order(layer_id, time_offset)
    # Simulation intervals (blocks), as for the Velodyne: a step belongs to the interval holding it.
    step_block, block_start, block_pose = simulation_blocks(
        step_t, period_s=spec.rotation_period_s, interval_s=spec.simulation_interval_s, pose_sample=spec.pose_sample)
    geo = _Geometry(
        n_layers=n_layers, n_steps=n_steps, n_subrays=len(dh), mirror_angle_rad=alpha,
        step_time_offset_s=step_t, step_block=step_block, block_start_offset_s=block_start,
        block_pose_offset_s=block_pose, layer_id=layer_id, step_index=step_index, time_offset_s=time_offset,
        direction=direction, subray_direction=sub,
        subray_components=tuple(np.ascontiguousarray(sub[..., c], dtype=np.float32) for c in range(3)),
        yaw_rad=yaw, pitch_rad=pitch,
        block_index=step_block[step_index], firing_order=order, scanline_position=scanline_position,
    )
    readonly(
        geo.mirror_angle_rad, geo.step_time_offset_s, geo.step_block, geo.block_start_offset_s, geo.block_pose_offset_s,
        geo.layer_id, geo.step_index, geo.time_offset_s, geo.direction, geo.subray_direction,
        *geo.subray_components, geo.yaw_rad,
        geo.pitch_rad, geo.block_index, geo.firing_order, geo.scanline_position,
    )
    return geo


@functools.lru_cache(maxsize=8)
def _scan_tables(geo: _Geometry) -> ScanTables:
    """The fused kernels' tables of a scan whose beams are single rays (``n_subrays == 1``; keyed by the
    cached geometry itself): layers as the units, mirror steps as the sequences; the rays' directions the
    reflected emitters (``subray_components``, as :func:`railcert.sensors.lidar.ibeo._world_rays` casts
    them), the points' the beam axes (``direction``, as ``ibeo._records`` reports them), all from the mirror
    centre, the sensor origin."""
    if geo.n_subrays != 1:
        raise ValueError(f"the fused kernels cast one ray per beam; this scan has n_subrays={geo.n_subrays}")
    order = geo.firing_order
    tables = ScanTables(
        n_lasers=geo.n_layers, n_sequences=geo.n_steps, time_offset_s=geo.time_offset_s, has_offsets=False,
        u_components=tuple(np.ascontiguousarray(c.reshape(geo.n_layers, geo.n_steps)) for c in geo.subray_components),
        o_components=(), scanline_position=geo.scanline_position, block_index=geo.block_index,
        block_pose_offset_s=geo.block_pose_offset_s, f_time_offset_s=geo.time_offset_s[order],
        f_yaw32=geo.yaw_rad[order].astype(np.float32), f_pitch32=geo.pitch_rad[order].astype(np.float32),
        f_laser_id=geo.layer_id[order].astype(np.uint16), f_direction32=columns_f32(geo.direction[order]),
        f_origin32=(), f_block_index=geo.block_index[order].astype(np.int32))
    readonly(tables.f_time_offset_s, tables.f_yaw32, tables.f_pitch32, tables.f_laser_id, tables.f_block_index,
             *tables.u_components, *tables.f_direction32)
    return tables


@dataclass(frozen=True, eq=False)
class IbeoFiringTable(ScanTable):
    """Every beam of one scan, in **scan-line order** (one layer's sweep contiguous).

    Beam ``i`` is layer ``layer_id[i]`` at firing step ``step_index[i]``;
    ``i = j * n_steps + step`` for the j-th active layer.
    ``time_s[firing_order]`` is non-decreasing (simultaneous beams by ascending
    layer).  The timing, directions and blocks are
    :class:`railcert.sensors.range.firing.ScanTable`'s (``time_offset_s <
    sweep_duration_s``; the direction is the coupled beam axis, the origin the
    mirror centre, the sensor origin: zeros).

    Attributes
    ----------
    n_layers, n_steps, n_subrays : int
        Active layers, firing steps and sub-rays per beam.
    layer_id : ndarray of shape (N,), int16
        Physical layer 0..3 (0 = lowest).
    step_index : ndarray of shape (N,), int32
    mirror_angle_rad : ndarray of shape (N,)
        Mirror angle alpha at the firing (= yaw of the fan's centre).
    subray_direction_sensor : ndarray of shape (N, S, 3)
        Unit sub-ray directions across each beam's footprint (S = 1: the axis).
    """

    n_layers: int
    n_steps: int
    n_subrays: int
    layer_id: np.ndarray
    step_index: np.ndarray
    mirror_angle_rad: np.ndarray
    subray_direction_sensor: np.ndarray


def fire(spec: IbeoSpec, start_time_s: float = 0.0) -> IbeoFiringTable:
    """All beams of the scan that starts at ``start_time_s`` (mirror at the field's first edge then).

    Returns
    -------
    IbeoFiringTable
        ``spec.rays_per_scan`` beams in scan-line order (arrays shared with a per-spec cache, read-only).
    """
    geo = _geometry(spec)
    n = geo.n_layers * geo.n_steps
    return IbeoFiringTable.of_geometry(
        geo, start_time_s, error=LidarSpecError, n_layers=geo.n_layers, n_steps=geo.n_steps,
        n_subrays=geo.n_subrays, layer_id=geo.layer_id, step_index=geo.step_index,
        mirror_angle_rad=geo.mirror_angle_rad[geo.step_index], origin_sensor=np.zeros((n, 3)),
        direction_sensor=geo.direction, subray_direction_sensor=geo.subray_direction.reshape(n, geo.n_subrays, 3))
