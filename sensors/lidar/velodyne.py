"""Rotating LiDAR of the Velodyne family (HDL-64E S2, HDL-32E, VLP-16): thesis §6.3.1.

One model for the whole family, parameterised by a per-laser calibration file
(:mod:`railcert.sensors.lidar.calibration`) and a firing pattern:

* :class:`VelodyneSpec` -- frozen description of one sensor model and its
  options (defaults from data sheets, manuals and the calibration file, each
  with its source below);
* :func:`fire` -- every laser pulse of one rotation: laser id, firing time,
  encoder azimuth, and the beam's origin and direction in the sensor frame;
* :func:`simulate` -- cast one rotation through a ray engine
  (:mod:`railcert.sensors.engines`), apply the detection rule (eq. 6.1) and the noise
  model (eq. 6.2), and return a :class:`~railcert.sensors.lidar.frame.LidarFrame`.

Frames and angles
-----------------
The sensor frame follows REP 103 (x forward, y left, z up), as the ROS
``velodyne_pointcloud`` driver outputs it.  The *encoder azimuth* ``a``
(``azimuth_rad`` of a firing) is the rotor angle the sensor reports, measured
**clockwise** seen from above, from +x, in ``[0, 2 pi)``; the rotor turns
clockwise, so ``a`` grows with time.  Laser ``i`` fired at encoder angle ``a``
points along

.. math::

    \\theta_i = a - rot_i, \\qquad
    u_i = (\\cos v_i \\cos\\theta_i,\\ -\\cos v_i \\sin\\theta_i,\\ \\sin v_i)

from the origin

.. math::

    o_i = vo_i\\,(-\\sin v_i \\cos\\theta_i,\\ \\sin v_i \\sin\\theta_i,\\ \\cos v_i)
        + ho_i\\,(\\sin\\theta_i,\\ \\cos\\theta_i,\\ 0),

with ``rot`` = ``rot_correction``, ``v`` = ``vert_correction``, ``vo`` =
``vert_offset_correction`` and ``ho`` = ``horiz_offset_correction``.  This is
exactly the geometry ROS's driver uses to turn a range into a point
(``rawdata.cc``, ``RawData::unpack``: ``x = xy cos(theta) + ho sin(theta)``,
``y = -(xy sin(theta) - ho cos(theta))``, ``z = d sin(v) + vo cos(v)`` with
``xy = d cos(v) - vo sin(v)``); ``o_i`` is perpendicular to ``u_i``, so a
point at range ``d`` is ``o_i + d u_i``.  The reported ``yaw_rad`` of a point
is the REP 103 azimuth of ``u_i`` (counter-clockwise from +x, ``= -theta``
wrapped to ``(-pi, pi]``) and ``pitch_rad`` is ``v_i``.

The distance corrections of the calibration (``dist_correction`` and the
two-point ``dist_correction_x/y``) describe the raw range's per-laser offset
that the driver removes; a simulated *clean* range is the range the driver
would output for a perfectly calibrated sensor, i.e. the ray's hit distance.
What remains after calibration is the per-laser bias of eq. 6.2.

Firing pattern and timing
-------------------------
Lasers fire in *firing sequences* at ``firing_rate_hz``; sequence ``j`` of a
rotation starts at ``j / firing_rate_hz`` after the rotation start, and laser
``i`` fires at ``laser_firing_offset_s[i]`` after its sequence start.  The rotor
angle at a firing is ``start_azimuth_rad + 2 pi rate_hz t`` (t since the
rotation start), so every pulse has its own time and its own azimuth; a
rotation holds ``floor(firing_rate_hz / rate_hz)`` sequences, so consecutive
rotations never overlap.  Per model:

* HDL-64E S2: the upper block (lasers 0-31) and the lower block (32-63) fire
  simultaneously, one laser per block at a time, "laser 32 fires
  simultaneously with laser 0, laser 33 fires with laser 1, and so on"
  (HDL-64E S2 and S2.1 User's Manual, Appendix G "Ethernet transmit timing
  table").  The table's consecutive lasers are 0.728 us apart (419.30, 418.57,
  417.84 ... us) and consecutive sequences 23.3 us (32 x 0.728 us); we take
  the sequence rate from the data sheet's >1.333 M points/s, i.e. 20,833
  sequences per second per laser (one every 48 us, azimuth step 0.1728 deg at
  10 Hz, as the manual's Appendix I and BlenSor's default
  ``angle_resolution = 0.1728`` give), with the pairs 0.728 us apart inside a
  sequence.
* HDL-32E: lasers fire in pairs (2k, 2k+1) every 1.152 us; a full firing cycle
  is 46.080 us (21,701 Hz) -- HDL-32E User's Manual timing, as implemented in
  ROS ``rawdata.cc`` ``buildTimings()`` for model "32E"
  (``full_firing_cycle = 46.080e-6``, ``single_firing = 1.152e-6``,
  ``dataPointIndex = y / 2``).
* VLP-16: the 16 lasers fire one after the other every 2.304 us, then
  recharge; a full cycle is 55.296 us (18,084 Hz) -- VLP-16 User Manual §9.5
  "Firing sequence timing", ROS ``buildTimings()`` for "VLP16".

Motion during the rotation (thesis §6.4.1)
------------------------------------------
The rotation is split into simulation intervals of ``simulation_interval_s``
(default 1 ms; the thesis's Table 3 finest setting).  Each firing sequence
belongs to the interval containing its start; the sensor pose
``sensor_pose_fn`` is evaluated once per interval (a *block*) at the
interval's midpoint (``pose_sample="midpoint"``, default: the largest pose
error is ``v * (interval / 2 + sequence duration)``) or at its start
(``"start"``: the thesis's Blender frame update, error up to ``v * (interval
+ sequence duration)``; §6.4.1 quotes 0.138 m for 13.8 m/s and 10 ms).  A
firing sequence lasts at most 22.6 us (HDL-64E S2), 17.3 us (HDL-32E) or
34.6 us (VLP-16).  ``simulation_interval_s = 0`` makes every firing sequence
its own block.  A block is one snapshot of the world: moving objects are placed
at the block's pose time, as the sensor is (the engine receives each ray's
block pose time, :meth:`railcert.sensors.lidar.scan.ScanStart.object_times_s`;
an object moving at ``v`` is within ``v * (interval / 2 + sequence duration)``
of its place at a pulse's firing time).  Point coordinates are in the sensor
frame of the firing's block pose; their ``timestamp_s`` is the firing time.

Returns and their fields
------------------------
A ray returns a point when the engine reports a hit within ``max_range_m``
whose reflectivity passes eq. 6.1 (:func:`detected`).  ``intensity`` is the
effective diffuse reflectivity used by that rule (0..1; times the incidence
cosine with ``incidence_cosine``), not the sensor's uncalibrated 8-bit
intensity: the calibration's focal-distance intensity correction and clamps
are read but not modelled.  Rays without a return are not points; the frame
counts them (``n_no_hit``, ``n_below_threshold``).  The engines compute in
float32, so world coordinates far from the origin lose precision (about
1 mm at 10 km); points are computed in the sensor frame from the float32 hit
distance.

Detection and noise (eq. 6.1, 6.2)
----------------------------------
Detection (:func:`detected`) uses the clean range and the object's
reflectivity, times the incidence cosine if ``spec.incidence_cosine``.  The
noisy range is eq. 6.2,

.. math::

    dist_{noisy} = dist_{real} + \\epsilon_{bias,i} + \\epsilon_{ray},\\quad
    \\epsilon_{bias,i} \\sim N(0, \\sigma_{bias}),\\ \\epsilon_{ray} \\sim N(0, \\sigma_{ray})

(the thesis writes N(mu, sigma) with sigma "the variance"; sigma is used
here as the standard deviation, as the thesis's sigma of the distance
corrections in metres is); the noisy point lies on the same beam,
``o + dist_noisy u``.  With ``spec.noise`` False, ``distance_noisy_m ==
distance_m`` and the noisy coordinates equal the clean ones.  epsilon_ray comes
from the frame's noise key (one ``rng`` draw) and the ray's firing position in
the full rotation (:func:`railcert.sensors.range.streams.normals`,
:class:`railcert.sensors.range.FrameRequest`), the bias from
``laser_bias_m`` or ``rng_bias`` (per sensor instance).  Normals and material
lookups are computed only for hits, the noise applied only to returns.

Weather (issue 7)
-----------------
``request.weather`` (:class:`~railcert.sensors.range.FrameRequest`) runs the hits through :func:`railcert.sensors.weather.apply_weather`:
eq. 6.1 becomes a received-power threshold (``P ~ rho cos(theta) e^{-2 alpha R} / R^2``,
exactly eq. 6.1 in clear air), fog attenuates and backscatters (Hahner et al., ICCV
2021), rain drops and snow flakes along each beam return when their power beats the
threshold (LISA, Kilic et al. 2021; Hahner et al., CVPR 2022).  The sensor reports one
return per ray, as ``spec.return_mode`` says (the strongest, or the last: the hard target
whenever it is detected), or with ``"dual"`` two where the pulse has two echoes (the last,
then the strongest or second-strongest, adjacent; ``LidarFrame.return_index`` 0 / 1; the
second return's epsilon_ray is one more normal per ray drawn after the weather key), with
the receiver overlap of ``spec.overlap_model``
(:func:`railcert.sensors.weather.power.optics_for`) and nothing closer than
``spec.min_range_m``; weather returns carry ``return_kind`` fog / rain / snow
and ``object_id`` -1.  ``weather=None`` leaves this module's model untouched.

Rays are cast in scan-line order (one laser's sweep contiguous: 2-3x faster
for Embree and Mitsuba's coherent path, docs/ARCHITECTURE.md "Performance notes") and
the returns are put back in true firing order (chronological, simultaneous
pulses by ascending laser id).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from railcert.harness.scene import SceneOptics
from railcert.sensors import optics
from railcert.sensors.engines.base import Engine
from railcert.sensors.range import FrameRequest, check_slice, even_slices, steps, streams

from .frame import POINT_DTYPE, LidarFrame, ReturnKind
from .merge import merge_frames
from .scan import ScanStart, begin_scan, begin_scans, scan_frame
from .velodyne_fast import simulate_fused, simulate_in_batches
from .velodyne_firing import FiringTable, _Geometry, _geometry, fire
from .velodyne_model import (
    CALIBRATION_DIR,
    DEFAULT_MODEL,
    MODELS,
    OPTION_NAMES,
    LidarSpecError,
    VelodyneModel,
    VelodyneSpec,
    detected,
    draw_laser_bias,
    required_reflectivity,
    velodyne_spec,
)

__all__ = ["LidarSpecError", "VelodyneModel", "MODELS", "DEFAULT_MODEL", "CALIBRATION_DIR", "OPTION_NAMES",
           "VelodyneSpec", "velodyne_spec", "FiringTable", "fire", "required_reflectivity", "detected",
           "draw_laser_bias", "simulate", "simulate_batch", "slice_bounds", "merge_frames", "check_slice",
           "even_slices"]


#: Records filled per pass in :func:`simulate` (8192 x 64 B = 512 KiB stays in L2 with its inputs).
_CHUNK = 8192
#: The 32-bit word of a 64-byte POINT_DTYPE record that :func:`simulate` writes each field into.
_WORD_OF_FIELD = {
    "timestamp_s": 0, "yaw_rad": 2, "pitch_rad": 3, "distance_m": 4, "distance_noisy_m": 5,
    "x_m": 6, "y_m": 7, "z_m": 8, "x_noisy_m": 9, "y_noisy_m": 10, "z_noisy_m": 11,
    "object_id": 12, "intensity": 13, "laser_id": 14, "semantic_class": 14, "r": 15, "g": 15, "b": 15,
    "return_kind": 15,
}
_BYTE_IN_WORD = {"semantic_class": 2, "g": 1, "b": 2, "return_kind": 3}
assert POINT_DTYPE.itemsize == 64 and all(
    POINT_DTYPE.fields[name][1] == 4 * word + _BYTE_IN_WORD.get(name, 0) for name, word in _WORD_OF_FIELD.items()
), "simulate() fills POINT_DTYPE records word-wise; keep the two layouts in step"

# ---------------------------------------------------------------------------------------------
# Simulation: rays -> cast -> materials -> weather -> noise -> records
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Part:
    """The simulated firing sequences ``first <= j < last`` of a rotation of ``n_seq`` (``request.part``)."""

    first: int
    last: int
    n_seq: int
    n_lasers: int

    @property
    def sliced(self) -> bool:
        return (self.first, self.last) != (0, self.n_seq)

    @property
    def n_rays(self) -> int:
        return self.n_lasers * (self.last - self.first)

    @property
    def positions(self) -> slice:
        """The slice's firing positions: sequence ``j`` holds ``[j L, (j + 1) L)``."""
        return slice(self.first * self.n_lasers, self.last * self.n_lasers)


