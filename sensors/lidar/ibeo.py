"""Line LiDAR Ibeo LUX: fixed emitters firing at a rotating mirror (thesis §6.3.2, Figure 54).

The thesis's line scanner ("a hybrid ... of an *Ibeo LUX* and a *SICK LMS*",
§6.3.2) measures like the rotating LiDAR of §6.3.1 -- same detection rule
(eq. 6.1) and noise model (eq. 6.2: "The noise model for the measurements is
the same as in Section 6.3.1 due to the same scanning principle") -- but directs
its rays differently: the laser emitters are fixed and fire at a mirror that
rotates about the vertical axis, so the mirror angle changes the yaw **and**
the pitch of every beam (Figure 54).

* :class:`IbeoSpec` -- frozen description of the sensor and its options
  (defaults from the Ibeo LUX data sheet and BlenSor, each with its source in
  :data:`MODELS`);
* :func:`fire` -- every beam of one scan: layer, mirror angle, firing time and
  the beam (and sub-beam) directions in the sensor frame;
* :func:`simulate` -- cast one scan through a ray engine
  (:mod:`railcert.sensors.engines`), apply eq. 6.1 and eq. 6.2, pick the requested echo
  and return a :class:`~railcert.sensors.lidar.frame.LidarFrame` (same fields, same
  writers as the Velodyne model).

Mirror geometry (Figure 54)
---------------------------
Sensor frame REP 103 (x forward, y left, z up).  The mirror is a plane through
the sensor origin, tilted 45 degrees to the vertical rotation axis z; at mirror
angle ``alpha`` (rotation about +z, counter-clockwise seen from above) its unit
normal is

.. math::

    n(\\alpha) = R_z(\\alpha)\\, \\tfrac{1}{\\sqrt 2}(1, 0, 1)
               = \\tfrac{1}{\\sqrt 2}(\\cos\\alpha, \\sin\\alpha, 1)

(:func:`mirror_normal`; the rotation is :func:`railcert.harness.frames.rotation_rpy`).
The emitters sit above the mirror and fire down at its centre; a beam leaves
along the Householder reflection of its emitter direction ``e``
(:func:`reflect`),

.. math::

    d = H(n)\\, e = e - 2 (e \\cdot n)\\, n .

The emitter directions are fixed so that in the mirror's **initial position**
(``alpha = 0``) the beams leave forward with the layers' pitch angles
unchanged ("In its initial position (i.e., the yaw is 0 deg) the mirror
reflects the rays at the same yaw angle and with the same pitch angle between
the rays as they are emitted by the lasers", §6.3.2, Figure 54a):
``e_i = H(n(0)) (cos p_i, 0, sin p_i) = (-sin p_i, 0, -cos p_i)``, a vertical
fan in the x-z plane pointing down.  Reflecting ``e_i`` at ``n(alpha)`` gives
the closed form

.. math::

    d_i(\\alpha) = (\\cos\\alpha\\cos p_i - \\sin^2\\alpha\\sin p_i,\\;
                   \\sin\\alpha\\cos p_i + \\sin\\alpha\\cos\\alpha\\sin p_i,\\;
                   \\cos\\alpha\\sin p_i),

so

* the fan's centre (``p = 0``) leaves along ``(cos alpha, sin alpha, 0)``: its
  yaw **equals** the mirror angle;
* a layer's pitch is ``asin(cos(alpha) sin(p_i))``: the fan turns about its
  own axis as the mirror turns (image rotation, as in a periscope), "the rays
  have a yaw and pitch angle which is different from the angles when emitted"
  (Figure 54b); at ``alpha = 90 deg`` every pitch is 0 and the beams leave
  along ``(-sin p_i, cos p_i, 0)``: "the pitch angle of all lasers becomes the
  same.  The former pitch angle between the lasers has become the yaw angle
  between the lasers" (Figure 54c).

This is also BlenSor's geometry (``ibeo.py``: a ray "pointing down towards the
mirror", a 45 degree mirror rotated about the vertical axis by the scan angle,
the ray rotated by twice the incidence angle about ``n x ray``).

*The factor two.*  The reflection turns a beam by twice its angle of
incidence (2 x 45 = 90 degrees here), and tilting the mirror by ``delta``
about an axis perpendicular to the plane of incidence turns the beam by
``2 delta`` (a tilt error of the 45 degree mirror would tilt the fan by twice
the error; not modelled).  The scanning rotation, however, is about the
incident beam's own axis, and turns the beam by ``alpha``, not ``2 alpha``.
A mirror whose rotation axis lies in its own plane (a flat or polygon scanner
with horizontal emitters) does turn the beam by twice its rotation, but it
keeps every pitch unchanged, so it cannot show Figure 54's coupling and is not
the thesis's model.  Throughout this module "mirror angle" is ``alpha``, which
is also the yaw of the fan's centre.

Scan pattern and timing
-----------------------
The mirror turns counter-clockwise (seen from above) at ``rate_hz``
revolutions per second, so one scan lasts ``1 / rate_hz`` and the beams sweep
the horizontal field from its right edge to its left edge in the first
``field / 360`` of it (BlenSor sweeps from ``start_angle`` to ``end_angle``
with growing time, too; BlenSor however stretches the field over the whole
period, a simplification we drop).  Firing step ``k`` happens at mirror angle
``alpha_k`` (the field's start plus whole steps of the angular resolution,
sector by sector), at ``t_k = (alpha_k - alpha_0) / (2 pi rate_hz)`` after
the scan start; the active layers fire simultaneously at each step (an
assumption: the data sheet does not give the layers' firing offsets).  Every
step has its own time (the points' ``timestamp_s``); moving objects are placed
at the step's block pose time, as the sensor is (one snapshot of the world per
simulation interval, below).  Scan-line order for the engine is one
layer's sweep contiguous (sub-beams of a beam adjacent); the returns are put
back in firing order (chronological, simultaneous pulses by ascending layer).

Motion during the scan follows :mod:`railcert.sensors.lidar.velodyne` (thesis §6.4.1):
the steps are grouped into simulation intervals of ``simulation_interval_s``
(default 1 ms), each with one sensor pose evaluated at its midpoint
(``pose_sample="midpoint"``) or start (``"start"``); 0 gives every firing step
its own pose.  Point coordinates are in the sensor frame of the step's block
pose.  All beams leave from the mirror centre, the sensor origin (BlenSor
computes the reflection point but casts from the origin as well).

Time slicing (thesis §6.5.2) works as for the Velodyne: ``request.part = (first,
last)`` casts only the mirror steps ``first <= k < last`` and
the slices of one scan, computed anywhere, merge with
:func:`railcert.sensors.lidar.velodyne.merge_frames` into exactly the single pass's
frame (:func:`slice_bounds` splits a scan); the per-beam noise is one draw over
the whole scan, indexed by firing position, so it does not depend on the split.

Layers (``laser_id``) and reported angles
-----------------------------------------
The LUX has 4 layers over a 3.2 degree vertical field, 0.8 degrees apart
(data sheet): layer ``i`` (0 = lowest) has pitch ``p_i = (i - 1.5) * 0.8 deg``
= -1.2, -0.4, +0.4, +1.2 degrees at ``alpha = 0``; with the data sheet's
0.8 degree vertical beam divergence the four beams tile -1.6 .. +1.6 degrees.
(The TU Darmstadt / openMSL ``profile_Ibeo_LUX_2010`` uses the same layer
angles; BlenSor's ``ibeo.py`` uses +-0.8 and +-1.6 degrees, which are not
0.8 degrees apart.)  With ``layers=4`` the field is -50 .. +35 degrees
(85 degrees), with ``layers=2`` it is -60 .. +50 degrees (110 degrees) and
only the two middle layers (1 and 2) fire -- the data sheet does not say which
two layers cover the wide field; this is a modelling choice.  ``laser_id`` of
a point is its layer (0..3) in both modes, so a sensor instance's per-layer
bias does not depend on the mode.  ``yaw_rad`` / ``pitch_rad`` of a point are
the REP 103 azimuth and elevation of its actual (coupled) beam direction.

Echoes and beam divergence
--------------------------
BlenSor casts one ray per beam and reports its first hit; that is
``echo="first"`` with the default single sub-ray.  The LUX is a multi-echo
sensor (up to 3 echoes per shot: data sheet, BlenSor's open item ``Multiecho (up
to 3 responses per shot)``).  With ``echo="last"`` or ``"strongest"`` (or any
``subrays`` grid) each beam is cast as ``n_h x n_v`` sub-rays at the centres
of a regular grid over its footprint, the data sheet's beam divergence
(0.08 degrees horizontal x 0.8 degrees vertical, full angles, defined at the
mirror's initial position; the footprint is reflected by the mirror like the
beam, so it turns with the fan).  The sub-ray hits of one beam within
``max_range_m`` are sorted by distance and split into echoes wherever two
consecutive hits lie on distinct surfaces: their ranges differ by more than
the range resolution (data sheet 4 cm) and each hit lies farther than that
from the other's tangent plane (a continuous surface hit obliquely spreads its
sub-ray ranges over more than 4 cm but is one echo).  Each echo has

* distance: the mean of its sub-rays' hit distances;
* effective reflectivity: ``sum(r_j [cos_j]) / S`` over its sub-rays (the
  fraction of the footprint it covers times its diffuse reflectivity; the
  incidence cosine with ``incidence_cosine``), the value eq. 6.1 tests and
  ``intensity`` reports;
* strength: ``sum(r_j cos_j / d_j**2)`` (Lambertian return power), used by
  ``"strongest"``;
* object, class and colour of its strongest sub-ray.

Echoes failing eq. 6.1 are not seen; of the others the first, last or
strongest is reported.  The point lies on the beam's nominal axis at the
echo's distance (what the sensor reports); with a wide footprint a clean point
can therefore lie up to half the divergence off the surface it was measured
on, as real mixed pixels do.  One echo per beam is reported.

Detection, noise and fields
---------------------------
Eq. 6.1 (:func:`detected`, the Velodyne module's rule, which the Ibeo spec
feeds with its own ``d_lower_m``, ``r_lower``, ``max_range_m`` = d_upper and
``r_upper``) and eq. 6.2 (per-layer bias ``N(0, sigma_bias)`` drawn once per
sensor instance with :func:`draw_laser_bias`, per-ray ``N(0, sigma_ray)``) are
those of :mod:`railcert.sensors.lidar.velodyne`; see :func:`simulate`.  Optionally
(``quantize_range``) the noisy range is rounded to the 4 cm range resolution.

Weather
-------
``request.weather`` applies fog, rain and snow as in
:mod:`railcert.sensors.lidar.velodyne` (:func:`railcert.sensors.weather.apply_weather`), with the
spec's ``echo`` choosing among the hard echo and the weather returns and the data
sheet's beam divergence as the footprint of the drops and flakes.

Performance
-----------
Everything is vectorised over beams and sub-rays (no Python loop per ray; the
only loops run over at most 8 resolution sectors and the 3 rotation rows).
A default scan is 2,720 rays: with Mitsuba its plain frame is fused around
the trace (:func:`simulate`), 0.5-0.9 ms per scan on ``benchmarks/bench_sensors.py``'s
scene (216k triangles, 1.5-1.65x the raw cast of its rays) and 0.29 ms per
scan in an open-loop case's batch of 16 (:func:`simulate_batch`), against
~1.5-1.8 ms on the numpy path (issue 15, benchmarks/README.md); multi-echo
with 3 x 5 sub-rays (40,800 rays) about 8-10 ms.  Echo grouping runs only on beams
with a hit in range, and the tangent-plane test only on hit pairs whose ranges
are apart.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from railcert.harness.scene import SceneOptics
from railcert.sensors import optics
from railcert.sensors.engines.base import Engine
from railcert.sensors.range import FrameRequest, even_slices, steps, streams
from railcert.sensors.weather import DetectionRule
from railcert.sensors.weather.power import transmission_sq

from .frame import POINT_DTYPE, LidarFrame, ReturnKind
from .ibeo_firing import (
    IbeoFiringTable,
    _Geometry,
    _geometry,
    _scan_tables,
    beam_direction,
    emitter_direction,
    fire,
    mirror_normal,
    reflect,
)
from .ibeo_model import (
    ECHOES,
    MODEL_NAME,
    MODELS,
    OPTION_NAMES,
    IbeoModel,
    IbeoSpec,
    LidarSpecError,
    detected,
    draw_laser_bias,
    ibeo_spec,
    required_reflectivity,
)
from .merge import merge_frames
from .scan import ScanStart, begin_scan, begin_scans, scan_frame
from .velodyne_fast import simulate_fused, simulate_in_batches

__all__ = ["MODEL_NAME", "IbeoModel", "MODELS", "OPTION_NAMES", "ECHOES", "IbeoSpec", "ibeo_spec", "mirror_normal",
           "reflect", "emitter_direction", "beam_direction", "IbeoFiringTable", "fire", "required_reflectivity",
           "detected", "draw_laser_bias", "simulate", "simulate_batch", "slice_bounds", "merge_frames"]

# Simulation
# ---------------------------------------------------------------------------------------------


def _echoes(spec: IbeoSpec, t, valid, eff, strength, directions, normals, detect=None):
    """Pick one echo per beam from its sub-ray hits (arrays (B, S) and (B, S, 3); vectorised over beams).

    Sorted by distance, two consecutive hits belong to different echoes when
    their ranges differ by more than the range resolution **and** each lies
    farther than the range resolution from the other's tangent plane (so one
    continuous surface hit obliquely, whose sub-ray ranges spread over more
    than 4 cm, stays one echo).

    ``detect(distance, reflectivity)`` replaces eq. 6.1 (:func:`detected`) when given (weather: with the noise floor).

    Returns ``has (B,) bool, distance (B,), effective reflectivity (B,), representative sub-ray (B,)``.
    """
    b, s = t.shape
    rows = np.arange(b)
    res = spec.range_resolution_m
    t_v = np.where(valid, t, np.float32(np.inf))
    order = np.argsort(t_v, axis=1, kind="stable")
    flat = (rows[:, None] * s + order).ravel()  # sorted slot -> sub-ray, as flat indices
    ts = np.take(t_v, flat).reshape(b, s)
    vs = np.isfinite(ts)
    with np.errstate(invalid="ignore"):
        apart = (np.diff(ts, axis=1) > res) & vs[:, 1:]
    # Tangent-plane test only where the ranges are apart: hit points relative to the beam origin.
    pb, pj = np.nonzero(apart)
    if len(pb):
        i0, i1 = flat[pb * s + pj], flat[pb * s + pj + 1]
        d2, n2 = directions.reshape(b * s, 3), normals.reshape(b * s, 3)
        step = d2[i1] * ts[pb, pj + 1, None] - d2[i0] * ts[pb, pj, None]
        off_plane = np.minimum(np.abs(np.sum(n2[i0] * step, axis=1)), np.abs(np.sum(n2[i1] * step, axis=1)))
        apart[pb, pj] = off_plane > res
    new_group = np.zeros((b, s), dtype=bool)
    new_group[:, 1:] = apart
    group = np.cumsum(new_group, axis=1)  # echo index of each sorted slot (valid slots are a prefix)
    key = (rows[:, None] * s + group)[vs]  # (beam, echo) cell of each valid sorted slot, non-decreasing
    sorted_valid = flat.reshape(b, s)[vs]  # the sub-ray of each valid sorted slot
    starts = np.flatnonzero(np.diff(key, prepend=-1))  # first slot of each echo
    cells = key[starts]

    def total(values):
        out = np.zeros(b * s)
        if len(starts):
            out[cells] = np.add.reduceat(np.take(values, sorted_valid).astype(np.float64), starts)
        return out.reshape(b, s)

    count = np.zeros(b * s)
    count[cells] = np.diff(np.append(starts, len(key)))
    count = count.reshape(b, s)
    exists = count > 0
    e_dist = np.where(exists, total(t_v.ravel()) / np.maximum(count, 1), np.inf)
    e_eff = total(eff.ravel())
    e_str = total(strength.ravel())
    str_s = np.take(strength, flat).reshape(b, s)
    seen = exists & (detected(e_dist, e_eff, spec) if detect is None else detect(e_dist, e_eff))
    has = seen.any(axis=1)
    if spec.echo == "first":
        pick = np.argmax(seen, axis=1)
    elif spec.echo == "last":
        pick = s - 1 - np.argmax(seen[:, ::-1], axis=1)
    else:  # strongest
        pick = np.argmax(np.where(seen, e_str, -np.inf), axis=1)
    in_echo = vs & (group == pick[:, None])
    rep_slot = np.argmax(np.where(in_echo, str_s, -np.inf), axis=1)
    return has, e_dist[rows, pick], e_eff[rows, pick], order[rows, rep_slot]


@dataclass(frozen=True, eq=False)
class _Rays:
    """The slice's cast: beams (layer, step) in scan-line order, each as ``n_s`` sub-rays."""

    first: int
    last: int
    n_beams: int
    n_s: int
    full_index: np.ndarray  # (n_beams,) full scan-line index (layer * n_steps + step) of each beam
    directions: np.ndarray  # (n_beams * n_s, 3) float32, world frame
    origins: np.ndarray  # (n_beams * n_s, 3) float32
    times: np.ndarray  # (n_beams * n_s,) s

    @property
    def sliced(self) -> bool:
        return self.full_index is not None


