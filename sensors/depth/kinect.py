"""Structured-light depth camera (Microsoft Kinect v1, PrimeSense): thesis §6.3.4 and §6.3.7.

One model, ``"kinect-v1"``:

* :class:`KinectSpec` -- frozen description of the sensor and its options
  (defaults with their sources below; :meth:`KinectSpec.from_options`
  rejects unknown option names, naming them);
* :func:`draw_speckle_map` -- the projector's pseudo-random speckle pattern,
  drawn from a ``numpy.random.Generator`` (same seed, same pattern);
* :func:`quantize_disparity` (eq. 6.4), :func:`matching_window` (the 9x9
  matching-window rule of §6.3.4.3) and :func:`fill_holes` (eq. 6.5) -- the
  depth-map post-processing as pure functions on small arrays;
* :func:`simulate` -- cast the camera and projector rays through a ray engine
  (:mod:`railcert.sensors.engines`) and return a :class:`~railcert.sensors.depth.frame.DepthFrame`.

Geometry and frames
-------------------
The sensor frame is REP 103 (x forward, y left, z up) with its origin at the
IR camera's projection centre; the camera's optical axis is +x.  The IR
camera is an ideal pinhole (no distortion) with ``width_px x height_px``
pixels, principal point at the image centre (``cx = W / 2``, ``cy = H / 2``)
and focal lengths from the fields of view, ``fx = (W / 2) / tan(fov_h / 2)``,
``fy = (H / 2) / tan(fov_v / 2)``.  Pixel ``(v, u)`` (row, column; row 0 at
the top, column 0 at the left of the image) looks through its centre: in the
OpenCV optical frame the ray is ``((u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, 1)``
normalised, rotated into the sensor frame with
:data:`railcert.harness.frames.OPTICAL_FROM_BODY`.

The projector is a second pinhole with the same intrinsics and parallel axes
(a rectified pair), ``baseline_m`` along the optical +x axis (to the right
of the IR camera, seen from behind the sensor), i.e. at ``(0, -baseline, 0)``
in the sensor frame.  BlenSor places it there (``kinect.py``:
``baseline = Vector([0.075, 0.0, 0.0])`` in the camera frame, x right), and so
does the device: seen from the front, "from left to right is an IR laser
projector, RGB camera, and IR camera" (AnandTech, *Microsoft Kinect: The
AnandTech Review*, 2010).  A point at depth ``z`` (along the optical axis)
seen at camera column ``u_c`` then lies at projector column
``u_p = u_c - d`` with the disparity

.. math::  d = \\frac{f_x\\, b}{z}, \\qquad z = \\frac{f_x\\, b}{d}.

Simulation (thesis §6.3.4.1, Figures 56-57)
-------------------------------------------
1. Cast one ray per camera pixel from the camera centre (scan-line order).
2. For every camera hit whose depth lies in ``[min_distance_m, max_distance_m]``
   cast a ray from the projector centre towards the hit point; the point is
   seen by both (``extras["visible_both"]``) when that ray reaches it
   unoccluded, ``t_projector >= |X - C_p| - occlusion_tolerance_m`` (a miss
   counts as unoccluded).  This is the thesis's two-step scheme with the roles
   of the two casts swapped: the thesis casts projector rays first and checks
   that the camera ray meets the same point; casting camera rays first gives
   the same both-visible points, indexed by camera pixel as a real Kinect's
   depth image is, with per-pixel ground truth for every pixel.
3. The disparity of every both-visible pixel is ``f_x b / z`` (plus Gaussian
   noise of ``sigma_disparity_px`` when ``noise``), quantised with eq. 6.4
   (:func:`quantize_disparity`, ``extras["disparity_measured_px"]``).
4. A pixel *sees a speckle* (``extras["speckle"]``) when the speckle map has a
   speckle at the point's projector pixel ``(v, floor(u + 0.5 - d))``, that
   pixel lies inside the pattern, and the surface reflectivity is > 0.
   The speckle map (640x480 in projector pixels, thesis §6.3.4.3) is fixed to
   the projector, so speckles move across the camera image with depth, as on
   the real sensor.
5. Matching window (§6.3.4.3, :func:`matching_window`), in the disparity map
   indexed by projector pixel as in BlenSor (``kinect.py`` stores
   ``all_quantized_disparities[projector_idx]`` and runs its 9x9 window over
   it and its speckle mask): every speckle takes the disparity of the camera
   pixel that sees it; a speckle is valid when more than
   ``window_min_fraction`` of the pattern's speckles in its ``window_px x
   window_px`` window are seen with a disparity within ``window_threshold_px``
   of its own, and its disparity becomes the weighted average of those
   agreeing disparities, quantised again (the sensor reports whole 1/8 px
   units; BlenSor re-quantises too: "Values need to be requantified").  Each
   camera pixel keeps the result of the speckle it sees; stored pixels whose
   depth leaves ``[min, max]`` after averaging are dropped.
   ``extras["window_valid"]`` marks the survivors (the *stored values*).
6. Hole filling (eq. 6.5, :func:`fill_holes`): every other pixel takes the
   disparity of the nearest stored value closer than ``fill_radius_px``.
7. Depth ``z = f_x b / d``; the frame stores the radial range along each
   pixel's own ray, ``range_m = z / ray_x`` (``ray_x`` the ray's optical-axis
   component), so that :attr:`DepthFrame.depth_m` (``range_m * ray_x``) gives
   the depth back; a filled pixel's range is measured along its own ray from
   the disparity it inherited.

Mirrors (thesis §6.3.5): with ``mirror_by_object`` both casts follow
mirrors (:func:`railcert.sensors.optics.trace_with_mirrors`).  A camera ray that
reflects sees the surface finally hit as its mirror image, along the pixel's
own ray at the total path length (a ghost behind the mirror); the projector
ray goes towards that same virtual point, and the point is measured only when
the projector ray reflects off the same first mirror, as often, and is not cut
short: the thesis's "measured only if both see it" through the mirror.

Outputs (``DepthFrame`` and its ``extras``)
-------------------------------------------
``range_clean_m`` is the camera ray's true hit distance (``inf`` for none),
``object_id`` its object, ``intensity`` the surface reflectivity (0 where
nothing is hit), ``range_m`` the reported range (NaN where invalid) and
``valid`` the reported pixels (stored or filled).  ``max_distance_m`` scales
the 16-bit image :meth:`DepthFrame.depth16` (§6.3.7:
``round(65535 d / max_distance)``).  ``extras`` (all ``(H, W)``):

* ``"disparity_px"`` -- float32, the reported disparity (NaN where invalid);
* ``"disparity_measured_px"`` -- float32, step 3's quantised disparity of every
  both-visible in-range pixel (NaN elsewhere);
* ``"visible_both"`` -- bool, camera and projector both see the point (in range);
* ``"speckle"`` -- bool, step 4;
* ``"window_valid"`` -- bool, step 5 (the stored values);
* ``"mirror_object_id"`` -- int32, the first mirror on the camera ray's path
  (-1 for none); only with an active ``mirror_by_object``.

Timing (thesis §6.4.1): a depth camera "scans the whole scene at once"; every
ray of a frame is cast at ``time_s`` (the exposure instant) with one sensor
pose ``sensor_pose_fn([time_s])``; moving objects are placed at ``time_s``.
A scan interval is a sequence of frames at ``rate_hz``, sliced and merged by
frame index (thesis §6.5.2, :func:`railcert.sensors.depth.frame.simulate_frames`).

Random streams: the speckle map is a property of the sensor instance (the
real projector's pattern never changes): draw it once with
:func:`draw_speckle_map` and pass it to every frame as ``speckle_map``; if it
is not given, :func:`simulate` draws it from ``rng`` first.  Then, when
``noise`` and ``sigma_disparity_px > 0``, one draw, the frame's noise key
(:func:`railcert.sensors.range.streams.draw_key`): pixel ``p`` (row-major)'s
disparity noise is ``sigma_disparity_px streams.normals(key, p)``, a pure
function of the key and the pixel, so the fused kernel computes it where it
computes the pixel.  (Until issue 15: one ``rng.standard_normal`` per
both-visible pixel, in row-major order.)  Nothing else is random; no global
RNG is touched.

On an engine that lends its trace (the Mitsuba engine's ``fused_trace``), a frame
without mirrors and textures makes steps 1-4 in one Dr.Jit kernel
(:func:`_lit_in_dr`) and the matching window of step 5 in a second one
(``speckle._window_on_pairs_dr``), the same bytes as the numpy path through
``cast``; the rest of steps 5-7 is numpy.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from railcert.harness.frames import rotate_components_f32
from railcert.harness.scene import SceneOptics
from railcert.sensors import optics
from railcert.sensors.engines.base import Engine
from railcert.sensors.range import FrameRequest, steps, streams
from railcert.sensors.range.device import (
    device_array,
    device_copies,
    frozen_kernel,
    opaque_constant,
    reflectivity_at_dr,
    reflectivity_table,
    rotate_by_rows_dr,
    rotation_rows_dr,
)

from .frame import DepthFrame
from .kinect_model import (
    KHOSHELHAM_SIGMA_DISPARITY_PX,
    MAX_RATE_HZ,
    MODEL,
    OPTION_NAMES,
    DepthSpecError,
    KinectSpec,
    _geometry,
    khoshelham_sigma_depth_m,
    _Geometry,
    depth_from_disparity,
    depth_step_m,
    disparity_from_depth,
    kinect_spec,
    pixel_rays,
    projector_position_sensor,
    quantize_disparity,
)
from .speckle import (
    SPECKLE_CELL_PX,
    SpeckleMap,
    _fill_sparse,
    _window_on_pairs,
    _window_on_pairs_dr,
    draw_speckle_map,
    fill_holes,
    matching_window,
    window_weights,
)

__all__ = [
    "MODEL",
    "OPTION_NAMES",
    "DepthSpecError",
    "KinectSpec",
    "kinect_spec",
    "KHOSHELHAM_SIGMA_DISPARITY_PX",
    "khoshelham_sigma_depth_m",
    "SpeckleMap",
    "draw_speckle_map",
    "quantize_disparity",
    "disparity_from_depth",
    "depth_from_disparity",
    "depth_step_m",
    "window_weights",
    "matching_window",
    "fill_holes",
    "pixel_rays",
    "projector_position_sensor",
    "simulate",
    "MAX_RATE_HZ",
    "SPECKLE_CELL_PX",
    "FrameRequest",
    "SceneOptics",
]



def _speckle_map_for(spec: KinectSpec, speckle_map, rng) -> SpeckleMap:
    if speckle_map is None:
        if rng is None:
            raise DepthSpecError("pass speckle_map=draw_speckle_map(spec, rng_instance) or an rng to draw it from")
        return draw_speckle_map(spec, rng)
    if not isinstance(speckle_map, SpeckleMap):
        speckle_map = SpeckleMap(np.asarray(speckle_map))
    if speckle_map.mask.shape != (spec.height_px, spec.width_px):
        raise DepthSpecError(
            f"speckle_map has shape {speckle_map.mask.shape}, the spec's image is {(spec.height_px, spec.width_px)}"
        )
    return speckle_map


@dataclass(frozen=True, eq=False)
class _Camera:
    """The camera rays as cast (pixels in scan-line order) and what they see."""

    cast: steps.Cast | None  # None from the fused kernel (_lit_in_dr, no mirrors)
    path_m: np.ndarray  # (N,) float32 the camera ray's path (cast.path_m), inf on a miss
    object_id: np.ndarray  # (N,) int32 the object finally hit, -1 for none
    intensity: np.ndarray  # (N,) float32 reflectivity at the hit, 0 on a miss
    depth_clean: np.ndarray | None  # (N,) float32 depth along the optical axis, inf on a miss (numpy path)
    in_range: np.ndarray | None  # (n,) pixels with min_distance_m <= depth <= max_distance_m (numpy path)


def simulate(spec: KinectSpec, engine: Engine, sensor_pose_fn: Callable[[np.ndarray], np.ndarray], *,
             scene: SceneOptics, request: FrameRequest) -> DepthFrame:
    """Simulate one depth image of a Kinect-v1-like structured-light camera (thesis §6.3.4).

    Parameters
    ----------
    spec : KinectSpec
    engine : railcert.sensors.engines.Engine
        ``engine.cast(origins (N, 3), directions (N, 3), time, check=False, coherent=True) -> Hits``.
    sensor_pose_fn : callable
        ``sensor_pose_fn(times ndarray of shape (1,)) -> ndarray of shape (1, 4, 4)``,
        ``T_world_sensor``; called once, with ``[request.start_time_s]``.
    scene : SceneOptics
        ``reflectivity_by_object`` (K,): diffuse reflectivity (0..1) at the
        sensor wavelength; a surface with reflectivity 0 shows no speckle.
        ``object_table`` is passed through to the frame.  ``mirror_by_object``
        (thesis §6.3.5), as in :func:`railcert.sensors.depth.tof.simulate`: the
        camera rays **and** the projector rays are traced with
        :func:`railcert.sensors.optics.trace_with_mirrors` (at most
        ``request.max_mirror_bounces`` reflections).  A camera pixel whose ray
        reflects sees the surface finally hit, ``X``, as if it lay along its own
        ray at the total path length ``L`` (the mirror image ``X'`` of ``X``, a
        ghost behind the mirror); ``range_clean_m`` is ``L``, the disparity that
        of ``X'``'s depth, ``object_id`` the object finally hit and
        ``extras["mirror_object_id"]`` (H, W) int32 the first mirror (-1 for
        none).  The projector lights ``X`` through the same mirror: its ray
        towards ``X'`` (a straight line in the unfolded, mirrored space, since a
        planar mirror maps the camera's and the projector's paths to the same
        virtual point) is traced as well, and the point is measured only if that
        ray reaches it, i.e. it reflects off the same first mirror, as often,
        and travels at least ``|X' - C_p| - occlusion_tolerance_m``.  Without
        mirrors on the path this is the plain rule of step 2.  ``materials``:
        textured ones (thesis §6.3.6) take their reflectivity at each camera hit
        point (the final segment's, after mirrors): ``intensity`` is that value
        and a pixel whose textured reflectivity is 0 shows no speckle.
    request : FrameRequest
        ``start_time_s``: the exposure instant (every ray is cast at it, thesis
        §6.4.1).  ``rng``: draws the speckle map when ``speckle_map`` is None,
        then the disparity noise's key when ``spec.noise`` and
        ``spec.sigma_disparity_px > 0`` (module docstring, "Random streams");
        may be None when neither is needed.
        ``speckle_map`` (:class:`SpeckleMap` or ndarray (H, W) bool): the sensor
        instance's pattern (:func:`draw_speckle_map`); give the same one to every
        frame of one instance.

    Returns
    -------
    DepthFrame
        See the module docstring for the fields and ``extras``.

    Raises
    ------
    DepthSpecError
        Bad lookups, poses, speckle map or mirror table, a needed rng missing,
        or request fields the camera does not model (``part``, ``weather``, a laser bias).
    """
    request.check_supported(("rng", "speckle_map"), sensor="structured-light camera", error=DepthSpecError)
    geo = _geometry(spec)
    time_s = float(request.start_time_s)
    pattern = _speckle_map_for(spec, request.speckle_map, request.rng)
    draw_noise = spec.noise and spec.sigma_disparity_px > 0.0
    if draw_noise:
        steps.require_generator(request.rng, "disparity noise is on", error=DepthSpecError)
    pose = steps.sensor_poses(sensor_pose_fn, np.array([time_s]), error=DepthSpecError)[0]
    # the frame's noise key (the stream contract: drawn after the speckle map)
    noise_key = streams.draw_key(request.rng) if draw_noise else None
    fused = steps.fused_hits(engine, scene)
    if fused is not None:
        camera, images, candidate, cand_d, cand_pixel = _lit_in_dr(fused, spec, geo, pattern, pose, time_s, scene,
                                                                  noise_key)
    else:
        mirrors = scene.active_mirrors
        camera = _camera(spec, geo, engine, pose, time_s, scene, request.max_mirror_bounces)
        both = _lit(spec, geo, engine, pose, time_s, camera, mirrors, request.max_mirror_bounces)
        # 3. disparity (+ noise), quantised with eq. 6.4
        fb = np.float32(spec.focal_baseline_px_m)
        d_true = fb / np.take(camera.depth_clean, both)
        if draw_noise:  # noise may make d negative
            d_meas = d_true + streams.normals(noise_key, both) * np.float32(spec.sigma_disparity_px)
            d_q = quantize_disparity(d_meas, spec.disparity_step_px)
        else:  # eq. 6.4 for d > 0, in three passes
            step = np.float32(spec.disparity_step_px)
            d_q = np.floor(d_true / step + np.float32(0.5)) * step
        candidate, cand_d, cand_pixel = _speckle_candidates(geo, pattern, camera.intensity, both, d_true, d_q)
        images = _Images.of(spec, both, d_q)
    stored, stored_d = _window_matches(spec, pattern, candidate, cand_d, cand_pixel, fused)
    # 6. hole filling (eq. 6.5)
    n = spec.height_px * spec.width_px
    if spec.fill_radius_px > 0.0 and len(stored):
        disparity = _fill_sparse(stored, stored_d, (spec.height_px, spec.width_px), spec.fill_radius_px).reshape(-1)
    else:
        disparity = np.full(n, np.nan, dtype=np.float32)
        disparity[stored] = stored_d
    return _frame(spec, geo, pose, time_s, scene, camera, disparity, images, candidate, stored)


def _camera(spec: KinectSpec, geo: _Geometry, engine: Engine, pose: np.ndarray, time_s: float, scene: SceneOptics,
            max_bounces: int) -> _Camera:
    """1. camera rays, one per pixel in scan-line order (unit by construction), and what they hit.

    The directions' components contiguous (Fortran order) and the one origin as a
    broadcast go to the engine without a copy; rotated without BLAS
    (railcert.harness.frames.rotate_components_f32: a threaded sgemm stalls beside
    Dr.Jit's threads).
    """
    n = spec.height_px * spec.width_px
    directions = rotate_components_f32(pose[:3, :3], geo.ray_x, geo.ray_y, geo.ray_z, order="F")
    origins = np.broadcast_to(pose[:3, 3].astype(np.float32), (n, 3))  # one origin, not n copies (check_rays)
    # the camera path: with mirrors the ghost's range along the pixel ray
    cast = steps.cast_rays(engine, origins, directions, time_s, mirrors=scene.active_mirrors, max_bounces=max_bounces)
    object_id = cast.hits.object_id
    steps.check_object_ids(object_id, scene.n_objects, misses=True, error=DepthSpecError)
    # object id -1 (no hit) reads the leading 0
    intensity = np.take(np.concatenate([np.zeros(1, np.float32), scene.reflectivity_by_object]), object_id + 1)
    if optics.has_texture(scene.materials):
        hit = np.flatnonzero(object_id >= 0)
        intensity[hit] = steps.hit_reflectivity(cast, hit, np.take(object_id, hit), scene)
    depth_clean = cast.path_m * geo.ray_x  # inf on a miss
    in_range_mask = (depth_clean >= np.float32(spec.min_distance_m)) & (depth_clean <= np.float32(spec.max_distance_m))
    return _Camera(cast, cast.path_m, object_id, intensity, depth_clean, np.flatnonzero(in_range_mask))


def _lit(spec: KinectSpec, geo: _Geometry, engine: Engine, pose: np.ndarray, time_s: float, camera: _Camera,
         mirrors: np.ndarray | None, max_bounces: int) -> np.ndarray:
    """2. the in-range pixels the projector lights (Figures 56-57): its rays towards the camera's hit points.

    Built column by column in the sensor frame (q = t r - C_p, C_p = (0, -b, 0)) and rotated once.
    """
    in_range, t_cam = camera.in_range, camera.cast.path_m
    n = spec.height_px * spec.width_px
    if len(in_range) == n:
        t_in, rx, ry, rz = t_cam, geo.ray_x, geo.ray_y, geo.ray_z
    else:
        t_in = t_cam[in_range]
        rx, ry, rz = geo.ray_x[in_range], geo.ray_y[in_range], geo.ray_z[in_range]
    projector_s = projector_position_sensor(spec)
    projector_w = (pose[:3, :3] @ projector_s + pose[:3, 3]).astype(np.float32)
    qx, qy, qz = t_in * rx, t_in * ry, t_in * rz
    qx -= np.float32(projector_s[0])
    qy -= np.float32(projector_s[1])
    qz -= np.float32(projector_s[2])
    distance = np.sqrt(qx * qx + qy * qy + qz * qz)
    inverse = np.float32(1.0) / distance
    qx *= inverse
    qy *= inverse
    qz *= inverse
    projector_directions = rotate_components_f32(pose[:3, :3], qx, qy, qz, order="F")
    k = len(in_range)
    projector = steps.cast_rays(engine, np.broadcast_to(projector_w, (k, 3)), projector_directions, time_s,
                                mirrors=mirrors, max_bounces=max_bounces)
    if projector.trace is None:
        seen = projector.hits.t_hit >= distance - np.float32(spec.occlusion_tolerance_m)
    else:
        # towards the camera point's mirror image X' (mirror_by_object in simulate): the projector lights X
        # through the same mirror, as often, unoccluded
        trace, ptrace = camera.cast.trace, projector.trace
        seen = ptrace.path_length_m >= distance - np.float32(spec.occlusion_tolerance_m)
        seen &= ptrace.first_mirror_id == trace.first_mirror_id[in_range]
        seen &= ptrace.bounces == trace.bounces[in_range]
    return in_range if seen.all() else in_range[np.flatnonzero(seen)]


@dataclass(frozen=True, eq=False)
class _Images:
    """Step 3's per-pixel images (N,): ``extras["visible_both"]`` and ``extras["disparity_measured_px"]``."""

    visible_both: np.ndarray  # bool
    measured: np.ndarray  # float32, the quantised disparity of the both-visible pixels, NaN elsewhere

    @classmethod
    def of(cls, spec: KinectSpec, both: np.ndarray, d_q: np.ndarray) -> _Images:
        n = spec.height_px * spec.width_px
        measured = np.full(n, np.nan, dtype=np.float32)
        measured[both] = d_q
        visible_both = np.zeros(n, dtype=bool)
        visible_both[both] = True
        return cls(visible_both, measured)


def _speckle_candidates(geo: _Geometry, pattern: SpeckleMap, intensity: np.ndarray, both: np.ndarray,
                        d_true: np.ndarray, d_q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """4. the pixels that see a speckle: ``candidate`` pixels, their disparities and their projector pixels."""
    # speckle at the point's projector pixel (v, floor(u + 0.5 - d)), inside the pattern, reflectivity > 0.
    # The projector column is floor(u + 0.5 - d) = u - shift with shift = ceil(d - 0.5) >= 0,
    # so the projector pixel's flat index is the camera pixel's minus shift.
    shift = np.ceil(d_true - np.float32(0.5)).astype(np.int32)
    pixel = both.astype(np.int32) - shift
    has_speckle = np.take(pattern.mask.reshape(-1), pixel, mode="clip")
    has_speckle &= np.take(geo.column, both) >= shift
    sel = np.flatnonzero(has_speckle)
    sel = sel[np.take(intensity, np.take(both, sel)) > 0.0]
    return np.take(both, sel), np.take(d_q, sel), np.take(pixel, sel)


def _window_matches(spec: KinectSpec, pattern: SpeckleMap, candidate: np.ndarray, cand_d: np.ndarray,
                    cand_pixel: np.ndarray, fused=None) -> tuple[np.ndarray, np.ndarray]:
    """5. the candidates whose matching window holds, and their disparities: ``stored, stored_d``.

    With ``fused`` (the engine's fused trace) the window rule runs as a Dr.Jit kernel
    (``speckle._window_on_pairs_dr``, the numpy function's bits).
    """
    # matching window (§6.3.4.3) in the projector-indexed map (as BlenSor), re-quantised,
    # range check; each camera pixel keeps the result of the speckle it sees.
    if spec.window and len(candidate):
        pairs = pattern.window_pairs(spec.window_px)
        speckle_id = np.take(pairs.speckle_of_pixel, cand_pixel)
        value = np.full(len(pairs.pixel), np.nan, dtype=np.float32)
        value[speckle_id] = cand_d  # a speckle seen by several pixels keeps one of their values
        options = dict(threshold_px=spec.window_threshold_px, min_fraction=spec.window_min_fraction)
        window = None if fused is None else _window_on_pairs_dr(fused.dr, fused.m, pairs, value, **options)
        average, ok = _window_on_pairs(pairs, value, **options) if window is None else window
        ok_c = np.take(ok, speckle_id)
        stored = candidate[ok_c]
        stored_d = quantize_disparity(np.take(average, speckle_id[ok_c]), spec.disparity_step_px)
    else:
        stored, stored_d = candidate, cand_d
    with np.errstate(divide="ignore"):
        stored_z = np.float32(spec.focal_baseline_px_m) / stored_d
    keep = (stored_d > 0) & (stored_z >= np.float32(spec.min_distance_m))
    keep &= stored_z <= np.float32(spec.max_distance_m)
    return stored[keep], stored_d[keep]


def _frame(spec: KinectSpec, geo: _Geometry, pose: np.ndarray, time_s: float, scene: SceneOptics, camera: _Camera,
           disparity: np.ndarray, images: _Images, candidate: np.ndarray, stored: np.ndarray) -> DepthFrame:
    """7. depth -> radial range along each pixel's own ray, and the frame with its extras."""
    n = spec.height_px * spec.width_px
    valid = np.isfinite(disparity)
    with np.errstate(divide="ignore", invalid="ignore"):
        range_m = np.float32(spec.focal_baseline_px_m) / disparity / geo.ray_x
    speckle = np.zeros(n, dtype=bool)
    speckle[candidate] = True
    window_valid = np.zeros(n, dtype=bool)
    window_valid[stored] = True
    image = (spec.height_px, spec.width_px)
    extras = {
        "disparity_px": disparity.reshape(image),
        "disparity_measured_px": images.measured.reshape(image),
        "visible_both": images.visible_both.reshape(image),
        "speckle": speckle.reshape(image),
        "window_valid": window_valid.reshape(image),
    }
    if camera.cast is not None:
        return DepthFrame.of_cast(
            spec, camera.cast, start_time_s=time_s, pose=pose, rays_sensor=geo.rays_image, range_m=range_m,
            valid=valid, intensity=camera.intensity, max_distance_m=spec.max_distance_m, scene=scene, extras=extras)
    return DepthFrame.of_pixels(
        spec, range_clean_m=camera.path_m, object_id=camera.object_id, start_time_s=time_s, pose=pose,
        rays_sensor=geo.rays_image, range_m=range_m, valid=valid, intensity=camera.intensity,
        max_distance_m=spec.max_distance_m, scene=scene, extras=extras)


def _lit_in_dr(fused, spec: KinectSpec, geo: _Geometry, pattern: SpeckleMap, pose: np.ndarray, time_s: float,
               scene: SceneOptics, noise_key: np.uint64 | None) -> tuple[_Camera, _Images, np.ndarray, np.ndarray,
                                                                         np.ndarray]:
    """Steps 1-4 in one Dr.Jit kernel (issue 15): camera rays, projector rays, disparities, speckles; the numpy bits.

    Per pixel lane: the camera ray (:func:`_camera`'s rotation, ``rotate_components_f32``'s float32
    operations in its order) traced by the engine's own steps
    (:attr:`~railcert.sensors.engines.mitsuba_engine.FusedTrace.hits`), the reflectivity and the depth;
    for the in-range pixels the projector ray towards the hit (:func:`_lit`'s float32 operations in its
    order) traced in the same kernel, the other lanes inactive instead of compacted away (a ray's hit
    does not depend on its packet's other rays); then eq. 6.4's disparity with the pixel's
    counter-based noise (``streams.normals_dr``) and the speckle test of :func:`_speckle_candidates`.
    Dr.Jit's portable target has fast math off, so every operation rounds as numpy's.  Returns the
    camera, step 3's images and the speckle candidates (pixels, disparities, projector pixels).

    Replayed, not traced (issue 15): on a static scene (no moving actors) the kernel runs under
    ``dr.freeze`` (:func:`_replayed`), every value it reads an input (:class:`_LitInputs`), as the ToF
    camera's does (``railcert.sensors.depth.tof``); with moving actors it is traced each frame.
    """
    dr, m = fused.dr, fused.m
    c32 = functools.partial(opaque_constant, dr, m)
    projector_s = projector_position_sensor(spec)
    projector_w = (pose[:3, :3] @ projector_s + pose[:3, 3]).astype(np.float32)
    constants = {"min_distance_m": c32(spec.min_distance_m, "kinect.min_distance_m"),
                 "max_distance_m": c32(spec.max_distance_m, "kinect.max_distance_m"),
                 "occlusion_tolerance_m": c32(spec.occlusion_tolerance_m, "kinect.occlusion_tolerance_m"),
                 "focal_baseline_px_m": c32(spec.focal_baseline_px_m, "kinect.focal_baseline_px_m"),
                 "disparity_step_px": c32(spec.disparity_step_px, "kinect.disparity_step_px"),
                 "sigma_disparity_px": c32(spec.sigma_disparity_px, "kinect.sigma_disparity_px"),
                 # opaque, each its own: -0.0 stays -0.0
                 "projector": tuple(c32(c, f"kinect.projector_{axis}") for c, axis in zip(projector_s, "xyz"))}
    shape = _LitShape(dr=dr, m=m, n=spec.height_px * spec.width_px, noise=noise_key is not None,
                      hits_groups=fused.hits_groups)
    inputs = _LitInputs(
        tables=_device_tables(m, geo, pattern), rotation=rotation_rows_dr(dr, m, pose[:3, :3]),
        camera=dr.opaque(m.Point3f, pose[:3, 3].astype(np.float32).tolist()),
        projector=dr.opaque(m.Point3f, projector_w.tolist()),
        reflectivity=reflectivity_table(dr, m, scene.reflectivity_by_object), constants=constants,
        noise_key=dr.opaque(m.UInt64, int(noise_key)) if noise_key is not None else None, groups=fused.groups)
    if fused.hits_groups is not None:
        out = _replayed(dr)(shape, inputs)
    else:
        out = _lit_kernel(shape, inputs, lambda ray, active=None: fused.hits(ray, time_s, active=active))
    t_cam, oid, intensity, both, measured, candidate, pixel = out
    object_id = oid.numpy()
    steps.check_object_ids(object_id, scene.n_objects, misses=True, error=DepthSpecError)
    lit = np.flatnonzero(candidate.numpy())
    measured_np = measured.numpy()
    return (_Camera(None, t_cam.numpy(), object_id, intensity.numpy(), None, None),
            _Images(both.numpy(), measured_np), lit, np.take(measured_np, lit), np.take(pixel.numpy(), lit))


class _LitShape(NamedTuple):
    """What decides the kernel's code besides its inputs' types (Python values: ``dr.freeze`` keys on them)."""

    dr: Any
    m: Any
    n: int  # pixels
    noise: bool
    hits_groups: Any  # FusedTrace.hits_groups, or None with moving actors


@dataclass(frozen=True, eq=False)
class _LitInputs:
    """Every Dr.Jit value the kernel reads (a PyTree: a replay reads these, the current frame's)."""

    tables: tuple  # _device_tables: the camera rays' components and columns, the pattern's mask
    rotation: tuple  # the pose's rotation, 3 rows of 3 opaque Float (railcert.sensors.range.device.rotation_rows_dr)
    camera: Any  # Point3f: the camera's centre in the world, opaque
    projector: Any  # Point3f: the projector's centre in the world, opaque
    reflectivity: Any  # the scene's ReflectivityTable
    constants: dict  # the spec's constants by role (opaque_constant)
    noise_key: Any  # UInt64, or None without noise
    groups: tuple  # the engine's static scenes (FusedTrace.groups; empty with moving actors)


@functools.cache
def _replayed(dr: Any) -> Any:
    """:func:`_lit_kernel` under ``dr.freeze`` (:func:`~railcert.sensors.range.device.frozen_kernel`), the traces
    from the inputs' groups."""

    def frame(shape: _LitShape, inputs: _LitInputs) -> tuple:
        def hits(ray, active=None):
            return shape.hits_groups(shape.dr, shape.m, inputs.groups, ray, active)

        return _lit_kernel(shape, inputs, hits)

    return frozen_kernel(dr, frame)


def _lit_kernel(shape: _LitShape, inp: _LitInputs, hits: Callable) -> tuple:
    """:func:`_lit_in_dr`'s kernel, launched: ``t_cam, oid, intensity, both, measured, candidate, pixel``.

    Reads only ``inp``, the Python values of ``shape`` and what ``hits(ray, active=None) -> (t, object id,
    normal)`` traces (``dr.freeze`` replays it).
    """
    dr, m, n, c = shape.dr, shape.m, shape.n, inp.constants
    ray_x, ray_y, ray_z, column, speckle_at = inp.tables

    def rotated(x, y, z):  # _camera's and _lit's rotate_components_f32
        return rotate_by_rows_dr(m, inp.rotation, x, y, z)

    camera = m.Ray3f(inp.camera, rotated(ray_x, ray_y, ray_z))
    t_cam, oid, _normal = hits(camera)
    intensity = reflectivity_at_dr(dr, m, inp.reflectivity, oid)  # a miss: 0
    depth_clean = t_cam * ray_x  # inf on a miss
    in_range = (depth_clean >= c["min_distance_m"]) & (depth_clean <= c["max_distance_m"])
    # 2. the projector's ray towards the camera's hit point (sensor frame q = t r - C_p, then rotated)
    c_p = c["projector"]
    qx, qy, qz = t_cam * ray_x - c_p[0], t_cam * ray_y - c_p[1], t_cam * ray_z - c_p[2]
    distance = dr.sqrt((qx * qx + qy * qy) + qz * qz)
    inverse = 1.0 / distance
    projector = m.Ray3f(inp.projector, rotated(qx * inverse, qy * inverse, qz * inverse))
    t_projector, _oid, _n = hits(projector, active=in_range)
    both = in_range & (t_projector >= distance - c["occlusion_tolerance_m"])
    # 3. disparity (+ noise), quantised with eq. 6.4
    d_true = c["focal_baseline_px_m"] / depth_clean
    step = c["disparity_step_px"]
    if shape.noise:  # quantize_disparity: sgn(d) floor(|d| / step + 1/2) step; numpy's sgn(-0) is +0
        eps = streams.normals_dr(dr, m, inp.noise_key, dr.arange(m.UInt32, n))
        d_meas = d_true + eps * c["sigma_disparity_px"]
        sign = dr.select(d_meas > 0.0, 1.0, dr.select(d_meas < 0.0, -1.0, dr.select(dr.isnan(d_meas), d_meas, 0.0)))
        d_q = (sign * dr.floor(dr.abs(d_meas) / step + 0.5)) * step
    else:
        d_q = dr.floor(d_true / step + 0.5) * step
    measured = dr.select(both, d_q, np.nan)
    # 4. the speckle at the projector pixel p - ceil(d - 1/2) (_speckle_candidates), on a surface that reflects
    shift = m.Int32(dr.ceil(dr.select(both, d_true, 0.0) - 0.5))
    pixel = m.Int32(dr.arange(m.UInt32, n)) - shift
    has_speckle = dr.gather(m.Bool, speckle_at, m.UInt32(dr.clip(pixel, 0, n - 1)))  # numpy's take(mode="clip")
    candidate = both & has_speckle & (column >= shift) & (intensity > 0.0)
    dr.eval(t_cam, oid, intensity, both, measured, candidate, pixel)
    return t_cam, oid, intensity, both, measured, candidate, pixel


def _device_tables(m, geo: _Geometry, pattern: SpeckleMap) -> tuple:
    """The camera's ray components and columns and the pattern's mask as Dr.Jit arrays, made once each."""
    tables = device_copies(geo, m, lambda: tuple(device_array(t, a) for t, a in (
        (m.Float, geo.ray_x), (m.Float, geo.ray_y), (m.Float, geo.ray_z), (m.Int32, geo.column))))
    return (*tables, device_copies(pattern, m, lambda: device_array(m.Bool, pattern.mask.reshape(-1))))