@dataclass(frozen=True, eq=False)
class _Returns:
    """The rays that return, in firing order (``idx``: firing positions within the slice)."""

    idx: np.ndarray
    intensity: np.ndarray
    n_hit_any: int
    n_hard: int
    eps: np.ndarray | None  # per-return noise epsilon_ray (scaled), None without noise
    range_m: np.ndarray | None = None  # weather path: the returns' ranges, object ids, word-table rows, hard mask
    object_id: np.ndarray | None = None
    lut: np.ndarray | None = None
    hard: np.ndarray | None = None
    return_index: np.ndarray | None = None  # return_mode "dual": 0 / 1 per return (LidarFrame.return_index)


def simulate(spec: VelodyneSpec, engine: Engine, sensor_pose_fn: Callable[[np.ndarray], np.ndarray], *,
             scene: SceneOptics, request: FrameRequest) -> LidarFrame:
    """Simulate one rotation of a Velodyne sensor (thesis §6.3.1, §6.4.1), or a time slice of it.

    The contracts of ``request`` and ``scene`` (noise stream, slices, weather,
    mirrors, textures) are those of :class:`railcert.sensors.range.FrameRequest`;
    detection and noise (eq. 6.1, 6.2) are in the module docstring.

    Parameters
    ----------
    spec : VelodyneSpec
    engine : railcert.sensors.engines.Engine
        ``engine.cast(origins (N, 3), directions (N, 3), time (N,)) -> Hits``.
    sensor_pose_fn : callable
        ``sensor_pose_fn(times ndarray of shape (B,)) -> ndarray of shape (B, 4, 4)``,
        ``T_world_sensor`` (vectorised); called once per rotation with the
        blocks' pose times.
    scene : SceneOptics
        The per-object tables (reflectivity (K,), class, colour, object table,
        mirrors, materials) the hits are looked up in.
    request : FrameRequest
        ``start_time_s``: start of the rotation, s.  ``rng``: epsilon_ray,
        ``N = spec.points_per_rotation`` normals (:func:`fire`'s length); may be
        None when ``spec.noise`` is False.  ``laser_bias_m`` (L,), m
        (:func:`draw_laser_bias`), or ``rng_bias``.  ``part``: the firing
        sequences ``first <= j < last`` (``FiringTable.sequence_index``, ``0 ..
        n_sequences - 1`` in time order; with ``sector_deg`` the sector's,
        renumbered from 0); sequence ``j`` holds the firing positions ``[j L, (j
        + 1) L)``; :func:`slice_bounds` splits a rotation.  ``weather``: the
        echo of ``spec.return_mode``, beam optics :func:`railcert.sensors.weather.optics_for`.

    Returns
    -------
    LidarFrame
        The returns in true firing order, coordinates in the sensor frame of
        each firing's block pose; rays without a hit, beyond ``max_range_m`` or
        below the required reflectivity are counted (``n_no_hit``,
        ``n_below_threshold``), not points.

    Raises
    ------
    LidarSpecError
        Bad lookups or poses, an object id outside the lookups, noise
        requested without a bias source, or ``part`` outside
        ``[0, n_sequences]`` or empty.
    """
    geo = _geometry(spec)
    return _simulate_scan(spec, geo, _begin(spec, geo, request, sensor_pose_fn), engine, scene=scene,
                          request=request)