@dataclass(frozen=True, eq=False)
class _Beams:
    """One echo per beam (B,): whether it returns, its range, effective reflectivity, object, kind, noise scale."""

    has: np.ndarray
    distance_m: np.ndarray
    intensity: np.ndarray
    object_id: np.ndarray
    hit_any: np.ndarray
    n_hard: int | None = None  # with weather: the hard echoes kept; None: every return is hard
    kind: np.ndarray | None = None
    sigma_scale: np.ndarray | None = None


def simulate(spec: IbeoSpec, engine: Engine, sensor_pose_fn: Callable[[np.ndarray], np.ndarray], *,
             scene: SceneOptics, request: FrameRequest) -> LidarFrame:
    """Simulate one scan of an Ibeo LUX (thesis §6.3.2, §6.4.1), or a time slice of it.

    The contracts of ``request`` and ``scene`` are those of
    :class:`railcert.sensors.range.FrameRequest`, as for the Velodyne; echoes,
    detection and noise are in the module docstring.  A plain frame (the first
    echo of single-ray beams, no incidence cosine, no range quantisation, clear
    air, no mirror or texture) on Mitsuba goes through the Velodyne's Dr.Jit
    kernels fused around the trace (:mod:`railcert.sensors.lidar.velodyne_fast`,
    issue 15), with this path's bytes; every other frame takes the numpy path below.

    Parameters
    ----------
    spec : IbeoSpec
    engine : railcert.sensors.engines.Engine
    sensor_pose_fn : callable
        ``sensor_pose_fn(times (B,)) -> (B, 4, 4)`` ``T_world_sensor``; called once with the blocks' pose times.
    scene : SceneOptics
        The per-object tables.  Mirrors are supported for single-sub-ray scans
        only (``echo="first"`` with the default footprint); textured materials
        take their reflectivity at each (sub-)ray's hit.
    request : FrameRequest
        ``start_time_s``: start of the scan (mirror at the field's first edge),
        s.  ``rng``: the scan's noise stream, one key
        (:func:`railcert.sensors.range.streams.draw_key`); each beam's epsilon_ray
        (one per beam, not per sub-ray) follows from it and the beam's firing
        position; may be None without noise.  ``laser_bias_m``
        (4,), m: the per-layer bias (:func:`draw_laser_bias`), or ``rng_bias``.
        ``part``: the mirror steps ``first <= k < last``
        (``IbeoFiringTable.step_index``, in time order; :func:`slice_bounds`).
        ``weather``: the spec's ``echo`` picks among the hard echo and the
        weather returns, beam optics :func:`railcert.sensors.weather.optics_for`;
        with several sub-rays the sub-ray hits are attenuated before the echo
        grouping and fog and particles run along the beam axis up to its
        nearest sub-ray hit.

    Returns
    -------
    LidarFrame
        One point per beam that returned, in firing order; ``laser_id`` is the
        layer, ``sensor_model`` ``"ibeo-lux"``, ``rotation_period_s`` the scan
        period, ``n_rays`` the beams fired (not counting sub-rays); beams whose
        sub-rays hit nothing count in ``n_no_hit``, beams that hit but report no
        echo in ``n_below_threshold``.

    Raises
    ------
    LidarSpecError
        Bad lookups or poses, an object id outside the lookups, noise without a
        bias source, ``part`` outside ``[0, steps_per_scan]``, or an active
        mirror with several sub-rays per beam.
    """
    geo = _geometry(spec)
    scan = begin_scan(spec, request, sensor_pose_fn, geo, **_scan_checks(geo))
    return _simulate_scan(spec, geo, scan, engine, scene=scene, request=request)


