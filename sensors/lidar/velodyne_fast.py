"""The common scanning-LiDAR frame in two Dr.Jit kernels around Mitsuba's trace (issue 15, thesis §6.3.1-6.4.1).

:func:`railcert.sensors.lidar.velodyne.simulate` and
:func:`railcert.sensors.lidar.ibeo.simulate` hand a frame here first
(:func:`simulate_fused`); a frame this module cannot simulate returns None and
takes the sensor's general numpy path, which stays the reference.  The fused
frame is the general path's, byte for byte (``points.tobytes()``, the block
indices, the counts; ``sensors/lidar/tests/test_velodyne_fast.py`` and
``test_ibeo_fast.py``): the same float32 operations in the same order, on the
same per-spec constants (the scan's :class:`~railcert.sensors.lidar.scan.ScanTables`:
:func:`railcert.sensors.lidar.velodyne_firing._geometry`, or an Ibeo's
``ibeo_firing._scan_tables`` with its layers as the lasers and its mirror
steps as the firing sequences; no transcendental function is evaluated
here), and the same noise: the counter-based normals of
:mod:`railcert.sensors.range.streams`, whose numpy and Dr.Jit twins give the same bits.
(The module keeps the name it had when only the Velodyne used it.)

When it applies
---------------
The engine's :meth:`~railcert.sensors.engines.mitsuba_engine.MitsubaEngine.fused_trace`
hook is there (Mitsuba's ``llvm_ad_rgb`` variant, not switched off by
``make_engine("mitsuba", ..., fused=False)``) and the frame is a plain one: no
weather (``request.weather`` None), no active mirror, no textured material,
``incidence_cosine`` off, each ray's hard return (a Velodyne's ``return_mode``
"strongest" or "last" in clear air; an Ibeo's first echo of single-ray beams,
its range not quantised), and every object id the engine can report inside
the scene's tables.  Moving sensors (a block pose per ``simulation_interval_s``), the
forward sector (``sector_deg``), time slices (``request.part``), noise on or
off and moving actors (placed at each ray's block pose time by the engine's own
kernels, as in its ``cast``) are all fused; the campaign's default rig frame
(``railcert.harness.scan.scan_case``) is one.

The kernels
-----------
1. Over the slice's rays in scan-line order's packets (coherent for Embree; a
   whole frame's packets in tiles, :func:`_lane_order`): the ray of
   laser ``l``, sequence ``s`` in the world, ``d_r = (R_r0 u_x + R_r1 u_y) +
   R_r2 u_z`` and ``o_r = ((R_r0 o_x + R_r1 o_y) + R_r2 o_z) + t_r`` with the
   block pose ``[R | t]`` in float32 (as ``velodyne._world_rays``), the trace
   (``scene.ray_intersect_preliminary``, ``coherent=True``), the hit's object
   id, eq. 6.1 (:func:`railcert.sensors.lidar.velodyne_model.detected` in
   float32: ``d < d_lower and rho > 0``, or ``d_lower <= d <= max_range and
   rho >= r_lower + slope (d - d_lower)``, and ``d >= min_range_m``), all
   scattered to the ray's firing position.
2. One exclusive prefix sum over the firing positions of a 64-bit word that
   counts the return (low half) and the hit (high half): each return's slot
   among the returns, in firing order, and both totals.
3. Traced and launched before the totals are read (its tracing overlaps
   kernel 1 on the cores), over the firing positions again: eq. 6.2
   (``dist_noisy = (eps_bias_i + dist) + sigma_ray z``, ``z`` the ray's normal from the frame's noise key and
   its firing position, :func:`railcert.sensors.range.streams.normals_dr`, the
   same bits as the general path's numpy :func:`~railcert.sensors.range.streams.normals`) and
   the 16 words of each return's 64-byte ``POINT_DTYPE`` record
   (:mod:`railcert.sensors.lidar.frame`), one packet store per record at its
   slot in one uint32 buffer with room for every ray, whose first M records
   (M returns) numpy views as ``POINT_DTYPE``.
4. One lane: the last firing position's prefix and counts, added (both totals),
   the one value numpy reads before viewing the records.

The per-spec tables (directions and origins in scan-line and firing order,
firing positions, blocks, times, angles, laser ids) are copied into Dr.Jit
once per spec and engine variant (:func:`_tables`).  Values that change per
frame (the start time, the slice) enter the kernels as opaque arrays, so
the kernels compile once per spec.

Set-up per frame (issue 15: the serial Python before kernel 1 runs).  The
scene's per-object tables (eq. 6.1's reflectivity, the records' object words)
and the instance's laser bias are made into Dr.Jit arrays once per content
(:func:`~railcert.sensors.range.device.device_array_by_content`: keyed by their bytes, so a scene or bias with other
values gets its own), the spec's constants once per value
(:func:`~railcert.sensors.range.device.opaque_constant`), and the block poses go to Dr.Jit in one float32 cast
(:func:`~railcert.sensors.range.device.pose_rows_dr`); only the poses, the start time and the noise key
are new each frame.  The shared part comes from one lookup keyed by all it is made of
(:func:`_shared_inputs`), not a lookup per table and constant.

Replayed, not traced (issue 15).  Without ``stage_s`` the kernels run
under ``dr.freeze`` (:func:`_replayed`): the frame's every Dr.Jit value is
an input (:class:`_FrameInputs`: the tables, the poses, the opaque scalars
and the engine's scenes with their lookups,
:attr:`~railcert.sensors.engines.mitsuba_engine.FusedTrace.groups`; with
moving actors also their scenes and each one's pose table at the frame's
block pose times, ``FusedTrace.block_scenes`` and ``block_tables``, read
by each ray's block in kernel 1: ``FusedTrace.trace_blocks``), so
later frames launch the recorded kernels without running this module's
Python again.  A scene is keyed by its identity: each case's engine
records twice (its first frame, and once more when Mitsuba swaps a scene
variable after it), then replays; :data:`~railcert.sensors.range.device.MAX_RECORDINGS` are kept.
Measured per sector frame on one Dr.Jit thread: 0.25-0.45 ms less serial
Python (the replay still traverses the scenes, ~0.23 ms), 2 % of a
campaign's simulation time (benchmarks/README.md).  A replay traverses
every Mitsuba shape of the scenes it takes as inputs, 25-35 us each, so the
engine makes each of its static scenes one mesh of all its instances
(``MitsubaEngine._group``; a line of trackside trees was 92 shapes, about 3
ms per replay).  A moving actor's poses are its pose function's at the
blocks' pose times, in numpy per frame (or once for a batch's frames), the
kernels replayed as for a static scene (until 2026-12-25 such frames were
traced each time).

Batches (issue 15).  :func:`simulate_fused_batch` runs the kernels once for
K whole frames of one sensor instance (an open-loop case's next frames:
``railcert.harness.runner.FRAME_BATCH``): the per-spec tables tiled K times
(frame ``k``'s blocks and firing positions offset by ``k B`` and ``k N``, so
the kernels read them lane by lane, as for one frame), the K frames' block
poses one after the other, their start times and noise keys as arrays read
by frame index, and one prefix sum over all ``K N`` lanes, so frame ``k``'s
returns are the ``k``-th run of the records.  Every lane computes what the
frame's own launch computes (whole packets per frame: ``N`` is a multiple
of 16), so each frame is :func:`simulate_fused`'s byte for byte; what the
batch saves is the serial host work and the launches per frame (~1 ms of a
~5.5 ms sector frame on one Dr.Jit thread).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from railcert.harness.scene import SceneOptics
from railcert.sensors.range import steps, streams
from railcert.sensors.range.device import (
    device_array,
    device_array_by_content,
    frozen_kernel,
    kept_by_key,
    opaque_constant,
    opaque_index,
    own_device_array,
    pose_rows_dr,
)

from .frame import POINT_DTYPE, LidarFrame, ReturnKind
from .ibeo_model import IbeoSpec
from .scan import ScanStart, ScanTables, scan_frame
from .velodyne_model import VelodyneSpec

__all__ = ["simulate_fused", "simulate_fused_batch", "simulate_in_batches", "fusable", "MAX_BATCH_RAYS"]


def _word(name: str) -> int:
    """The 32-bit word of a 64-byte POINT_DTYPE record that holds field ``name``."""
    return POINT_DTYPE.fields[name][1] // 4


#: Record words (POINT_DTYPE's own offsets); laser id and class share one word, colour and kind another.
_W_TIME, _W_YAW, _W_PITCH = _word("timestamp_s"), _word("yaw_rad"), _word("pitch_rad")
_W_D, _W_ND, _W_OBJ, _W_INT = _word("distance_m"), _word("distance_noisy_m"), _word("object_id"), _word("intensity")
_W_CLEAN = tuple(_word(f"{a}_m") for a in "xyz")
_W_NOISY = tuple(_word(f"{a}_noisy_m") for a in "xyz")
_W_LASER, _W_COLOUR = _word("laser_id"), _word("r")
assert POINT_DTYPE.itemsize == 64 and _word("semantic_class") == _W_LASER and POINT_DTYPE.fields[
    "semantic_class"][1] % 4 == 2 and POINT_DTYPE.fields["laser_id"][1] % 4 == 0 and all(
    _word(n) == _W_COLOUR for n in ("g", "b", "return_kind")) and POINT_DTYPE.fields["return_kind"][1] % 4 == 3, (
    "simulate_fused writes POINT_DTYPE records word-wise; keep its word map in step with sensors/lidar/frame.py")


#: Return modes whose clear-air frame is the hard return of each ray (velodyne_model.RETURN_MODES today).
_RETURN_MODES = ("strongest", "last")


def fusable(spec: VelodyneSpec | IbeoSpec, engine: Any, scene: SceneOptics, scan: ScanStart) -> Any:
    """The engine's fused-trace hook when this frame can be simulated fused (module docstring), else None.

    The hook must lend its scenes as kernel inputs (``trace_groups``, or ``trace_blocks`` with moving actors),
    so that ``dr.freeze`` may replay the kernels (:func:`_replayed`).
    """
    if scan.weather is not None or not _hard_returns(spec):
        return None
    hook = steps.fused_trace(engine, scene)  # no mirrors, no textures, object ids in the tables
    if hook is None or (hook.trace_groups is None and hook.trace_blocks is None):
        return None
    return hook


def _hard_returns(spec: VelodyneSpec | IbeoSpec) -> bool:
    """Whether the spec's clear-air frame is what the kernels write: each ray's hard return, eq. 6.1 on the
    object's reflectivity (no incidence cosine), which is also its intensity, the range unquantised."""
    if spec.incidence_cosine:
        return False
    if isinstance(spec, IbeoSpec):  # one ray per beam: the first echo is its hard return
        return spec.echo == "first" and spec.subray_grid == (1, 1) and not spec.quantize_range
    return spec.return_mode in _RETURN_MODES