def simulate_batch(spec: VelodyneSpec, engine: Engine, sensor_pose_fn: Callable[[np.ndarray], np.ndarray], *,
                   scene: SceneOptics, requests: Sequence[FrameRequest]) -> list[LidarFrame]:
    """:func:`simulate` of each of ``requests`` (frames of one sensor instance), in one launch where it can.

    The frames are :func:`simulate`'s, byte for byte, whatever the batch: plain frames of the whole
    rotation (no ``part``, no weather) on the fused path go through
    :func:`railcert.sensors.lidar.velodyne_fast.simulate_fused_batch` together, at most
    :data:`~railcert.sensors.lidar.velodyne_fast.MAX_BATCH_RAYS` rays per launch
    (:func:`~railcert.sensors.lidar.velodyne_fast.simulate_in_batches`; issue 15: a campaign's open-loop
    frames, the host work and kernel launches per frame shared); any other frames, or all of them when the
    batch does not apply, one by one.  ``sensor_pose_fn`` is called once, with every frame's block pose
    times one frame after the other (:func:`railcert.sensors.lidar.scan.begin_scans`): a pose must depend
    on its own time only.

    Parameters
    ----------
    spec, engine, sensor_pose_fn, scene : as :func:`simulate`
    requests : sequence of FrameRequest
        One per frame, each with its own ``start_time_s`` and noise stream ``rng``.

    Returns
    -------
    list of LidarFrame
        In the order of ``requests``.
    """
    geo = _geometry(spec)
    scans = begin_scans(spec, requests, sensor_pose_fn, geo, **_scan_checks(geo))
    return simulate_in_batches(spec, geo, scans, requests, engine, scene=scene, one_by_one=lambda scan, request:
                               _simulate_scan(spec, geo, scan, engine, scene=scene, request=request))