def simulate_batch(spec: IbeoSpec, engine: Engine, sensor_pose_fn: Callable[[np.ndarray], np.ndarray], *,
                   scene: SceneOptics, requests: Sequence[FrameRequest]) -> list[LidarFrame]:
    """:func:`simulate` of each of ``requests`` (scans of one sensor instance), in one launch where it can.

    As :func:`railcert.sensors.lidar.velodyne.simulate_batch`: the plain whole scans of single-ray beams go
    through the fused kernels together
    (:func:`railcert.sensors.lidar.velodyne_fast.simulate_in_batches`), the rest one by one; each frame
    is :func:`simulate`'s, byte for byte.  ``sensor_pose_fn`` is called once, with every scan's block pose
    times one scan after the other: a pose must depend on its own time only.
    """
    geo = _geometry(spec)
    scans = begin_scans(spec, requests, sensor_pose_fn, geo, **_scan_checks(geo))

    def one_by_one(scan, request):
        return _simulate_scan(spec, geo, scan, engine, scene=scene, request=request)

    if geo.n_subrays != 1:  # several sub-rays per beam: the numpy path's echoes
        return [one_by_one(scan, request) for scan, request in zip(scans, requests)]
    return simulate_in_batches(spec, _scan_tables(geo), scans, requests, engine, scene=scene, one_by_one=one_by_one)