def _min_range_m(spec: VelodyneSpec | IbeoSpec) -> float:
    # eq. 6.1's minimum range: the Velodyne's data sheet gives one, the Ibeo spec has none
    # (velodyne_model.detected reads it the same way)
    return getattr(spec, "min_range_m", 0.0)


@dataclass(frozen=True, eq=False)
class _Tables:
    """One spec's per-ray constants as Dr.Jit arrays of one variant (module docstring, "The kernels").

    Kernel 1's four tables are in its lane order: scan-line order for a slice (read by gather at the
    slice's scan-line indices), :func:`_lane_order` for whole frames (read lane by lane).
    """

    u: tuple  # 3 x (N,) Float, kernel 1's lane order
    o: tuple  # 3 x (N,) Float, kernel 1's lane order (empty without offsets)
    scanline_position: Any  # (N,) UInt32: firing position of lane i's ray
    block: Any  # (N,) UInt32: block of lane i's ray
    f_time_offset_s: Any  # (N,) Float64, firing order
    f_yaw: Any
    f_pitch: Any
    f_laser: Any  # (N,) UInt32
    f_u: tuple  # 3 x (N,) Float
    f_o: tuple
    f_block: Any  # (N,) Int32


#: Sequences per tile of kernel 1's lane order for whole frames (:func:`_lane_order`): a tile's firing
#: positions take 64 x 16 bytes per laser in kernel 1's two scatters (64 KB for the HDL-64E's 64 lasers),
#: so its scatters stay in a core's L2 cache (measured: 64 and 128 best, 32 and 256 less; benchmarks/README.md).
_TILE_SEQUENCES = 64
#: Lanes of the widest packet a kernel traces (AVX-512: 16 float32; the AVX2 target's 8 are halves of them).
#: A batch's frames are whole packets each, so no packet holds rays of two frames and every frame's rays are
#: traced in the packets of its own launch; :func:`_lane_order` moves whole packets.
_PACKET_LANES = 16