def _begin(spec: VelodyneSpec, geo: _Geometry, request: FrameRequest,
           sensor_pose_fn: Callable[[np.ndarray], np.ndarray]) -> ScanStart:
    # the checked request and its block poses (draws nothing from request.rng without weather)
    return begin_scan(spec, request, sensor_pose_fn, geo, **_scan_checks(geo))


def _scan_checks(geo: _Geometry) -> dict[str, Any]:
    """What :func:`~railcert.sensors.lidar.scan.begin_scan` checks a Velodyne request against, by name."""
    return {"n_units": geo.n_sequences, "part": "part (firing sequences)", "total": "n_sequences",
            "draw_bias": draw_laser_bias, "error": LidarSpecError}


def _simulate_scan(spec: VelodyneSpec, geo: _Geometry, scan: ScanStart, engine: Engine, *, scene: SceneOptics,
                   request: FrameRequest) -> LidarFrame:
    """:func:`simulate` of a begun scan: fused where it can (velodyne_fast), else the general numpy path."""
    fused = simulate_fused(spec, geo, scan, engine, scene=scene, rng=request.rng)  # the common frame, fused
    if fused is not None:
        return fused
    start, first, last = scan.start_s, scan.first, scan.last
    part = _Part(first, last, geo.n_sequences, geo.n_lasers)
    origins, directions, order = _world_rays(geo, part, scan.poses)
    ray_block = (geo.block_index.reshape(part.n_lasers, part.n_seq)[:, first:last].reshape(part.n_rays)
                 if part.sliced else geo.block_index)
    cast = steps.cast_rays(engine, origins, directions, scan.object_times_s(ray_block), mirrors=scene.active_mirrors,
                           max_bounces=request.max_mirror_bounces)
    t_f = np.take(cast.path_m, order)  # everything below runs in true firing order
    obj_f = np.take(cast.hits.object_id, order)
    returns = _returns(spec, part, scene, cast, order, t_f, obj_f, request.rng, scan.weather)
    points = _records(spec, geo, part, scene, returns, t_f, obj_f, scan.bias, start)
    mirror_ids = None if cast.trace is None else steps.mirror_ids_of_returns(
        np.take(np.take(cast.trace.first_mirror_id, order), returns.idx), returns.hard)
    frame = scan_frame(spec, scan, scene, points, block_index=np.take(geo.f_block_index[part.positions], returns.idx),
                       n_rays=part.n_rays, n_no_hit=part.n_rays - returns.n_hit_any,
                       n_below_threshold=returns.n_hit_any - returns.n_hard, mirror_object_id=mirror_ids)
    return frame if returns.return_index is None else replace(frame, return_index=returns.return_index)


