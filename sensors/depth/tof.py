"""Time-of-flight (ToF) camera of the MESA SwissRanger SR4000 kind: thesis §6.3.3.

A continuous-wave ToF camera lights the whole scene with light modulated at
``f_mod`` and measures, per pixel, the phase delay of the returning
modulation.  The model here:

* :class:`TofSpec` -- frozen description of the camera and its options
  (defaults from the data-sheet values in :data:`MODELS`, each with its source);
* :func:`pixel_rays` -- the unit ray of every pixel (pinhole model);
* :func:`non_ambiguity_range_m`, :func:`phase_wrap`, :func:`backfold_eq63`,
  :func:`phase_of_range`, :func:`range_from_phase` -- the phase measurement and
  its back-folding;
* :func:`amplitude` -- the returned signal amplitude (Lambertian, 1/d^2);
* :func:`simulate` -- cast every pixel's ray through a ray engine
  (:mod:`railcert.sensors.engines`) in one vectorised call and return a
  :class:`~railcert.sensors.depth.frame.DepthFrame`.

Pixel grid and frames
---------------------
The sensor frame follows REP 103 (x forward = optical axis, y left, z up).
Pixel ``(v, u)`` (row ``v`` from the top, column ``u`` from the left, as the
image is stored) is a pinhole pixel of the OpenCV optical frame (x right,
y down, z forward; :data:`railcert.harness.frames.OPTICAL_FROM_BODY`): its centre lies
at ``(u + 0.5, v + 0.5)`` in pixel-edge coordinates, the principal point at
the image centre ``(c_x, c_y) = (W / 2, H / 2)``, and the focal lengths are
those that make the *outer pixel edges* span the field of view,

.. math::

    f_x = \\frac{W/2}{\\tan(\\mathrm{fov}_h/2)}, \\qquad
    f_y = \\frac{H/2}{\\tan(\\mathrm{fov}_v/2)} .

For the SR4000 (176 x 144 px, 43.6 x 34.6 deg) that is ``f_x = 220.02 px`` and
``f_y = 231.17 px``: the data sheet's two angles are not those of square pixels
behind one focal length (BlenSor's ``tof.py`` derives the same non-square
pixel pitch, 0.0453 x 0.0430 mm behind its 10 mm lens).  Lens distortion is not
modelled (the SR4000's driver can undistort; BlenSor lists it as an open item too).
The ray of pixel ``(v, u)`` in the optical frame is ``normalise((u + 0.5 - c_x)
/ f_x, (v + 0.5 - c_y) / f_y, 1)`` and in the sensor frame
``OPTICAL_FROM_BODY.T`` times that: row 0 looks up (+z), column 0 looks left
(+y).

Measurement (thesis §6.3.3 and beyond)
--------------------------------------
1. *Clean range* ``d``: the engine's first-hit distance along the pixel ray
   (``DepthFrame.range_clean_m``; the true path, never folded).
2. *Amplitude* (``DepthFrame.intensity``): :func:`amplitude`,
   ``A = rho cos(theta) (1 m / d)^2``, relative to a white (rho = 1)
   Lambertian surface facing the camera at 1 m.
3. *Validity (confidence)*: a pixel is valid when its ray hits a surface
   within ``max_distance_m`` (:attr:`TofSpec.scan_distance_m`) and
   ``A >= amplitude_threshold`` (and ``A > 0``:
   a surface seen edge-on returns nothing, whatever the threshold).
4. *Noise* (``noise=True``): ``d + eps``, ``eps ~ N(0, sigma)``; ``sigma`` is
   ``sigma_m`` for ``noise_model="constant"`` (the thesis's per-ray noise) or
   ``sigma_m sqrt(reference_amplitude / A)`` for ``"amplitude"`` (photon shot
   noise, Lange and Seitz 2001, doi:10.1109/3.910455; the default).  Anchored at
   a measurement by the default ``reference_amplitude=SR4000_REFERENCE_AMPLITUDE``: the
   data sheet's 4 mm repeatability (BlenSor's transcription; the data sheet's
   own test conditions could not be read) is then the image-mean scatter of a
   white wall at 1.30 m, which Chiabrando et al. (2009, Sensors 9(12), 10080,
   doi:10.3390/s91210080) measured as 4.0 mm (8.5 ms integration) and 3.7 mm
   (9.75 ms), and the scatter grows as ``d / sqrt(rho)`` for a wall at
   distance ``d`` of reflectivity ``rho``
   (``sensors/depth/tests/test_tof_noise_anchor.py``).  ``noise_model="constant"``
   gives the thesis's flat 4 mm.  ``eps`` of pixel ``p`` (row-major) is the
   counter-based normal ``streams.normals(key, p)`` of the frame's one noise
   key (:func:`simulate`'s ``request``).
5. *Back-folding* of the noisy range (``backfolding``): ``"phase"`` (default,
   the general phase wrap, ``(d + eps) mod (c / (2 f_mod))``), ``"eq6.3"``
   (the thesis's and BlenSor's single fold at ``max_distance / 2``) or
   ``"none"``.  Noise is added before the fold, as the phase is what is noisy
   (and as BlenSor's ``tof.py`` does it).
6. ``DepthFrame.range_m`` is the result on valid pixels, NaN elsewhere.

Time
----
The thesis (§6.4.1) treats a ToF frame as one instant: "the scan happens at a
single point in time".  ``time_s`` is that instant (take the middle of the
exposure); the sensor pose and every moving object are evaluated at it.  The
integration time (SR4000: 0.3 ms + n x 0.1 ms, n = 0..255, per the Player
swissranger driver documentation) and the motion blur and mixed pixels it
causes are not modelled.  A scan interval is a sequence of frames at
``rate_hz``, sliced and merged by frame index (thesis §6.5.2,
:func:`railcert.sensors.depth.frame.simulate_frames`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from railcert.harness.frames import OPTICAL_FROM_BODY, rotate_components_f32
from railcert.harness.scene import SceneOptics
from railcert.sensors import optics
from railcert.sensors.engines.base import Engine
from railcert.sensors.range import FrameRequest, steps, streams
from railcert.sensors.range.device import (
    device_array,
    frozen_kernel,
    opaque_constant,
    reflectivity_at_dr,
    reflectivity_table,
    rotate_by_rows_dr,
    rotation_rows_dr,
)

from .frame import DepthFrame
from .tof_model import (
    BACKFOLDING_MODES,
    DEFAULT_AMPLITUDE_THRESHOLD,
    DEFAULT_MODEL,
    CHIABRANDO_2009_SIGMA_M_BY_INTEGRATION_MS,
    CHIABRANDO_2009_WALL_DISTANCE_M,
    MODELS,
    NOISE_MODELS,
    OPTION_NAMES,
    SPEED_OF_LIGHT_M_S,
    TofModel,
    TofSpec,
    TofSpecError,
    SR4000_REFERENCE_AMPLITUDE,
    TofVariant,
    non_ambiguity_range_m,
    tof_spec,
    wall_reference_amplitude,
)

__all__ = [
    "SPEED_OF_LIGHT_M_S",
    "TofSpecError",
    "TofModel",
    "TofVariant",
    "MODELS",
    "DEFAULT_MODEL",
    "OPTION_NAMES",
    "BACKFOLDING_MODES",
    "NOISE_MODELS",
    "TofSpec",
    "tof_spec",
    "pixel_rays",
    "non_ambiguity_range_m",
    "phase_wrap",
    "backfold_eq63",
    "phase_of_range",
    "range_from_phase",
    "amplitude",
    "max_valid_range_m",
    "simulate",
    "DEFAULT_AMPLITUDE_THRESHOLD",
    "CHIABRANDO_2009_SIGMA_M_BY_INTEGRATION_MS",
    "CHIABRANDO_2009_WALL_DISTANCE_M",
    "SR4000_REFERENCE_AMPLITUDE",
    "wall_reference_amplitude",
    "FrameRequest",
    "SceneOptics",
]


@functools.lru_cache(maxsize=8)
def _rays(width_px: int, height_px: int, fov_h_deg: float, fov_v_deg: float) -> np.ndarray:
    fx = 0.5 * width_px / math.tan(math.radians(fov_h_deg) / 2.0)
    fy = 0.5 * height_px / math.tan(math.radians(fov_v_deg) / 2.0)
    x_opt = (np.arange(width_px) + 0.5 - 0.5 * width_px) / fx
    y_opt = (np.arange(height_px) + 0.5 - 0.5 * height_px) / fy
    optical = np.empty((height_px, width_px, 3))
    optical[..., 0] = x_opt[None, :]
    optical[..., 1] = y_opt[:, None]
    optical[..., 2] = 1.0
    optical /= np.linalg.norm(optical, axis=-1, keepdims=True)
    # body = OPTICAL_FROM_BODY^T optical, row-vector form: optical @ OPTICAL_FROM_BODY
    rays = (optical @ OPTICAL_FROM_BODY).astype(np.float32)
    rays.setflags(write=False)
    return rays


@functools.lru_cache(maxsize=8)
def _ray_components(width_px: int, height_px: int, fov_h_deg: float, fov_v_deg: float) -> tuple:
    """The x, y, z components of :func:`_rays`, as three contiguous read-only float32 arrays."""
    rays = _rays(width_px, height_px, fov_h_deg, fov_v_deg).reshape(-1, 3)
    out = tuple(np.ascontiguousarray(rays[:, k]) for k in range(3))
    for a in out:
        a.setflags(write=False)
    return out


def pixel_rays(spec: TofSpec) -> np.ndarray:
    """Unit ray of every pixel in the sensor frame (REP 103), read-only ndarray of shape (H, W, 3) float32.

    Pixel ``(v, u)`` looks along ``OPTICAL_FROM_BODY.T @ normalise(((u + 0.5 -
    W/2) / f_x, (v + 0.5 - H/2) / f_y, 1))`` (module docstring).
    """
    return _rays(spec.width_px, spec.height_px, spec.fov_h_deg, spec.fov_v_deg)


# ---------------------------------------------------------------------------------------------
# Phase measurement and back-folding (thesis §6.3.3, eq. 6.3)
# ---------------------------------------------------------------------------------------------



def _wrap(d: np.ndarray, r: float):
    """``(d mod r, floor(d / r))`` for a float array; the fold clipped into ``[0, r)`` against rounding."""
    dtype = d.dtype.type
    r = dtype(r)
    wraps = np.floor(d * (dtype(1) / r))
    folded = d - wraps * r
    # d * (1 / r) may round across an integer: keep the fold in [0, r)
    np.clip(folded, dtype(0), np.nextafter(r, dtype(0)), out=folded)
    return folded, wraps


def phase_wrap(distance_m: ArrayLike, modulation_frequency_hz: float) -> np.ndarray:
    """Range a CW ToF camera reports for a true range: ``d mod (c / (2 f_mod))``.

    The general back-folding: the measured phase ``4 pi f_mod d / c`` is known
    only modulo 2 pi, so every range is folded into ``[0, c / (2 f_mod))``,
    however many times it exceeds it (a negative noisy range folds to just
    below ``c / (2 f_mod)``).  Float32 input stays float32; computed as
    ``d - floor(d / R) R`` (within one ulp of ``numpy.mod``, 15x faster), the
    same arithmetic :func:`simulate` uses.

    Parameters
    ----------
    distance_m : float or ndarray
    modulation_frequency_hz : float

    Returns
    -------
    ndarray
    """
    d = np.asarray(distance_m)
    d = d.astype(np.float32 if d.dtype == np.float32 else np.float64, copy=False)
    return _wrap(d.reshape(-1), non_ambiguity_range_m(modulation_frequency_hz))[0].reshape(d.shape)


def backfold_eq63(distance_m: ArrayLike, max_distance_m: float) -> np.ndarray:
    """Thesis eq. 6.3 (BlenSor's ToF back-folding), exactly as printed.

    .. math::

        dist_{backfolding} = \\begin{cases} dist_{real}, & dist_{real} < \\frac{maxdistance}{2} \\\\
        dist_{real} - \\frac{maxdistance}{2}, & \\text{else} \\end{cases}

    "all distance measurements in the upper half of the maximum scanning
    distance [are] mapped into the lower half".  This is one fold: it equals
    the general :func:`phase_wrap` with non-ambiguity range ``maxdistance /
    2`` for ``0 <= d < maxdistance`` (where BlenSor's rays end), and differs
    beyond (``d - maxdistance / 2`` is not folded again).

    Parameters
    ----------
    distance_m : float or ndarray
    max_distance_m : float
        eq. 6.3's ``maxdistance``.

    Returns
    -------
    ndarray
    """
    d = np.asarray(distance_m)
    dtype = np.float32 if d.dtype == np.float32 else np.float64
    d = d.astype(dtype, copy=False)
    half = dtype(0.5 * float(max_distance_m))
    return np.where(d < half, d, d - half).astype(dtype, copy=False)


def phase_of_range(distance_m: ArrayLike, modulation_frequency_hz: float) -> np.ndarray:
    """Measured phase delay ``phi = (4 pi f_mod d / c) mod 2 pi`` of a target at range ``d`` (rad)."""
    d = np.asarray(distance_m, dtype=np.float64)
    return np.mod(4.0 * math.pi * float(modulation_frequency_hz) * d / SPEED_OF_LIGHT_M_S, 2.0 * math.pi)


def range_from_phase(phase_rad: ArrayLike, modulation_frequency_hz: float, n_wraps: ArrayLike = 0) -> np.ndarray:
    """Range of a phase measurement with ``n`` whole wraps: ``d = c (phi + 2 pi n) / (4 pi f_mod)``.

    The thesis (§6.3.3) prints ``c (phi + n 2 pi) / omega`` "where omega is the
    modulation frequency".  With omega the angular frequency ``2 pi f_mod``
    that is the round-trip path, twice the range; the one-way range needs the
    extra factor 1/2 used here (``omega = 4 pi f_mod`` in the printed form).
    """
    phi = np.asarray(phase_rad, dtype=np.float64)
    return SPEED_OF_LIGHT_M_S * (phi + 2.0 * math.pi * np.asarray(n_wraps)) / (4.0 * math.pi * float(modulation_frequency_hz))


# ---------------------------------------------------------------------------------------------
# Amplitude and validity
# ---------------------------------------------------------------------------------------------


def amplitude(distance_m: ArrayLike, reflectivity: ArrayLike, cos_incidence: ArrayLike = 1.0) -> np.ndarray:
    """Returned modulation amplitude, relative to a white Lambertian target facing the camera at 1 m.

    .. math::

        A = \\rho \\cos\\theta \\left(\\frac{1\\,m}{d}\\right)^2

    The camera's own light source illuminates the surface with an irradiance
    falling off as ``cos(theta) / d^2`` (inverse-square law, Lambert's cosine
    law of incidence); a Lambertian surface of diffuse reflectivity ``rho``
    sends back the radiance ``rho E / pi``, the same in every direction; and a
    pixel collects a fixed étendue of that radiance whatever the distance
    (radiance invariance: the pixel's footprint grows as ``d^2 / cos(theta)``
    exactly as the lens's solid angle seen from the surface shrinks).  So the
    per-pixel signal is ``~ rho cos(theta) / d^2`` for a surface that fills
    the pixel.  Float32 inputs stay float32.

    Parameters
    ----------
    distance_m : float or ndarray
        True (unfolded) range.
    reflectivity : float or ndarray
        Diffuse reflectivity at the camera's wavelength (SR4000: 850 nm), 0..1.
    cos_incidence : float or ndarray
        Cosine of the angle between the ray and the surface normal.
    """
    d = np.asarray(distance_m)
    r = np.asarray(reflectivity)
    c = np.asarray(cos_incidence)
    arrays = [a for a in (d, r, c) if a.ndim]
    dtype = np.float32 if arrays and all(a.dtype == np.float32 for a in arrays) else np.float64
    d, r, c = (a.astype(dtype, copy=False) for a in (d, r, c))
    with np.errstate(divide="ignore", over="ignore"):
        return (r * np.clip(c, dtype(0), dtype(1)) / (d * d)).astype(dtype, copy=False)


def max_valid_range_m(spec: TofSpec, reflectivity: float, cos_incidence: float = 1.0) -> float:
    """Largest range at which a surface still reaches ``spec.amplitude_threshold``: ``sqrt(rho cos / threshold)``.

    Not capped by :attr:`TofSpec.scan_distance_m`.  ``inf`` with a zero threshold.
    """
    if spec.amplitude_threshold == 0.0:
        return math.inf
    return math.sqrt(max(reflectivity * cos_incidence, 0.0) / spec.amplitude_threshold)


# ---------------------------------------------------------------------------------------------
# Simulation
# ---------------------------------------------------------------------------------------------


def simulate(spec: TofSpec, engine: Engine, sensor_pose_fn: Callable[[np.ndarray], np.ndarray], *,
             scene: SceneOptics, request: FrameRequest) -> DepthFrame:
    """Simulate one frame of a ToF camera (thesis §6.3.3).

    Parameters
    ----------
    spec : TofSpec
    engine : railcert.sensors.engines.Engine
        ``engine.cast(origins (N, 3), directions (N, 3), time) -> Hits``.  On an
        engine that lends its trace (the Mitsuba engine's ``fused_trace``), a
        frame without mirrors and textures is one Dr.Jit kernel around the trace
        (:func:`_simulate_in_dr`), the same bytes as through ``cast``.
    sensor_pose_fn : callable
        ``sensor_pose_fn(times ndarray of shape (1,)) -> ndarray of shape (1, 4, 4)``
        (a single ``(4, 4)`` is accepted too): ``T_world_sensor``, called
        once with ``[request.start_time_s]``.  The camera looks along the sensor frame's +x.
    scene : SceneOptics
        ``reflectivity_by_object`` (K,) at the camera's wavelength;
        ``object_table`` passed through to the frame.  ``mirror_by_object``
        (thesis §6.3.5), as in :func:`railcert.sensors.lidar.velodyne.simulate`:
        pixel rays are traced with :func:`railcert.sensors.optics.trace_with_mirrors`
        (at most ``request.max_mirror_bounces`` reflections); the measured range
        (and ``range_clean_m``) is the total path, so the pixel shows a ghost
        behind the mirror along its own ray; ``object_id`` is the surface finally
        hit, whose reflectivity and incidence (on the final segment) give the
        amplitude, and ``extras["mirror_object_id"]`` (H, W) int32 the first
        mirror (-1 for none).  ``materials``: textured ones (thesis §6.3.6) take
        their reflectivity at each hit point (image textures at the hit's
        interpolated ``texcoords``, on the final segment after mirrors).
    request : FrameRequest
        ``start_time_s``: the frame's instant (the middle of the exposure);
        sensor pose and moving objects are evaluated at it.  ``rng``: the
        frame's noise stream, exactly one draw, the frame's noise key
        (:func:`railcert.sensors.range.streams.draw_key`); pixel ``p`` (row-major,
        ``p = v W + u``) uses the normal ``streams.normals(key, p)``, a pure
        function of the key and the pixel (counter-based, as the LiDARs' rays),
        so the stream's use does not depend on the scene and the fused kernel
        computes each pixel's normal where it computes the pixel.  (Until issue
        15 the noise was ``rng.standard_normal(W * H, dtype=float32)``, drawn whole
        for every frame: 0.33 ms of a 2 ms frame.)  Unused (may be None) when
        ``spec.noise`` is False.  No other randomness; the global RNG is never touched.

    Returns
    -------
    DepthFrame
        ``sensor_model`` = ``spec.model``; ``range_clean_m`` the true range
        of every hit, valid or not (``inf`` on a miss); ``range_m`` the reported range
        (noise, then back-folding), NaN where invalid; ``valid`` the
        confidence mask (hit within ``scan_distance_m`` and amplitude >=
        threshold); ``object_id`` ground truth for every hit; ``intensity``
        the amplitude of :func:`amplitude` (0 on a miss); ``max_distance_m``
        ``spec.scan_distance_m``.  ``extras``: ``"sigma_m"`` (H, W) float32,
        the noise sigma used per pixel (0 on invalid pixels and without noise), and
        ``"wraps"`` (H, W) int16, how many non-ambiguity ranges the reported
        range lies below the noisy true one (``floor((d + eps) / (c / (2
        f_mod)))`` for ``"phase"``, 0 or 1 for ``"eq6.3"``, 0 for ``"none"``
        and invalid pixels): which pixels are back-folded.

    Raises
    ------
    TofSpecError
        Bad lookups or pose, an object id outside the lookup, noise requested
        without an rng, or request fields the camera does not model.
    """
    if not isinstance(spec, TofSpec):
        raise TofSpecError(f"spec must be a TofSpec, got {type(spec).__name__}")
    request.check_supported(("rng",), sensor="ToF camera", error=TofSpecError)
    t = request.checked_time_s(error=TofSpecError)
    if spec.noise:
        steps.require_generator(request.rng, "noise is on", error=TofSpecError)
    pose = steps.sensor_poses(sensor_pose_fn, np.array([t]), single_ok=True, error=TofSpecError)[0]
    shape = (spec.height_px, spec.width_px)
    fused = steps.fused_hits(engine, scene)
    if fused is not None:
        t_hit, object_id, amp, valid, range_m, sigma, wraps = _simulate_in_dr(fused, spec, pose, t, scene, request.rng)
        return DepthFrame.of_pixels(spec, range_clean_m=t_hit, object_id=object_id, start_time_s=t, pose=pose,
                                    rays_sensor=pixel_rays(spec), range_m=range_m, valid=valid, intensity=amp,
                                    max_distance_m=float(spec.scan_distance_m), scene=scene,
                                    extras={"sigma_m": sigma.reshape(shape), "wraps": wraps.reshape(shape)})
    cast = _cast_pixels(spec, engine, pose, t, scene, request.max_mirror_bounces)
    amp = _amplitude(cast, scene)
    t_hit = cast.path_m
    valid = t_hit <= np.float32(spec.scan_distance_m)  # a hit within the scanning distance ...
    threshold = np.float32(spec.amplitude_threshold)
    valid &= (amp >= threshold) if threshold > 0 else (amp > 0)  # ... bright enough (confidence)
    range_m, sigma, wraps = _reported_range(spec, t_hit, amp, valid, request.rng)
    return DepthFrame.of_cast(spec, cast, start_time_s=t, pose=pose, rays_sensor=pixel_rays(spec), range_m=range_m,
                              valid=valid, intensity=amp, max_distance_m=float(spec.scan_distance_m), scene=scene,
                              extras={"sigma_m": sigma.reshape(shape), "wraps": wraps.reshape(shape)})


def _cast_pixels(spec: TofSpec, engine: Engine, pose: np.ndarray, t: float, scene: SceneOptics,
                 max_bounces: int) -> steps.Cast:
    """Every pixel's ray in the world frame, cast in one call (rows contiguous: scan-line order)."""
    n = spec.height_px * spec.width_px
    # railcert.harness.frames.transform_directions done in float32 (the engines' precision)
    rotation = pose[:3, :3].astype(np.float32)
    if np.array_equal(rotation, np.eye(3, dtype=np.float32)):
        directions = pixel_rays(spec).reshape(n, 3)
    else:
        # without BLAS: a threaded sgemm stalls beside Dr.Jit's threads (railcert.harness.frames.rotate_components_f32)
        directions = rotate_components_f32(rotation, *_ray_components(spec.width_px, spec.height_px, spec.fov_h_deg,
                                                                      spec.fov_v_deg), order="F")
    origins = np.broadcast_to(pose[:3, 3].astype(np.float32), (n, 3))  # one origin, not n copies (check_rays)
    cast = steps.cast_rays(engine, origins, directions, t, mirrors=scene.active_mirrors, max_bounces=max_bounces)
    steps.check_object_ids(cast.hits.object_id, scene.n_objects, misses=True, error=TofSpecError)
    return cast


def _amplitude(cast: steps.Cast, scene: SceneOptics) -> np.ndarray:
    """Amplitude ``rho cos(theta) / d^2`` per pixel (N,) float32; misses have t = inf, rho = 0, cos = 0.

    Works on whole images (no gathers); ``cos = -n.d`` (the engine's normals face the ray).
    """
    obj = cast.hits.object_id
    rho = np.take(np.append(scene.reflectivity_by_object, np.float32(0.0)), obj, mode="wrap")  # id -1 (miss) -> 0
    if optics.has_texture(scene.materials):
        hit = np.flatnonzero(obj >= 0)
        rho[hit] = steps.hit_reflectivity(cast, hit, np.take(obj, hit), scene)
    cos = np.einsum("ij,ij->i", cast.hits.normal, cast.final_directions)  # n.d row by row (no BLAS, see above)
    np.negative(cos, out=cos)
    np.maximum(cos, np.float32(0.0), out=cos)
    amp = rho * cos
    t_hit = cast.path_m
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        amp /= t_hit * t_hit
    return amp


def _reported_range(spec: TofSpec, t_hit: np.ndarray, amp: np.ndarray, valid: np.ndarray,
                    rng: np.random.Generator | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noise, then back-folding: the reported range (NaN where invalid), the sigma used and the wraps (int16)."""
    n = len(t_hit)
    invalid = ~valid
    if spec.noise:
        key = streams.draw_key(rng)
        if spec.noise_model == "constant":
            sigma = np.full(n, spec.sigma_m, dtype=np.float32)
        else:
            with np.errstate(divide="ignore"):
                sigma = np.float32(spec.sigma_m) * np.sqrt(np.float32(spec.reference_amplitude) / amp)
        sigma[invalid] = 0.0
        noisy = t_hit.copy()
        shown = np.flatnonzero(valid)  # the others' noise is never seen (NaN): not computed
        noisy[shown] = streams.normals(key, shown) * sigma[shown] + t_hit[shown]
    else:
        noisy = t_hit
        sigma = np.zeros(n, dtype=np.float32)
    with np.errstate(invalid="ignore"):  # misses: inf - inf
        if spec.backfolding == "phase":
            reported, wraps = _wrap(noisy, spec.non_ambiguity_range_m)
        elif spec.backfolding == "eq6.3":
            reported = backfold_eq63(noisy, spec.scan_distance_m)
            wraps = (reported != noisy).astype(np.float32)
        else:
            reported, wraps = noisy.copy(), np.zeros(n, dtype=np.float32)
    reported[invalid] = np.nan  # a fresh array in every branch
    wraps[invalid] = 0.0
    return reported, sigma, wraps.astype(np.int16)


# ---------------------------------------------------------------------------------------------
# The frame in one Dr.Jit kernel (issue 15)
# ---------------------------------------------------------------------------------------------


def _simulate_in_dr(fused, spec: TofSpec, pose: np.ndarray, t: float, scene: SceneOptics,
                    rng: np.random.Generator | None) -> tuple[np.ndarray, ...]:
    """:func:`simulate`'s pixel rays, cast, amplitude, validity, noise and back-folding in one kernel: the same bits.

    The numpy path's float32 operations in its order (Dr.Jit's portable target has fast math off, so
    each is IEEE-rounded as numpy's): the rotation of the pixel rays (``rotate_components_f32``), the
    engine's own trace at ``t`` (:attr:`~railcert.sensors.engines.mitsuba_engine.FusedTrace.hits`),
    ``rho max(-n.d, 0) / (d d)`` with ``n.d`` summed left to right (as ``numpy.einsum`` does for three
    terms), ``np.maximum`` and ``np.clip`` as selects that keep NaN and return the bound on equal zeros.
    Each pixel's normal is computed in the kernel (:func:`~railcert.sensors.range.streams.normals_dr`,
    the bits of the numpy path's ``streams.normals``).  Returns ``t_hit``, ``object_id``, ``amplitude``,
    ``valid``, ``range_m``, ``sigma_m`` and ``wraps`` (int16), each of shape (N,).

    Replayed, not traced (issue 15): on a static scene (no moving actors) the kernel runs under
    ``dr.freeze`` (:func:`_replayed`), every value it reads an input (:class:`_KernelInputs`: the frame's
    pose as opaque scalars and its noise key, the spec's constants and ray tables, the scene's
    reflectivities, the engine's scene groups), as the LiDARs' fused frames do
    (``railcert.sensors.lidar.velodyne_fast``); with moving actors, whose poses numpy computes per frame,
    it is traced each frame.
    """
    dr, m = fused.dr, fused.m
    rotation = pose[:3, :3].astype(np.float32)
    shape = _KernelShape(dr=dr, m=m, n=spec.height_px * spec.width_px,
                         rotated=not np.array_equal(rotation, np.eye(3, dtype=np.float32)),  # _cast_pixels' shortcut
                         noise=spec.noise, noise_model=spec.noise_model, backfolding=spec.backfolding,
                         threshold_above_zero=bool(np.float32(spec.amplitude_threshold) > 0),
                         hits_groups=fused.hits_groups)
    c32 = functools.partial(opaque_constant, dr, m)
    r_f32 = np.float32(spec.non_ambiguity_range_m)
    constants = {"scan_distance_m": c32(spec.scan_distance_m, "tof.scan_distance_m"),
                 "amplitude_threshold": c32(spec.amplitude_threshold, "tof.amplitude_threshold"),
                 "sigma_m": c32(spec.sigma_m, "tof.sigma_m"),
                 "reference_amplitude": c32(spec.reference_amplitude, "tof.reference_amplitude"),
                 "inverse_non_ambiguity_range": c32(np.float32(1) / r_f32, "tof.inverse_non_ambiguity_range"),
                 "non_ambiguity_range_m": c32(r_f32, "tof.non_ambiguity_range_m"),
                 "below_non_ambiguity_range_m": c32(np.nextafter(r_f32, 0), "tof.below_non_ambiguity_range_m"),
                 "half_scan_distance_m": c32(0.5 * float(spec.scan_distance_m), "tof.half_scan_distance_m")}
    inputs = _KernelInputs(
        components=_ray_components_dr(m, spec.width_px, spec.height_px, spec.fov_h_deg, spec.fov_v_deg),
        rotation=rotation_rows_dr(dr, m, rotation),
        origin=dr.opaque(m.Point3f, pose[:3, 3].astype(np.float32).tolist()),
        reflectivity=reflectivity_table(dr, m, scene.reflectivity_by_object),
        constants=constants,
        noise_key=dr.opaque(m.UInt64, int(streams.draw_key(rng))) if spec.noise else None,
        groups=fused.groups)
    if fused.hits_groups is not None:
        out = _replayed(dr)(shape, inputs)
    else:
        out = _kernel(shape, inputs, lambda ray: fused.hits(ray, t))
    t_hit, oid, amp, valid, reported, sigma, wraps = out
    object_id = oid.numpy()
    steps.check_object_ids(object_id, scene.n_objects, misses=True, error=TofSpecError)
    return (t_hit.numpy(), object_id, amp.numpy(), valid.numpy(), reported.numpy(), sigma.numpy(),
            wraps.numpy().astype(np.int16))


class _KernelShape(NamedTuple):
    """What decides the kernel's code besides its inputs' types (Python values: ``dr.freeze`` keys on them)."""

    dr: Any
    m: Any
    n: int  # pixels
    rotated: bool  # the pose's rotation is not the identity (the numpy path's shortcut)
    noise: bool
    noise_model: str
    backfolding: str
    threshold_above_zero: bool
    hits_groups: Any  # FusedTrace.hits_groups, or None with moving actors


@dataclass(frozen=True, eq=False)
class _KernelInputs:
    """Every Dr.Jit value the kernel reads (a PyTree: a replay reads these, the current frame's)."""

    components: tuple  # 3 x (N,) Float: the pixel rays in the sensor frame
    rotation: tuple  # the pose's rotation, 3 rows of 3 opaque Float (railcert.sensors.range.device.rotation_rows_dr)
    origin: Any  # Point3f: the pose's translation, opaque
    reflectivity: Any  # the scene's ReflectivityTable (railcert.sensors.range.device.reflectivity_table)
    constants: dict  # the spec's constants by role (opaque_constant)
    noise_key: Any  # UInt64, or None without noise
    groups: tuple  # the engine's static scenes (FusedTrace.groups; empty with moving actors)


@functools.lru_cache(maxsize=8)
def _ray_components_dr(m: Any, width_px: int, height_px: int, fov_h_deg: float, fov_v_deg: float) -> tuple:
    # the pixel rays' components as Dr.Jit arrays, once per camera geometry and variant
    return tuple(device_array(m.Float, c) for c in _ray_components(width_px, height_px, fov_h_deg, fov_v_deg))


@functools.cache
def _replayed(dr: Any) -> Any:
    """:func:`_kernel` under ``dr.freeze`` (:func:`~railcert.sensors.range.device.frozen_kernel`), the trace from
    the inputs' groups."""

    def frame(shape: _KernelShape, inputs: _KernelInputs) -> tuple:
        return _kernel(shape, inputs, lambda ray: shape.hits_groups(shape.dr, shape.m, inputs.groups, ray))

    return frozen_kernel(dr, frame)


def _kernel(shape: _KernelShape, inp: _KernelInputs, hits: Callable) -> tuple:
    """The frame's kernel (:func:`_simulate_in_dr`), launched: ``t_hit, oid, amp, valid, reported, sigma, wraps``.

    Reads only ``inp``, the Python values of ``shape`` and what ``hits(ray) -> (t, object id, normal)`` traces
    (``dr.freeze`` replays it).
    """
    dr, m, n, c = shape.dr, shape.m, shape.n, inp.constants
    x, y, z = inp.components
    direction = rotate_by_rows_dr(m, inp.rotation, x, y, z) if shape.rotated else m.Vector3f(x, y, z)
    ray = m.Ray3f(inp.origin, direction)
    t_hit, oid, normal = hits(ray)

    def maximum(a, b):  # numpy.maximum: NaN kept, b on equal zeros
        return dr.select((a > b) | dr.isnan(a), a, b)

    def minimum(a, b):
        return dr.select((a < b) | dr.isnan(a), a, b)

    rho = reflectivity_at_dr(dr, m, inp.reflectivity, oid)  # a miss: 0
    d = ray.d
    cos = maximum(-((normal.x * d.x + normal.y * d.y) + normal.z * d.z), m.Float(0.0))
    amp = (rho * cos) / (t_hit * t_hit)
    valid = t_hit <= c["scan_distance_m"]
    valid &= (amp >= c["amplitude_threshold"]) if shape.threshold_above_zero else (amp > 0.0)
    if shape.noise:
        normals = streams.normals_dr(dr, m, inp.noise_key, dr.arange(m.UInt32, n))
        if shape.noise_model == "constant":
            sigma = c["sigma_m"] + dr.zeros(m.Float, n)
        else:
            sigma = c["sigma_m"] * dr.sqrt(c["reference_amplitude"] / amp)
        sigma = dr.select(valid, sigma, 0.0)
        noisy = normals * sigma + t_hit
    else:
        noisy, sigma = t_hit, dr.zeros(m.Float, n)
    if shape.backfolding == "phase":
        wraps = dr.floor(noisy * c["inverse_non_ambiguity_range"])
        folded = noisy - wraps * c["non_ambiguity_range_m"]
        reported = minimum(maximum(folded, m.Float(0.0)), c["below_non_ambiguity_range_m"])
    elif shape.backfolding == "eq6.3":
        half = c["half_scan_distance_m"]
        reported = dr.select(noisy < half, noisy, noisy - half)
        wraps = dr.select(reported != noisy, 1.0, 0.0)
    else:
        reported, wraps = noisy, dr.zeros(m.Float, n)
    reported = dr.select(valid, reported, np.nan)
    wraps = m.Int32(dr.select(valid, wraps, 0.0))
    dr.eval(t_hit, oid, amp, valid, reported, sigma, wraps)
    return t_hit, oid, amp, valid, reported, sigma, wraps