@functools.lru_cache(maxsize=8)
def _lane_order(n_lasers: int, n_sequences: int) -> np.ndarray:
    """Kernel 1's lanes for a whole frame: the scan-line index of the ray that lane ``i`` traces (issue 15).

    Scan-line order's packets (each :data:`_PACKET_LANES` consecutive scan-line rays: one laser's
    consecutive firings, or the end of one laser's and the start of the next where the sequences are not a
    multiple of 16; coherent for Embree) are kept whole and only reordered: tile by tile of
    :data:`_TILE_SEQUENCES` sequences (by a packet's first ray), laser by laser within a tile.  In scan-line
    order consecutive lanes scatter to firing positions ``n_lasers`` apart, so a frame's scatters to firing
    order touch every cache line of the two buffers once per laser; tile by tile they fill a tile's lines
    while they are cached (kernel 1 0.09-0.18x the raw cast less, benchmarks/README.md).  A packet holds the
    same rays as in scan-line order, so Embree traces it to the same hits, and the rest of kernel 1 works
    lane by lane: the frame's bytes do not change.  The last packet, partial when ``N`` is not a multiple of
    :data:`_PACKET_LANES`, stays last.

    Returns
    -------
    ndarray of shape (N,), intp
        A permutation of ``0 .. N - 1``, ``N = n_lasers * n_sequences`` (read-only).
    """
    n_rays = n_lasers * n_sequences
    n_packets = n_rays // _PACKET_LANES
    first = np.arange(n_packets) * _PACKET_LANES  # each whole packet's first scan-line index
    order = np.lexsort((first // n_sequences, (first % n_sequences) // _TILE_SEQUENCES))
    lanes = (order[:, None] * _PACKET_LANES + np.arange(_PACKET_LANES)).ravel()
    lanes = np.concatenate([lanes, np.arange(n_packets * _PACKET_LANES, n_rays)])
    lanes.setflags(write=False)  # cached: shared by every caller
    return lanes


def _tables(geo: ScanTables, m: Any, n_frames: int = 1, *, sliced: bool = False) -> _Tables:
    """The spec's tables for one frame (a slice's in scan-line order), or tiled for a batch of ``n_frames``
    (:func:`_tiled_tables`)."""
    return _one_frame_tables(geo, m, sliced) if n_frames == 1 else _tiled_tables(geo, m, n_frames)


@functools.lru_cache(maxsize=4)
def _one_frame_tables(geo: ScanTables, m: Any, sliced: bool) -> _Tables:
    # keyed by the cached geometry object itself (velodyne_firing._geometry, lru_cache per spec)
    return _make_tables(geo, m, 1, sliced)


@functools.lru_cache(maxsize=2)
def _tiled_tables(geo: ScanTables, m: Any, n_frames: int) -> _Tables:
    # two tiled sets (~50 bytes per ray and frame): a case's batches of FRAME_BATCH frames and its last batch
    return _make_tables(geo, m, n_frames, False)


def _make_tables(geo: ScanTables, m: Any, n_frames: int, sliced: bool) -> _Tables:
    """The spec's tables, each ``n_frames`` times over, frame after frame, with frame ``k``'s scan-line blocks
    and firing positions its own (``+ k B``, ``+ k N``), so a batch's kernels read them lane by lane as one
    frame's (gathering one frame's tables by ``j mod N`` cost kernel 3 ~0.4 ms more per sector frame).
    Kernel 1's tables in scan-line order for a slice, else in :func:`_lane_order`."""
    n_rays, n_blocks = len(geo.scanline_position), len(geo.block_pose_offset_s)
    lanes = slice(None) if sliced else _lane_order(geo.n_lasers, geo.n_sequences)

    def tiled(values: np.ndarray, step: int = 0) -> np.ndarray:
        if n_frames == 1:
            return values
        return (np.tile(values.ravel(), n_frames).reshape(n_frames, -1)
                + (np.arange(n_frames, dtype=values.dtype) * step)[:, None]).ravel()

    return _Tables(
        u=tuple(device_array(m.Float, tiled(c.ravel()[lanes])) for c in geo.u_components),
        o=tuple(device_array(m.Float, tiled(c.ravel()[lanes])) for c in geo.o_components),
        scanline_position=device_array(m.UInt32, tiled(geo.scanline_position.astype(np.uint32)[lanes], n_rays)),
        block=device_array(m.UInt32, tiled(geo.block_index.astype(np.uint32)[lanes], n_blocks)),
        f_time_offset_s=device_array(m.Float64, tiled(geo.f_time_offset_s)),
        f_yaw=device_array(m.Float, tiled(geo.f_yaw32)),
        f_pitch=device_array(m.Float, tiled(geo.f_pitch32)),
        f_laser=device_array(m.UInt32, tiled(geo.f_laser_id.astype(np.uint32))),
        f_u=tuple(device_array(m.Float, tiled(c)) for c in geo.f_direction32),
        f_o=tuple(device_array(m.Float, tiled(c)) for c in geo.f_origin32),
        f_block=device_array(m.Int32, tiled(geo.f_block_index)),
    )


def simulate_fused(spec: VelodyneSpec | IbeoSpec, geo: ScanTables, scan: ScanStart, engine: Any, *, scene: SceneOptics,
                   rng: np.random.Generator | None, stage_s: dict[str, float] | None = None) -> LidarFrame | None:
    """The frame of :func:`railcert.sensors.lidar.velodyne.simulate`, fused (module docstring), or None.

    Parameters
    ----------
    spec : VelodyneSpec or IbeoSpec
    geo : ScanTables
        The spec's cached tables (``velodyne_firing._geometry(spec)``, ``ibeo_firing._scan_tables(...)``).
    scan : ScanStart
        The checked request (:func:`railcert.sensors.lidar.scan.begin_scan`): slice, bias, block poses.
    engine : railcert.sensors.engines.Engine
    scene : SceneOptics
    rng : numpy.random.Generator or None
        The frame's noise stream (``request.rng``): one key (``streams.draw_key``) with noise on.
    stage_s : dict, optional
        Filled with each stage's wall time in seconds (``benchmarks/bench_lidar.py --stages``); the
        kernels are then traced anew (not replayed) and waited for after each stage, so the frame is
        slower than without it.

    Returns
    -------
    LidarFrame or None
        None when the frame needs the general path (:func:`fusable`).
    """
    hook = fusable(spec, engine, scene, scan)
    if hook is None:
        return None
    dr, m = hook.dr, hook.m
    clock = _StageClock(dr, stage_s)
    n_seq_s = scan.last - scan.first
    n_rays = geo.n_lasers * n_seq_s
    # eq. 6.2's key (the stream contract of FrameRequest.rng): the rays' normals follow from it in kernel 3
    noise_key = streams.draw_key(rng) if spec.noise else None
    shape = _Shape(dr=dr, m=m, n_rays=n_rays, sliced=n_seq_s != geo.n_sequences, has_offsets=geo.has_offsets,
                   noise=spec.noise, min_range=_min_range_m(spec) > 0, trace_groups=hook.trace_groups,
                   trace_blocks=hook.trace_blocks)
    inputs = _inputs(dr, m, spec, geo, [scan], scene, hook, [noise_key], sliced=shape.sliced)
    if stage_s is None:
        out, block, total = _replayed(dr)(shape, inputs)  # no Python tracing after a case's first frame
    else:
        out, block, total = _frame_kernels(shape, inputs, functools.partial(_trace, shape, inputs), clock)
    total = int(total.numpy()[0])  # waits for the kernels
    n_hit_any, n_returns = total >> 32, total & 0xFFFFFFFF
    points = out.numpy()[:16 * n_returns].view(POINT_DTYPE)
    block_index = block.numpy()[:n_returns]
    clock.lap("records (kernel 3)")
    return scan_frame(spec, scan, scene, points, block_index=block_index, n_rays=n_rays,
                      n_no_hit=n_rays - n_hit_any, n_below_threshold=n_hit_any - n_returns, mirror_object_id=None)


def simulate_fused_batch(spec: VelodyneSpec | IbeoSpec, geo: ScanTables, scans: Sequence[ScanStart], engine: Any, *,
                         scene: SceneOptics, rngs: Sequence[np.random.Generator | None]) -> list[LidarFrame] | None:
    """Several whole rotations (or sectors) of one sensor instance in one launch of the kernels (issue 15).

    The frames of :func:`simulate_fused`, byte for byte, for scans of the same spec, engine, scene and laser
    bias that differ in their start time, block poses and noise key: kernel 1 and kernel 3 run over the
    ``K N`` lanes of the K frames' rays (lane ``j``: frame ``k = j // N``, ray ``j - k N``), each lane
    computing what its frame's own launch computes, and one prefix sum gives every return its slot among
    the batch's returns, frame after frame, so frame ``k``'s records are the ``k``-th run of the buffer.
    What a batch saves is the serial host work and the launches per frame (~1 ms of a 5.5 ms sector frame
    on one thread; benchmarks/README.md), not kernel work.

    Parameters
    ----------
    spec, geo, engine, scene : as :func:`simulate_fused`
    scans : sequence of ScanStart
        Checked requests (:func:`railcert.sensors.lidar.scan.begin_scan`), two or more, each of the whole
        scan (no ``part``).
    rngs : sequence of numpy.random.Generator or None
        Each frame's noise stream (one key drawn from each with noise on, as :func:`simulate_fused` does).

    Returns
    -------
    list of LidarFrame, or None
        None (nothing drawn from ``rngs``) when the frames cannot be batched: any frame :func:`simulate_fused`
        would not fuse, a slice, laser biases that differ, or rays that do not fill whole packets; the caller
        then simulates them one by one.  Moving actors are batched:
        their poses at every frame's blocks, one call of each actor's pose function (:func:`_inputs`).
    """
    if len(scans) < 2:
        return None
    hook = fusable(spec, engine, scene, scans[0])
    n_rays = geo.n_lasers * geo.n_sequences
    if hook is None or n_rays % _PACKET_LANES:
        return None
    bias = scans[0].bias.tobytes()  # (the block poses' shapes begin_scan checked)
    if any(scan.weather is not None or scan.first != 0 or scan.last != geo.n_sequences
           or scan.bias.tobytes() != bias for scan in scans):
        return None
    dr, m = hook.dr, hook.m
    k_frames = len(scans)
    keys = [streams.draw_key(rng) for rng in rngs] if spec.noise else None
    shape = _Shape(dr=dr, m=m, n_rays=n_rays, sliced=False, has_offsets=geo.has_offsets, noise=spec.noise,
                   min_range=_min_range_m(spec) > 0, trace_groups=hook.trace_groups, n_frames=k_frames,
                   trace_blocks=hook.trace_blocks)
    inputs = _inputs(dr, m, spec, geo, scans, scene, hook, keys, sliced=shape.sliced)
    out, block, ends = _replayed(dr)(shape, inputs)
    ends = ends.numpy()  # waits for the kernels: each frame's running totals at its last lane
    words, blocks = out.numpy(), block.numpy()
    frames, returns_before, hits_before = [], 0, 0
    for scan, end in zip(scans, ends.tolist()):
        returns_after, hits_after = end & 0xFFFFFFFF, end >> 32
        n_returns, n_hit_any = returns_after - returns_before, hits_after - hits_before
        points = words[16 * returns_before:16 * returns_after].view(POINT_DTYPE)
        frames.append(scan_frame(spec, scan, scene, points, block_index=blocks[returns_before:returns_after],
                                 n_rays=n_rays, n_no_hit=n_rays - n_hit_any, n_below_threshold=n_hit_any - n_returns,
                                 mirror_object_id=None))
        returns_before, hits_before = returns_after, hits_after
    return frames


#: The most rays one launch of :func:`simulate_fused_batch` simulates (:func:`simulate_in_batches`): 16 full
#: rotations of the HDL-64E S2 at 10 Hz (133,312 rays each; the campaign rig's forward sectors, 44,416 rays, go
#: 16 at a time too; at 5 Hz, 8; an Ibeo LUX's 2,720-ray scans 16 at a time as well, the open loop's batch).  The
#: kernels' buffers grow with it (~140 bytes per ray): a person_on_track worker's peak resident memory rose
#: from 0.29 to 0.53 GiB with 16 sector frames per launch, a full-rotation rig's from 0.40 to 0.83 GiB (4 per
#: launch: 0.53 GiB, but 1-3 % slower per frame; 2026-12-24; railcert.harness.campaign.CASE_MEMORY_BYTES).
#: Larger batches go in launches whose sizes differ by one at most.
MAX_BATCH_RAYS = 16 * 133_312


def simulate_in_batches(spec: VelodyneSpec | IbeoSpec, geo: ScanTables, scans: Sequence[ScanStart],
                        requests: Sequence[Any], engine: Any, *, scene: SceneOptics,
                        one_by_one: Callable[[ScanStart, Any], LidarFrame]) -> list[LidarFrame]:
    """A scanning LiDAR's ``simulate_batch``: each of ``scans`` (begun from ``requests``), in their order.

    The whole scans in clear air (no ``part``, no weather) go through :func:`simulate_fused_batch` together,
    at most :data:`MAX_BATCH_RAYS` rays per launch, in launches whose sizes differ by one at most; every other
    frame, and every frame of a launch the batch does not apply to (nothing drawn from its stream), through
    ``one_by_one(scan, request)``, the sensor's frame of a begun scan.  Each frame is the one frame by frame
    gives, byte for byte (``sensors/lidar/tests/test_velodyne_fast.py``, ``test_ibeo_fast.py``).
    """
    whole = [k for k, request in enumerate(requests) if request.part is None and request.weather is None]
    most = max(1, MAX_BATCH_RAYS // (geo.n_lasers * geo.n_sequences))
    n_launches = max(1, -(-len(whole) // most))  # (none when every frame has weather: no launch)
    bounds = [len(whole) * k // n_launches for k in range(n_launches + 1)]  # sizes differ by one at most
    frames: list[LidarFrame | None] = [None] * len(requests)
    for first, end in zip(bounds, bounds[1:]):
        launch = whole[first:end]
        batch = simulate_fused_batch(spec, geo, [scans[k] for k in launch], engine, scene=scene,
                                     rngs=[requests[k].rng for k in launch]) if len(launch) > 1 else None
        for k, frame in zip(launch, batch or ()):
            frames[k] = frame
    return [frame if frame is not None else one_by_one(scan, request)
            for frame, scan, request in zip(frames, scans, requests)]


class _Shape(NamedTuple):
    """What decides the kernels' code besides their inputs' types (Python values: ``dr.freeze`` keys on them)."""

    dr: Any
    m: Any
    n_rays: int
    sliced: bool
    has_offsets: bool
    noise: bool
    min_range: bool
    trace_groups: Any
    n_frames: int = 1  # frames in one launch (simulate_fused_batch); 1: one frame
    trace_blocks: Any = None  # FusedTrace.trace_blocks with moving actors (then trace_groups is None)


@dataclass(frozen=True, eq=False)
class _FrameInputs:
    """Every Dr.Jit value the frame's kernels read (a PyTree: under ``dr.freeze`` a replay reads these, the
    current frame's, never a recorded frame's).  Opaque scalars: the kernels compile once per spec."""

    tab: _Tables
    poses: Any  # (16 B,) Float: the block poses, row-major (a batch: (16 K B,), frame after frame)
    reflectivity: Any  # (K,) Float per object
    object_words: Any  # (4 K,) UInt32 per object (_object_words)
    bias: Any  # (L,) Float per laser, or None without noise
    constants: dict  # eq. 6.1's and 6.2's constants by role (opaque_constant)
    first: Any  # UInt32: the slice's first sequence
    first_ray: Any  # UInt32: its first firing position
    n_seq_s: Any  # UInt32: the slice's sequences
    n_seq: Any  # UInt32: the spec's sequences
    start_s: Any  # Float64: the frame's start time (a batch: (K,), each frame's)
    noise_key: Any  # UInt64, or None without noise (a batch: (K,), each frame's)
    groups: tuple  # the engine's static scenes (FusedTrace.groups), or with moving actors its block_scenes
    tables: tuple = ()  # with moving actors: each one's pose table at the blocks' pose times (block_tables)


def _inputs(dr: Any, m: Any, spec: VelodyneSpec | IbeoSpec, geo: ScanTables, scans: Sequence[ScanStart],
            scene: SceneOptics, hook: Any, noise_keys: Sequence[np.uint64] | None, *, sliced: bool) -> _FrameInputs:
    """The frames' :class:`_FrameInputs` (the per-spec and per-content arrays are made once and reused).

    ``sliced`` is the kernels' :attr:`_Shape.sliced`: it decides the order of kernel 1's tables (:func:`_tables`).

    One scan: its start time and noise key as opaque scalars; a batch: as arrays of one entry per frame,
    and the block poses frame after frame.  With moving actors (``hook.trace_blocks``), their pose tables
    at every frame's block pose times, frame after frame (one call of each actor's pose function, as
    :func:`~railcert.sensors.lidar.scan.begin_scans` evaluates the sensor's), rows as kernel 1's blocks.
    """
    scan = scans[0]
    if len(scans) == 1:
        poses, start_s = pose_rows_dr(dr, m, scan.poses), dr.opaque(m.Float64, scan.start_s)
        noise_key = dr.opaque(m.UInt64, int(noise_keys[0])) if spec.noise else None
    else:
        poses = pose_rows_dr(dr, m, np.concatenate([s.poses for s in scans]))
        start_s = m.Float64(np.array([s.start_s for s in scans], dtype=np.float64))
        noise_key = m.UInt64(np.array(noise_keys, dtype=np.uint64)) if spec.noise else None
    if hook.trace_blocks is not None:
        groups = hook.block_scenes
        tables = hook.block_tables(np.concatenate([s.pose_times_s for s in scans]))
    else:
        groups, tables = hook.groups, ()
    return _FrameInputs(tab=_tables(geo, m, len(scans), sliced=sliced), poses=poses, start_s=start_s,
                        noise_key=noise_key, groups=groups, tables=tables,
                        **_shared_inputs(dr, m, spec, geo, scan, scene))


def _trace(shape: _Shape, inputs: _FrameInputs, ray: Any, block: Any) -> tuple[Any, Any]:
    """Kernel 1's trace of ``ray`` from the inputs alone: the static scenes (``trace_groups``), or with moving
    actors those and each actor posed by row ``block`` (the ray's block) of its table (``trace_blocks``)."""
    if shape.trace_blocks is not None:
        return shape.trace_blocks(shape.dr, shape.m, inputs.groups, inputs.tables, ray, block)
    return shape.trace_groups(shape.dr, shape.m, inputs.groups, ray)


def _shared_inputs(dr: Any, m: Any, spec: VelodyneSpec | IbeoSpec, geo: ScanTables, scan: ScanStart,
                   scene: SceneOptics) -> dict[str, Any]:
    """The small :class:`_FrameInputs` that frames of one sensor instance share (the scene's and the bias's
    arrays, the constants, the slice's indices), made once per content.

    One lookup, keyed by what they are made from (the spec's constants by ``float.hex`` and the tables'
    bytes, as :func:`~railcert.sensors.range.device.opaque_constant` and
    :func:`~railcert.sensors.range.device.device_array_by_content` key them), instead of a dozen per frame
    (issue 15: a frame alone's serial set-up).  The values are those lookups' own, so a frame's kernel
    inputs are the same variables either way.  The key holds no large object (the spec's tables, kept in
    their own bounded caches, enter by their two counts only).
    """
    reflectivity = np.asarray(scene.reflectivity_by_object, dtype=np.float32)
    classes, rgb = scene.semantic_class_by_object, scene.rgb_by_object
    bias = scan.bias.astype(np.float32) if spec.noise else None
    constants = (spec.max_range_m, spec.d_lower_m, spec.r_upper, spec.r_lower, _min_range_m(spec),
                 spec.sigma_ray_m if spec.noise else 0.0)
    key = ("velodyne_fast inputs", m, geo.n_lasers, geo.n_sequences, scan.first, scan.last, spec.noise,
           tuple(float(c).hex() for c in constants), reflectivity.tobytes(), classes.dtype.str, classes.tobytes(),
           rgb.dtype.str, rgb.shape, rgb.tobytes(), None if bias is None else bias.tobytes())

    def build() -> dict[str, Any]:
        c32 = functools.partial(opaque_constant, dr, m)
        constants = {"max_range_m": c32(spec.max_range_m, "max_range_m"),
                     "d_lower_m": c32(spec.d_lower_m, "d_lower_m"), "d_upper_m": c32(spec.max_range_m, "d_upper_m"),
                     "slope": c32((spec.r_upper - spec.r_lower) / (spec.max_range_m - spec.d_lower_m), "slope"),
                     "r_lower": c32(spec.r_lower, "r_lower")}
        if _min_range_m(spec) > 0:
            constants["min_range_m"] = c32(_min_range_m(spec), "min_range_m")
        if spec.noise:
            constants["sigma_ray_m"] = c32(spec.sigma_ray_m, "sigma_ray_m")
        return dict(
            reflectivity=device_array_by_content(m.Float, reflectivity), object_words=_object_words(m, scene),
            bias=device_array_by_content(m.Float, bias) if spec.noise else None,
            constants=constants, first=opaque_index(dr, m, scan.first, "first"),
            first_ray=opaque_index(dr, m, scan.first * geo.n_lasers, "first_ray"),
            n_seq_s=opaque_index(dr, m, scan.last - scan.first, "n_seq_s"),
            n_seq=opaque_index(dr, m, geo.n_sequences, "n_seq"))

    return kept_by_key(key, build)


@functools.cache
def _replayed(dr: Any) -> Any:
    """:func:`_frame_kernels` under ``dr.freeze`` (module docstring, "Replayed, not traced"): a case's first
    frames trace and record the kernels, the next ones replay them.  The static trace comes from the inputs'
    groups (:func:`railcert.sensors.engines.mitsuba_engine.trace_groups`), so a replay traces the current
    engine's scenes (:func:`~railcert.sensors.range.device.frozen_kernel`)."""

    def frame(shape: _Shape, inputs: _FrameInputs) -> tuple[Any, Any, Any]:
        return _frame_kernels(shape, inputs, functools.partial(_trace, shape, inputs), _StageClock(shape.dr, None))

    return frozen_kernel(dr, frame)


def _frame_kernels(shape: _Shape, inp: _FrameInputs, trace: Any, clock: "_StageClock") -> tuple[Any, Any, Any]:
    """Kernels 1 to 3 (module docstring), launched: the records' words, their blocks and the totals.

    Reads only ``inp`` and the Python values of ``shape`` (``dr.freeze`` replays it).  Returns the uint32
    records buffer (room for every ray), the Int32 blocks, and one UInt64: the returns (low half) and the
    hits (high half) of the slice.
    """
    dr, m, tab = shape.dr, shape.m, inp.tab
    n_rays = shape.n_rays
    n_lanes = n_rays * shape.n_frames

    # -- kernel 1: world rays (scan-line order), trace, scatter to firing order --------------------------------
    if shape.sliced:
        i = dr.arange(m.UInt32, n_rays)
        # l = floor((i + 1/2) / S_s), exact in float32: i + 1/2 is exact for i < 2^23, and (i + 1/2) / S_s
        # lies 1/(2 S_s) or more from an integer
        laser = m.UInt32(dr.floor((m.Float(i) + 0.5) / m.Float(inp.n_seq_s)))
        seq = i - laser * inp.n_seq_s + inp.first
        g = laser * inp.n_seq + seq  # scan-line index in the spec's full tables

        def scanline(table: Any, dtype: Any) -> Any:
            return dr.gather(dtype, table, g)
    else:  # the whole rotation (or sector), or a batch of them (tiled tables): read lane by lane

        def scanline(table: Any, dtype: Any) -> Any:
            return table
    block = scanline(tab.block, m.UInt32)
    # the block's pose [R | t] (row-major 4 x 4 in float32): one packet load per ray
    pose = dr.gather(m.ArrayXf, inp.poses, block, shape=(16, n_lanes))
    u = [scanline(c, m.Float) for c in tab.u]
    direction = [pose[4 * r] * u[0] + pose[4 * r + 1] * u[1] + pose[4 * r + 2] * u[2] for r in range(3)]
    if shape.has_offsets:
        o = [scanline(c, m.Float) for c in tab.o]
        origin = [pose[4 * r] * o[0] + pose[4 * r + 1] * o[1] + pose[4 * r + 2] * o[2] + pose[4 * r + 3]
                  for r in range(3)]
    else:
        origin = [pose[4 * r + 3] for r in range(3)]
    t_hit, object_id = trace(m.Ray3f(m.Point3f(*origin), m.Vector3f(*direction)), block)
    # eq. 6.1 per ray, in the same kernel
    c = inp.constants
    candidate = t_hit <= c["max_range_m"]
    refl = dr.gather(m.Float, inp.reflectivity, m.UInt32(object_id), candidate)
    d_lower, d_upper = c["d_lower_m"], c["d_upper_m"]
    near = (t_hit < d_lower) & (refl > 0)
    far = (t_hit >= d_lower) & (t_hit <= d_upper) & (refl >= c["r_lower"] + c["slope"] * (t_hit - d_lower))
    keep = candidate & (near | far)
    if shape.min_range:
        keep &= t_hit >= c["min_range_m"]
    # one word counts both: the return (low half) and the hit (high half), for one prefix sum below
    counts = dr.select(keep, m.UInt64(1), m.UInt64(0)) | dr.select(object_id >= 0, m.UInt64(1 << 32), m.UInt64(0))
    position = scanline(tab.scanline_position, m.UInt32) - inp.first_ray
    # to firing order, two 8-byte scatters per ray: (distance, object id) and the counts
    hit = m.UInt64(dr.reinterpret_array(m.UInt32, t_hit)) | (m.UInt64(dr.reinterpret_array(m.UInt32, object_id)) << 32)
    hit_f, counts_f = dr.empty(m.UInt64, n_lanes), dr.empty(m.UInt64, n_lanes)
    dr.scatter(hit_f, hit, position)
    dr.scatter(counts_f, counts, position)
    dr.eval(hit_f, counts_f)  # launched (asynchronous)
    clock.lap("rays, trace, eq. 6.1 (kernel 1)", hit_f, counts_f)
    before = dr.prefix_sum(counts_f)  # exclusive: a return's slot among the slice's returns (low half)
    keep = (counts_f & 1) != 0
    slot = m.UInt32(before & 0xFFFFFFFF)
    clock.lap("slots of the returns (prefix sum)")
    # kernel 3 is launched before the totals are read: its records go to a buffer with room for every ray
    out, block = _records(shape, inp, keep, slot, hit_f)
    if shape.n_frames > 1:  # each frame's last lane: the running totals after it
        last = dr.arange(m.UInt32, shape.n_frames) * n_rays + (n_rays - 1)
    else:
        last = dr.opaque(m.UInt32, n_rays - 1)
    total = dr.gather(m.UInt64, before, last) + dr.gather(m.UInt64, counts_f, last)  # the last lane's two words
    dr.eval(total)
    return out, block, total


class _StageClock:
    """Per-stage wall times for ``simulate_fused(stage_s=...)``: waits for the kernels at each lap (off: no-op)."""

    def __init__(self, dr: Any, stage_s: dict[str, float] | None) -> None:
        self.dr, self.stage_s = dr, stage_s
        self.t = time.perf_counter() if stage_s is not None else 0.0

    def lap(self, name: str, *arrays: Any) -> None:
        if self.stage_s is None:
            return
        self.dr.eval(*arrays)
        self.dr.sync_thread()
        now = time.perf_counter()
        self.stage_s[name] = self.stage_s.get(name, 0.0) + now - self.t
        self.t = now


def _object_words(m: Any, scene: SceneOptics) -> Any:
    """Per object (K, 4) uint32, as one Dr.Jit array: intensity (the reflectivity's float32 bits), semantic class
    (high half of its word), colour and return kind (``ReturnKind.HARD``), the last word zero.

    Made once per content of the scene's tables (:func:`~railcert.sensors.range.device.kept_by_key`, keyed
    by the three tables' bytes).
    """
    reflectivity = np.ascontiguousarray(scene.reflectivity_by_object, dtype=np.float32)
    classes = np.ascontiguousarray(scene.semantic_class_by_object)
    rgb = np.ascontiguousarray(scene.rgb_by_object)
    key = (m.UInt32, "object_words", reflectivity.tobytes(), classes.dtype.str, classes.tobytes(), rgb.dtype.str,
           rgb.shape, rgb.tobytes())

    def build() -> Any:
        rgb32 = rgb.astype(np.uint32)
        words = np.zeros((len(reflectivity), 4), dtype=np.uint32)
        words[:, 0] = reflectivity.view(np.uint32)
        words[:, 1] = classes.astype(np.uint16).astype(np.uint32) << 16
        words[:, 2] = rgb32[:, 0] | (rgb32[:, 1] << 8) | (rgb32[:, 2] << 16) | (np.uint32(ReturnKind.HARD) << 24)
        return own_device_array(m.UInt32, words)

    return kept_by_key(key, build)


def _records(shape: _Shape, inp: _FrameInputs, keep: Any, slot: Any, hit_f: Any) -> tuple[Any, Any]:
    """Kernel 3, over the slice's firing positions, launched: the records' words and blocks, room for every ray.

    Lanes that return (``keep``) write their record (16 uint32 words of POINT_DTYPE) at ``slot`` (firing order
    kept) and their block (Int32); the rest write nothing, so the first M records and blocks are the frame's
    (M the number of returns, known once kernel 1's prefix sum is read).
    """
    dr, m, tab, n_rays = shape.dr, shape.m, inp.tab, shape.n_rays
    n_lanes = n_rays * shape.n_frames
    noise_key, start_s = inp.noise_key, inp.start_s
    position = dr.arange(m.UInt32, n_rays) + inp.first_ray if shape.sliced else None
    if shape.n_frames > 1:  # a batch: lane j is firing position j - k N of frame k = j // N
        j = dr.arange(m.UInt32, n_lanes)
        frame = j // n_rays
        full_position = j - frame * n_rays
        start_s = dr.gather(m.Float64, inp.start_s, frame)
        if shape.noise:
            noise_key = dr.gather(m.UInt64, inp.noise_key, frame)
    else:
        full_position = position if shape.sliced else dr.arange(m.UInt32, n_rays)  # in the full rotation

    def firing(table: Any, dtype: Any) -> Any:
        """The spec's firing-order ``table`` at the slice's positions (itself, read lane by lane, for whole
        frames: one, or a batch's tiled tables)."""
        return dr.gather(dtype, table, position) if shape.sliced else table

    d = dr.reinterpret_array(m.Float, m.UInt32(hit_f & 0xFFFFFFFF))
    oid = dr.reinterpret_array(m.Int32, m.UInt32(hit_f >> 32))
    of_object = dr.gather(m.Array4u, inp.object_words, m.UInt32(oid), keep)  # one packet load
    laser = firing(tab.f_laser, m.UInt32)
    if shape.noise:
        z = streams.normals_dr(dr, m, noise_key, full_position)
        eps = z * inp.constants["sigma_ray_m"]
        noisy = dr.gather(m.Float, inp.bias, laser, keep) + d + eps  # (bias + d) + eps, as the general path
    else:
        noisy = d
    timestamp = start_s + firing(tab.f_time_offset_s, m.Float64)
    bits = dr.reinterpret_array(m.UInt64, timestamp)
    words: list[Any] = [None] * 16
    words[_W_TIME] = m.UInt32(bits & 0xFFFFFFFF)
    words[_W_TIME + 1] = m.UInt32(bits >> 32)
    as_word = functools.partial(dr.reinterpret_array, m.UInt32)
    words[_W_YAW] = as_word(firing(tab.f_yaw, m.Float))
    words[_W_PITCH] = as_word(firing(tab.f_pitch, m.Float))
    words[_W_D], words[_W_ND] = as_word(d), as_word(noisy)
    for axis in range(3):
        u = firing(tab.f_u[axis], m.Float)
        clean, noisy_xyz = d * u, noisy * u
        if shape.has_offsets:
            o = firing(tab.f_o[axis], m.Float)
            clean, noisy_xyz = clean + o, noisy_xyz + o
        words[_W_CLEAN[axis]], words[_W_NOISY[axis]] = as_word(clean), as_word(noisy_xyz)
    words[_W_OBJ] = as_word(oid)
    words[_W_INT] = of_object[0]
    words[_W_LASER] = of_object[1] | laser
    words[_W_COLOUR] = of_object[2]
    out = dr.empty(m.UInt32, 16 * n_lanes)
    dr.scatter(out, m.ArrayXu(words), slot, keep)  # one 16-word packet store per record
    block = dr.empty(m.Int32, n_lanes)
    dr.scatter(block, firing(tab.f_block, m.Int32), slot, keep)
    dr.eval(out, block)  # launched (asynchronous)
    return out, block