def _scan_checks(geo: _Geometry) -> dict[str, Any]:
    """What :func:`~railcert.sensors.lidar.scan.begin_scan` checks an Ibeo request against, by name."""
    return {"n_units": geo.n_steps, "part": "part (mirror steps)", "total": "steps_per_scan",
            "draw_bias": draw_laser_bias, "error": LidarSpecError}


def _simulate_scan(spec: IbeoSpec, geo: _Geometry, scan: ScanStart, engine: Engine, *, scene: SceneOptics,
                   request: FrameRequest) -> LidarFrame:
    """:func:`simulate` of a begun scan: fused where it can be (velodyne_fast), else the numpy path."""
    if geo.n_subrays == 1:  # the common frame, fused around the engine's trace where it can be
        fused = simulate_fused(spec, _scan_tables(geo), scan, engine, scene=scene, rng=request.rng)
        if fused is not None:
            return fused
    start, first, last = scan.start_s, scan.first, scan.last
    rays = _world_rays(geo, first, last, scan)
    cast = steps.cast_rays(engine, rays.origins, rays.directions, rays.times, mirrors=_mirrors(spec, scene, rays),
                           max_bounces=request.max_mirror_bounces)
    beams = _beam_echoes(spec, scene, rays, cast, scan.weather)
    n_l, n_k = geo.n_layers, geo.n_steps
    # returns in firing order (step-major: step k holds firing positions [k L, (k + 1) L))
    fo = geo.firing_order[first * n_l:last * n_l]  # full scan-line indices of the slice, in firing order
    order = (fo // n_k) * (last - first) + (fo % n_k - first) if rays.sliced else fo
    # the frame's noise key, drawn first; a beam's normal follows from its firing position (the stream contract)
    noise_key = streams.draw_key(request.rng) if spec.noise else None
    if scan.weather is not None:
        beams = _weather_echoes(spec, geo, rays, cast, beams, scan.weather, request.rng)
    sel = order[beams.has[order]]  # the slice's scan-line indices of the returns, in firing order
    full = rays.full_index[sel] if rays.sliced else sel
    points = _records(spec, geo, scene, beams, sel, full, noise_key, scan.bias, start)
    hard = None if beams.kind is None else beams.kind[sel] == ReturnKind.HARD
    n_hit = int(np.count_nonzero(beams.hit_any))
    return scan_frame(
        spec, scan, scene, points, block_index=geo.block_index[full].astype(np.int32), n_rays=rays.n_beams,
        n_no_hit=int(rays.n_beams - n_hit),
        n_below_threshold=int(n_hit - (len(sel) if beams.n_hard is None else beams.n_hard)),
        mirror_object_id=None if cast.trace is None else steps.mirror_ids_of_returns(
            np.take(cast.trace.first_mirror_id, sel), hard))


def _mirrors(spec: IbeoSpec, scene: SceneOptics, rays: _Rays) -> np.ndarray | None:
    """The scene's active mirrors (K,) bool, or None; refused when a beam is cast as several sub-rays."""
    mirrors = scene.active_mirrors
    if mirrors is not None and rays.n_s > 1:
        raise LidarSpecError(
            f"mirrors (mirror_by_object) are supported for single-sub-ray Ibeo scans only; this spec "
            f"(echo={spec.echo!r}) casts {rays.n_s} sub-rays per beam for multi-echo selection, which is not "
            f"modelled through mirrors: use echo='first' or no mirrors")
    return mirrors


def _world_rays(geo: _Geometry, first: int, last: int, scan: ScanStart) -> _Rays:
    """World rays, scan-line order (layer, step, sub-ray): each step's block pose applied to its directions.

    railcert.harness.frames.transform_directions with each step's block pose,
    unrolled into 9 float32 multiply-adds over the (L, K, S) grid, as
    :mod:`railcert.sensors.lidar.velodyne` does.
    """
    n_l, n_k, n_s = geo.n_layers, geo.n_steps, geo.n_subrays
    n_ks = last - first
    step_pose = scan.poses[geo.step_block[first:last]]  # (Ks, 4, 4)
    rot = step_pose[:, :3, :3].astype(np.float32)[None, :, None]  # (1, Ks, 1, 3, 3)
    sx, sy, sz = (c[:, first:last] for c in geo.subray_components)
    directions = np.empty((n_l, n_ks, n_s, 3), dtype=np.float32)
    for row in range(3):
        directions[..., row] = rot[..., row, 0] * sx + rot[..., row, 1] * sy + rot[..., row, 2] * sz
    origins = np.broadcast_to(step_pose[None, :, None, :3, 3].astype(np.float32), directions.shape)
    n_beams = n_l * n_ks
    sliced = (first, last) != (0, n_k)
    # full scan-line index (layer * n_k + step) of each of the slice's beams
    full_index = (np.arange(n_l)[:, None] * n_k + np.arange(first, last)[None, :]).reshape(-1)
    times = scan.object_times_s(geo.block_index[full_index] if sliced else geo.block_index)
    times = np.repeat(times, n_s) if n_s > 1 else times
    n_cast = n_beams * n_s
    return _Rays(first, last, n_beams, n_s, full_index if sliced else None, directions.reshape(n_cast, 3),
                 origins.reshape(n_cast, 3), times)


def _beam_echoes(spec: IbeoSpec, scene: SceneOptics, rays: _Rays, cast: steps.Cast, weather: Any) -> _Beams:
    """Materials, incidence and eq. 6.1 per sub-ray, then one echo per beam (B,)."""
    n_beams, n_s = rays.n_beams, rays.n_s
    k_obj = scene.n_objects
    hits = cast.hits
    t = cast.path_m.reshape(n_beams, n_s)
    obj = hits.object_id.reshape(n_beams, n_s)
    valid = (obj >= 0) & (t <= np.float32(spec.max_range_m))
    steps.check_object_ids(obj[valid], k_obj, error=LidarSpecError)
    # material lookups and incidence cosines: one pass over the (few) rays of a scan; zero off hits
    refl = np.where(valid, np.take(scene.reflectivity_by_object, obj, mode="clip"), np.float32(0.0))
    if optics.has_texture(scene.materials):
        hit_rays = np.flatnonzero(valid.reshape(-1))
        refl.reshape(-1)[hit_rays] = steps.hit_reflectivity(cast, hit_rays, np.take(hits.object_id, hit_rays), scene)
    cos = None
    if spec.incidence_cosine or n_s > 1:
        nrm, dirs = hits.normal.reshape(n_beams, n_s, 3), cast.final_directions.reshape(n_beams, n_s, 3)
        cos = -(nrm[..., 0] * dirs[..., 0] + nrm[..., 1] * dirs[..., 1] + nrm[..., 2] * dirs[..., 2])
        cos = np.where(valid, np.clip(cos, 0.0, 1.0), np.float32(0.0))
    eff = refl * cos if spec.incidence_cosine else refl
    detect = functools.partial(detected, spec=spec)
    if weather is not None and weather.kind != "clear" and n_s > 1:
        # weather: attenuate every sub-ray hit before the echoes are formed, test them with the noise floor
        t2 = np.where(valid, transmission_sq(weather.alpha_per_m, np.where(valid, t, np.float32(0.0))),
                      np.float32(0.0))
        eff = eff * t2.astype(eff.dtype)
        refl = refl * t2.astype(refl.dtype)
        detect = functools.partial(DetectionRule.from_spec(spec).detected, floor=True)
    hit_any = np.any(obj >= 0, axis=1)
    if n_s == 1:
        has = valid[:, 0] & detect(t[:, 0], eff[:, 0])
        return _Beams(has, t[:, 0], eff[:, 0], obj[:, 0], hit_any)
    # echoes only for the beams with a hit in range
    hit_rows = np.flatnonzero(valid.any(axis=1))
    v = valid[hit_rows]
    strength = np.where(v, refl[hit_rows] * cos[hit_rows] / np.square(np.where(v, t[hit_rows], 1.0)), 0.0)
    has_h, dist_h, eff_h, rep_h = _echoes(
        spec, t[hit_rows], v, eff[hit_rows] / np.float32(n_s), strength,
        rays.directions.reshape(n_beams, n_s, 3)[hit_rows], hits.normal.reshape(n_beams, n_s, 3)[hit_rows],
        detect=detect)
    has = np.zeros(n_beams, dtype=bool)
    dist = np.zeros(n_beams)
    eff_b = np.zeros(n_beams, dtype=np.float32)
    rep = np.zeros(n_beams, dtype=np.intp)
    has[hit_rows], dist[hit_rows], eff_b[hit_rows], rep[hit_rows] = has_h, dist_h, eff_h, rep_h
    return _Beams(has, dist, eff_b, obj[np.arange(n_beams), rep], hit_any)


def _weather_echoes(spec: IbeoSpec, geo: _Geometry, rays: _Rays, cast: steps.Cast, beams: _Beams, weather: Any,
                    rng: np.random.Generator | None) -> _Beams:
    """One echo per beam among the hard echo and the fog / drop / flake returns (railcert.sensors.weather)."""
    n_beams, n_s = rays.n_beams, rays.n_s
    scan_pos = geo.scanline_position[rays.full_index] if rays.sliced else geo.scanline_position  # the streams
    if n_s == 1:
        ret = steps.apply_weather_to_rays(weather, spec, beams.distance_m, beams.intensity, 0, rng, echo=spec.echo,
                                          ray_ids=scan_pos)
    else:
        t = cast.path_m.reshape(n_beams, n_s)
        obj = cast.hits.object_id.reshape(n_beams, n_s)
        valid = (obj >= 0) & (t <= np.float32(spec.max_range_m))
        end = np.where(valid.any(axis=1), np.where(valid, t, np.float32(np.inf)).min(axis=1),
                       np.where(obj >= 0, t, np.float32(np.inf)).min(axis=1))
        ret = steps.apply_weather_to_rays(weather, spec, np.where(beams.has, beams.distance_m, np.inf),
                                          beams.intensity, 0, rng, echo=spec.echo, ray_ids=scan_pos,
                                          hard_detected=beams.has, beam_end_m=end)
    has = np.zeros(n_beams, dtype=bool)
    has[ret.index] = True
    dist = np.zeros(n_beams, dtype=np.float32)
    dist[ret.index] = ret.range_m
    eff_b = np.zeros(n_beams, dtype=np.float32)
    eff_b[ret.index] = ret.intensity
    kind_b = np.zeros(n_beams, dtype=np.uint8)
    kind_b[ret.index] = ret.kind
    scale_b = np.ones(n_beams, dtype=np.float32)
    scale_b[ret.index] = ret.sigma_scale
    obj_b = np.where(kind_b == ReturnKind.HARD, beams.object_id, np.int32(-1)).astype(beams.object_id.dtype)
    return _Beams(has, dist, eff_b, obj_b, beams.hit_any, int(np.count_nonzero(ret.kind == ReturnKind.HARD)),
                  kind_b, scale_b)


def _records(spec: IbeoSpec, geo: _Geometry, scene: SceneOptics, beams: _Beams, sel: np.ndarray, full: np.ndarray,
             noise_key: np.uint64 | None, bias: np.ndarray, start: float) -> np.ndarray:
    """The returns' POINT_DTYPE records (M,), in firing order; noise (eq. 6.2) and range quantisation applied."""
    d = beams.distance_m[sel].astype(np.float32)
    layer = geo.layer_id[full].astype(np.uint16)
    oid = beams.object_id[sel]
    if spec.noise:
        eps = streams.normals(noise_key, geo.scanline_position[full])
        eps *= np.float32(spec.sigma_ray_m)
        if beams.kind is not None:
            eps *= beams.sigma_scale[sel]
        nd = d + bias.astype(np.float32)[layer] + eps
    else:
        nd = d.copy()
    if spec.quantize_range:
        step = np.float32(spec.range_resolution_m)
        nd = np.round(nd / step) * step
    u = geo.direction[full].astype(np.float32)
    rgb, semantic = scene.rgb_by_object, scene.semantic_class_by_object
    points = np.empty(len(sel), dtype=POINT_DTYPE)
    points["timestamp_s"] = start + geo.time_offset_s[full]
    points["yaw_rad"] = geo.yaw_rad[full]
    points["pitch_rad"] = geo.pitch_rad[full]
    points["distance_m"] = d
    points["distance_noisy_m"] = nd
    for axis, name in enumerate("xyz"):
        points[f"{name}_m"] = d * u[:, axis]
        points[f"{name}_noisy_m"] = nd * u[:, axis]
    points["object_id"] = oid
    points["r"], points["g"], points["b"] = rgb[oid, 0], rgb[oid, 1], rgb[oid, 2]
    points["laser_id"] = layer
    points["intensity"] = beams.intensity[sel]
    points["return_kind"] = np.uint8(ReturnKind.HARD)
    points["semantic_class"] = semantic[oid]
    if beams.kind is not None:
        kinds = beams.kind[sel]
        weather_point = kinds != ReturnKind.HARD
        points["return_kind"] = kinds
        for name in ("r", "g", "b"):
            points[name][weather_point] = 0
        points["semantic_class"][weather_point] = -1
    return points


def slice_bounds(spec: IbeoSpec, n_slices: int) -> list[tuple[int, int]]:
    """Split one scan into ``n_slices`` contiguous, non-empty time slices of mirror steps (thesis §6.5.2).

    Returns
    -------
    list of (first, last)
        Step ranges for :func:`simulate`'s ``request.part``, in time order, covering
        ``[0, steps_per_scan)`` without overlap; their lengths differ by at most
        one (:func:`railcert.sensors.lidar.velodyne.even_slices`).
    """
    return even_slices(spec.steps_per_scan, n_slices, what="mirror steps", error=LidarSpecError)
