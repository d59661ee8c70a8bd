"""The first and the last step of every scanning LiDAR's ``simulate``: the checked scan request and its frame.

A Velodyne (:func:`railcert.sensors.lidar.velodyne.simulate`) and an Ibeo
(:func:`railcert.sensors.lidar.ibeo.simulate`) read their request the same
way (:func:`begin_scan`, or :func:`begin_scans` for several frames: the slice
of their scan units, the weather model, the instance's laser bias and the
blocks' poses, thesis §6.4.1) and put their
returns into a :class:`~railcert.sensors.lidar.frame.LidarFrame` the same way
(:func:`scan_frame`); in between they cast their own rays, on the general
numpy path or fused around the engine's trace
(:mod:`railcert.sensors.lidar.velodyne_fast`), which reads both scanners'
per-spec constants as :class:`ScanTables`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from railcert.harness.scene import SceneOptics
from railcert.sensors.range import FrameHeader, FrameRequest, check_slice, steps
from railcert.sensors.weather import WeatherModel

from .frame import LidarFrame

__all__ = ["ScanStart", "ScanTables", "begin_scan", "begin_scans", "scan_frame"]


@dataclass(frozen=True, eq=False)
class ScanTables:
    """A scanning LiDAR's per-ray constants that depend on its spec only (cached per spec, read-only).

    The rays of a scan are ``n_lasers`` units (a Velodyne's lasers, an Ibeo's active layers) that each fire
    ``n_sequences`` times (firing sequences, mirror steps).  **Scan-line order**: unit ``l``'s rays
    contiguous, ray ``i = l * n_sequences + s``; **firing order**: sequence-major (sequence ``s`` holds
    firing positions ``[s L, (s + 1) L)``), simultaneous rays by ascending unit.  The ``f_`` tables are in
    firing order, the rest in scan-line order.  What the fused kernels read
    (:mod:`railcert.sensors.lidar.velodyne_fast`); the Velodyne's geometry extends it
    (``velodyne_firing._Geometry``), the Ibeo's builds one (``ibeo_firing._scan_tables``).
    """

    n_lasers: int  # L
    n_sequences: int  # S
    time_offset_s: np.ndarray  # (N,) float64, N = L S: firing time after the scan start
    has_offsets: bool  # whether the rays leave from points off the sensor origin
    u_components: tuple  # 3 x (L, S) float32: the ray directions in the sensor frame
    o_components: tuple  # 3 x (L, S) float32: the ray origins in the sensor frame (empty without offsets)
    scanline_position: np.ndarray  # (N,) intp: firing position of scan-line ray i
    block_index: np.ndarray  # (N,) int32: simulation block (pose) of scan-line ray i
    block_pose_offset_s: np.ndarray  # (B,) the blocks' pose times after the scan start
    f_time_offset_s: np.ndarray  # (N,) float64
    f_yaw32: np.ndarray  # (N,) float32: the points' reported yaw
    f_pitch32: np.ndarray  # (N,) float32: the points' reported pitch
    f_laser_id: np.ndarray  # (N,) uint16: the points' laser_id (an Ibeo's physical layer)
    f_direction32: tuple  # 3 x (N,) float32: the points' direction from their origin (d u + o)
    f_origin32: tuple  # 3 x (N,) float32 (empty without offsets)
    f_block_index: np.ndarray  # (N,) int32


def columns_f32(xyz: np.ndarray) -> tuple:
    """The columns of ``xyz (N, 3)`` as three contiguous float32 arrays."""
    return tuple(np.ascontiguousarray(xyz[:, k], dtype=np.float32) for k in range(3))


@dataclass(frozen=True, eq=False)
class ScanStart:
    """One scan's request, checked (:func:`begin_scan`).

    Attributes
    ----------
    start_s : float
        Start of the scan, s.
    first, last : int
        The scan units simulated, ``first <= j < last`` (``request.part``).
    n_units : int
        Scan units of the whole scan.
    weather : WeatherModel or None
        None: no weather path.
    bias : ndarray of shape (L,)
        The instance's per-laser bias, m (zeros without noise).
    block_start_s, pose_times_s : ndarray of shape (B,)
        Start of each block and the time of its pose, s.
    poses : ndarray of shape (B, 4, 4)
        ``T_world_sensor`` of each block.
    """

    start_s: float
    first: int
    last: int
    n_units: int
    weather: WeatherModel | None
    bias: np.ndarray
    block_start_s: np.ndarray
    pose_times_s: np.ndarray
    poses: np.ndarray

    def object_times_s(self, ray_block: np.ndarray) -> np.ndarray:
        """The times the engine places moving objects at: each ray's block pose time.

        A block is one snapshot of the world (thesis §6.4.1): the sensor at its pose and every moving
        object at the same instant, as the thesis's simulation steps (Blender's frame updates) move the
        whole scene, so the engine poses an object once per block instead of once per firing time (issue 15:
        a person crossing ahead had cost 3.7x a standing one).  An object moving at ``v`` then sits at most
        ``v (interval / 2 + sequence duration)`` from where it is at a pulse's firing time with
        ``pose_sample="midpoint"`` (0.8 mm at 1.5 m/s and the default 1 ms interval; ``"start"``: ``v
        (interval + sequence duration)``), the bound the sensor's own pose has; ``simulation_interval_s =
        0`` (a block per firing sequence or mirror step) brings it to ``v`` times about one sequence.  The
        fused kernels pose them at the same times, as tables at ``pose_times_s`` read by each ray's block
        (:mod:`railcert.sensors.lidar.velodyne_fast`, ``FusedTrace.block_tables``).

        Parameters
        ----------
        ray_block : ndarray of shape (N,), int
            Each ray's block, in the order the rays are cast.

        Returns
        -------
        ndarray of shape (N,), float64
            ``pose_times_s[ray_block]``: the very times the sensor's pose function got.
        """
        return self.pose_times_s[ray_block]


def begin_scan(spec: Any, request: FrameRequest, sensor_pose_fn: Callable[[np.ndarray], np.ndarray], geo: Any, *,
               n_units: int, part: str, total: str, draw_bias: Callable[[Any, np.random.Generator], np.ndarray],
               error: type[Exception]) -> ScanStart:
    """Check a scan's request and evaluate its block poses.

    Parameters
    ----------
    spec : VelodyneSpec or IbeoSpec
    request : FrameRequest
    sensor_pose_fn : callable
        ``T_world_sensor`` at the blocks' pose times (B,) -> (B, 4, 4).
    geo : the sensor's cached geometry
        ``block_start_offset_s`` and ``block_pose_offset_s`` (B,) after the scan start.
    n_units : int
        Scan units (firing sequences, mirror steps) of the whole scan.
    part, total : str
        The slice's and the units' names in the message of a bad ``request.part``.
    draw_bias : callable
        ``draw_laser_bias(spec, rng_bias)`` of the sensor.
    error : type
        The sensor's error.

    Returns
    -------
    ScanStart
    """
    return begin_scans(spec, [request], sensor_pose_fn, geo, n_units=n_units, part=part, total=total,
                       draw_bias=draw_bias, error=error)[0]


def begin_scans(spec: Any, requests: Sequence[FrameRequest], sensor_pose_fn: Callable[[np.ndarray], np.ndarray],
                geo: Any, *, n_units: int, part: str, total: str,
                draw_bias: Callable[[Any, np.random.Generator], np.ndarray], error: type[Exception]) -> list[ScanStart]:
    """:func:`begin_scan` of each of ``requests`` (frames of one sensor instance), the block poses of all in one
    call of ``sensor_pose_fn``.

    Every request is checked before any pose is evaluated.  ``sensor_pose_fn`` gets the frames' pose times one
    frame after the other, ``(K B,)``: one call instead of K (issue 15: 0.7 ms less host work per batch of 16
    HDL-64E rotations, ``benchmarks/README.md``).  The poses are each frame's own as long as a pose depends
    on its own time only, as the world's trajectories and the failure plans' drift do: their numpy functions
    work element by element and give each entry the same bits at any array length (checked bit for bit on a
    straight running into a 150 m arc, ``sensors/lidar/tests/test_velodyne_fast.py``; the golden campaigns,
    whose open-loop frames go in batches, unchanged: ``tests/golden/regenerate.py --check``).

    Parameters
    ----------
    requests : sequence of FrameRequest
        One per frame.
    spec, sensor_pose_fn, geo, n_units, part, total, draw_bias, error : as :func:`begin_scan`

    Returns
    -------
    list of ScanStart
        In the order of ``requests``.
    """
    checked = []
    for request in requests:
        first, last = check_slice(request.part, n_units, name=part, total=total, error=error)
        weather = steps.weather_model_for(request.weather, request.rng, error=error)
        bias = steps.instance_bias(spec, request, draw_bias, error=error)
        checked.append((float(request.start_time_s), first, last, weather, bias))
    if not checked:
        return []
    pose_times = [start + geo.block_pose_offset_s for start, *_ in checked]
    n_blocks = len(geo.block_pose_offset_s)
    poses = steps.sensor_poses(sensor_pose_fn, np.concatenate(pose_times), error=error)
    return [ScanStart(start, first, last, n_units, weather, bias, start + geo.block_start_offset_s, times,
                      poses[k * n_blocks:(k + 1) * n_blocks])
            for k, ((start, first, last, weather, bias), times) in enumerate(zip(checked, pose_times))]


def scan_frame(spec: Any, scan: ScanStart, scene: SceneOptics, points: np.ndarray, *, block_index: np.ndarray,
               n_rays: int, n_no_hit: int, n_below_threshold: int,
               mirror_object_id: np.ndarray | None) -> LidarFrame:
    """The scan's frame: its returns (POINT_DTYPE records, firing order) with the blocks, counts and bias.

    ``sequence_range`` is ``(first, last, n_units)``, the slice's place in the
    scan, for :func:`railcert.sensors.lidar.merge.merge_frames`.
    """
    return LidarFrame(
        header=FrameHeader(sensor_model=spec.model, start_time_s=scan.start_s, pose_world=scan.poses,
                           pose_time_s=scan.pose_times_s, object_table=scene.object_table),
        points=points,
        block_index=block_index,
        block_start_time_s=scan.block_start_s,
        rotation_period_s=spec.rotation_period_s,
        n_rays=n_rays,
        n_no_hit=n_no_hit,
        n_below_threshold=n_below_threshold,
        laser_bias_m=scan.bias,
        mirror_object_id=mirror_object_id,
        sequence_range=(scan.first, scan.last, scan.n_units),
    )