def _world_rays(geo: _Geometry, part: _Part, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The slice's rays in the world frame, scan-line order: origins, directions (N, 3) float32, firing order (N,).

    railcert.harness.frames.transform_points / transform_directions with each
    sequence's block pose, unrolled into 9 float32 multiply-adds over the
    (L, S) scan-line grid (an einsum over (N, 3, 3) gathered poses is ~7x slower).
    """
    first, last, n_lasers, n_seq = part.first, part.last, part.n_lasers, part.n_seq
    n_seq_s = last - first
    seq_pose = poses[geo.sequence_block[first:last]]  # (S, 4, 4)
    rot = seq_pose[:, :3, :3].astype(np.float32)
    trans = seq_pose[:, :3, 3].astype(np.float32)
    directions = np.empty((n_lasers, n_seq_s, 3), dtype=np.float32)
    origins = np.empty((n_lasers, n_seq_s, 3), dtype=np.float32)
    ux, uy, uz = (c[:, first:last] for c in geo.u_components) if part.sliced else geo.u_components
    acc = np.empty((n_lasers, n_seq_s), dtype=np.float32)
    tmp = np.empty((n_lasers, n_seq_s), dtype=np.float32)
    for row in range(3):
        np.multiply(rot[:, row, 0], ux, out=acc)
        acc += np.multiply(rot[:, row, 1], uy, out=tmp)
        acc += np.multiply(rot[:, row, 2], uz, out=tmp)
        directions[..., row] = acc
        if geo.has_offsets:
            ox, oy, oz = (c[:, first:last] for c in geo.o_components) if part.sliced else geo.o_components
            np.multiply(rot[:, row, 0], ox, out=acc)
            acc += np.multiply(rot[:, row, 1], oy, out=tmp)
            acc += np.multiply(rot[:, row, 2], oz, out=tmp)
            acc += trans[:, row]
            origins[..., row] = acc
    if not geo.has_offsets:
        origins[:] = trans[None, :, :]
    if part.sliced:
        # the slice's scan-line index (laser-major over its own sequences) of each of its firing positions
        fo = geo.firing_order[part.positions]
        order = (fo // n_seq) * n_seq_s + (fo % n_seq - first)
    else:
        order = geo.firing_order
    return origins.reshape(part.n_rays, 3), directions.reshape(part.n_rays, 3), order


def _candidate_reflectivity(spec: VelodyneSpec, scene: SceneOptics, cast: steps.Cast, order: np.ndarray,
                            candidates: np.ndarray, obj_c: np.ndarray) -> np.ndarray:
    """Effective reflectivity of the hits within range (materials, textures, incidence), float32."""
    if optics.has_texture(scene.materials):
        refl_c = steps.hit_reflectivity(cast, np.take(order, candidates), obj_c, scene)
    else:
        refl_c = np.take(scene.reflectivity_by_object, obj_c)
    if spec.incidence_cosine:
        rays = np.take(order, candidates)
        cos_c = -np.einsum("ij,ij->i", np.take(cast.hits.normal, rays, axis=0),
                           np.take(cast.final_directions, rays, axis=0))
        refl_c = refl_c * np.clip(cos_c, 0.0, 1.0).astype(np.float32)
    return refl_c


def _returns(spec: VelodyneSpec, part: _Part, scene: SceneOptics, cast: steps.Cast, order: np.ndarray,
             t_f: np.ndarray, obj_f: np.ndarray, rng: np.random.Generator | None, weather: Any) -> _Returns:
    """Detection (eq. 6.1, or the weather's received power), then the per-ray noise of the returns."""
    k = scene.n_objects
    n_hit_any = int(np.count_nonzero(obj_f >= 0))
    candidates = np.flatnonzero(t_f <= np.float32(spec.max_range_m))
    obj_c = np.take(obj_f, candidates)
    steps.check_object_ids(obj_c, k, error=LidarSpecError)
    # material lookups and normals only for hits within range
    refl_c = _candidate_reflectivity(spec, scene, cast, order, candidates, obj_c)
    if weather is None:
        keep_c = detected(np.take(t_f, candidates), refl_c, spec)
        idx = candidates[keep_c]  # firing-order positions of the returns
        eps = None
        if spec.noise:
            # a ray's normal follows from the frame's noise key and its firing position (the stream contract)
            eps = streams.normals(streams.draw_key(rng), idx + part.positions.start)
            eps *= np.float32(spec.sigma_ray_m)
        # clear air has one echo per pulse: a dual frame's returns are all first returns
        single = np.zeros(len(idx), dtype=np.uint8) if spec.return_mode == "dual" else None
        return _Returns(idx, refl_c[keep_c], n_hit_any, len(idx), eps, return_index=single)
    # weather (railcert.sensors.weather): the same hard hits, attenuated, plus fog / drop / flake returns
    noise_key = streams.draw_key(rng) if spec.noise else None  # drawn before the weather's key: the contract
    refl_f = np.zeros(part.n_rays, dtype=refl_c.dtype)
    refl_f[candidates] = refl_c
    ret = steps.apply_weather_to_rays(weather, spec, t_f, refl_f, part.positions.start, rng, echo=spec.return_mode)
    idx = ret.index  # firing-order positions of the returns, hard or weather
    hard = ret.kind == ReturnKind.HARD
    object_id = np.where(hard, np.take(obj_f, idx), np.int32(-1)).astype(np.int32)
    eps = None
    if spec.noise:
        position = idx + part.positions.start
        if ret.return_index is None:
            eps = streams.normals(noise_key, position)
        else:  # a pulse's second return has its own epsilon_ray: the ray's draw 1
            eps = streams.normals(noise_key, position, ret.return_index.astype(np.int64))
        eps *= np.float32(spec.sigma_ray_m)
        eps *= ret.sigma_scale
    # weather returns look up the extra rows K + kind - 1 of the word tables of _records
    lut = np.where(hard, object_id, k + ret.kind.astype(np.int32) - 1)
    return _Returns(idx, ret.intensity, n_hit_any, int(np.count_nonzero(hard)), eps, ret.range_m, object_id, lut,
                    hard, ret.return_index)


def _object_words(scene: SceneOptics, weather_rows: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per-object words of the record: colour and return kind (word 15), semantic class (high half of word 14)."""
    rgb32 = scene.rgb_by_object.astype(np.uint32)
    colour_word = (rgb32[:, 0] | (rgb32[:, 1] << 8) | (rgb32[:, 2] << 16)
                   | (np.uint32(ReturnKind.HARD) << 24)).astype("<u4")
    class_word = (scene.semantic_class_by_object.astype(np.uint16).astype(np.uint32) << 16).astype("<u4")
    if weather_rows:  # rows K, K + 1, K + 2: fog, rain and snow returns (no object: class -1, colour 0)
        kinds = np.array([ReturnKind.FOG, ReturnKind.RAIN, ReturnKind.SNOW], dtype=np.uint32)
        colour_word = np.concatenate([colour_word, (kinds << 24).astype("<u4")])
        class_word = np.concatenate([class_word, np.full(3, np.uint32(0xFFFF) << 16, dtype="<u4")])
    return colour_word, class_word


def _records(spec: VelodyneSpec, geo: _Geometry, part: _Part, scene: SceneOptics, returns: _Returns,
             t_f: np.ndarray, obj_f: np.ndarray, bias: np.ndarray, start: float) -> np.ndarray:
    """The returns' POINT_DTYPE records (M,), in firing order.

    Filled chunk by chunk: the 16 words of each record are computed as 16
    contiguous rows, then written with one transposed copy (a strided write per
    field would touch every record's cache line 19 times).
    """
    p = part.positions
    f_time_offset_s, f_laser_id, f_yaw32, f_pitch32 = (
        a[p] for a in (geo.f_time_offset_s, geo.f_laser_id, geo.f_yaw32, geo.f_pitch32))
    f_direction32 = tuple(a[p] for a in geo.f_direction32)
    f_origin32 = tuple(a[p] for a in geo.f_origin32)
    colour_word, class_word = _object_words(scene, returns.lut is not None)
    bias32 = bias.astype(np.float32)
    idx = returns.idx
    m = len(idx)
    points = np.empty(m, dtype=POINT_DTYPE)
    records = points.view("<u4").reshape(m, 16)
    words = np.empty((16, _CHUNK), dtype="<u4")
    floats = words.view("<f4")
    laser = np.empty(_CHUNK, dtype=np.uint16)
    for c0 in range(0, m, _CHUNK):
        c1 = min(c0 + _CHUNK, m)
        w = c1 - c0
        i = idx[c0:c1]
        d, nd = floats[4, :w], floats[5, :w]
        li, oi = laser[:w], words[12, :w].view("<i4")
        np.take(f_laser_id, i, out=li, mode="clip")
        if returns.lut is None:
            np.take(t_f, i, out=d, mode="clip")
            np.take(obj_f, i, out=oi, mode="clip")
            lut = oi
        else:
            d[:] = returns.range_m[c0:c1]
            oi[:] = returns.object_id[c0:c1]
            lut = returns.lut[c0:c1]
        if spec.noise:
            np.take(bias32, li, out=nd, mode="clip")
            nd += d
            nd += returns.eps[c0:c1]
        else:
            nd[:] = d
        timestamp = start + np.take(f_time_offset_s, i)
        words[0:2, :w] = timestamp.astype("<f8").view("<u4").reshape(w, 2).T
        np.take(f_yaw32, i, out=floats[2, :w], mode="clip")
        np.take(f_pitch32, i, out=floats[3, :w], mode="clip")
        for axis in range(3):
            u = np.take(f_direction32[axis], i)
            clean, noisy = floats[6 + axis, :w], floats[9 + axis, :w]
            np.multiply(d, u, out=clean)
            np.multiply(nd, u, out=noisy)
            if geo.has_offsets:
                o = np.take(f_origin32[axis], i)
                clean += o
                noisy += o
        floats[13, :w] = returns.intensity[c0:c1]
        np.take(class_word, lut, out=words[14, :w], mode="clip")
        words[14, :w] |= li
        np.take(colour_word, lut, out=words[15, :w], mode="clip")
        records[c0:c1] = words[:, :w].T
    return points


def slice_bounds(spec: VelodyneSpec, n_slices: int) -> list[tuple[int, int]]:
    """Split one rotation into ``n_slices`` contiguous, non-empty time slices (thesis §6.5.2).

    Parameters
    ----------
    spec : VelodyneSpec
    n_slices : int
        ``1 <= n_slices <= n_sequences`` (the firing sequences per rotation, of the sector with ``sector_deg``).

    Returns
    -------
    list of (first, last)
        Firing-sequence ranges for :func:`simulate`'s ``request.part``, in time
        order, covering ``[0, n_sequences)`` without overlap; their lengths
        differ by at most one.
    """
    return even_slices(_geometry(spec).n_sequences, n_slices, error=LidarSpecError)
