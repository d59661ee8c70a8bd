"""Tool-validation checks of the depth cameras: SR4000 phase wrap (§6.3.3), Kinect eq. 6.4 (§6.3.4.2)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from railcert.sensors.depth import kinect, tof
from railcert.sensors.engines import MeshInstance, make_engine
from railcert.sensors.lidar.testing import static_pose_fn, wall_x
from railcert.sensors.range import FrameRequest, SceneOptics

from .core import Check, make_check, register

__all__ = ["SPEED_OF_LIGHT_M_S", "check_tof_phase_wrap", "check_kinect_depth_steps", "check_kinect_wall_depth"]

#: Exact by definition of the metre (17th CGPM, 1983).
SPEED_OF_LIGHT_M_S = 299_792_458.0

_THESIS = "M. Gschwandtner, Support Framework for Obstacle Detection on Autonomous Trains, PhD thesis, " \
          "University of Salzburg, 2012"
_KHOSHELHAM = ("K. Khoshelham and S. O. Elberink, 'Accuracy and resolution of Kinect depth data for indoor "
               "mapping applications', Sensors 12(2):1437-1454, 2012, doi:10.3390/s120201437")

#: (modulation frequency, wall distance): 7 m folds once at 30 MHz (the thesis's "15 m reads as 5 m"
#: example scaled to the SR4000's 5 m range), 11 m once at 15 MHz; both inside the scan distance 2R.
_TOF_CASES = ((30e6, 7.0), (15e6, 11.0))


@register("depth.tof.phase-wrap", "ToF (SR4000) phase wrap at c / (2 f_mod)", uses_engine=True)
def check_tof_phase_wrap(*, engine_name: str | None = None, speed_of_light_m_s: float = SPEED_OF_LIGHT_M_S,
                         cases: Sequence[tuple[float, float]] = _TOF_CASES) -> Check:
    """The range a wall beyond the non-ambiguity range loses to back-folding, against ``c / (2 f_mod)``.

    Parameters
    ----------
    engine_name : {"mitsuba", "open3d"} or None
    speed_of_light_m_s : float
        The reference constant (a wrong one shows the check can fail).
    cases : sequence of (float, float)
        ``(modulation frequency in Hz, wall distance in m)``; each wall must lie
        between ``R`` and ``2 R`` so that it folds exactly once.

    Returns
    -------
    Check

    Notes
    -----
    A continuous-wave ToF camera measures the phase ``4 pi f_mod d / c`` modulo
    ``2 pi`` (thesis §6.3.3), so a range between ``R = c / (2 f_mod)`` and
    ``2 R`` is reported ``R`` short: 4.9965 m at 30 MHz, 9.9931 m at 15 MHz
    (the SR4000 data sheet's "5 m" and "10 m").  Measured as the median of
    ``range_clean_m - range_m`` over the pixels that folded once, noise off.
    Tolerance 1e-4 m: both ranges come from the same float32 hit distance, so
    the difference is exact to ~100 float32 ulps at 10 m; a frequency 0.01 %
    off already fails.
    """
    measured, expected, spreads, counts, engines = [], [], [], [], set()
    for frequency_hz, wall_m in cases:
        spec = tof.tof_spec(modulation_frequency_hz=frequency_hz, noise=False)
        engine = make_engine(engine_name, [MeshInstance(0, *wall_x(wall_m, 20.0, -20.0, 20.0))])
        engines.add(type(engine).__name__)
        frame = tof.simulate(spec, engine, static_pose_fn(np.eye(4)),
                             scene=SceneOptics(reflectivity_by_object=np.array([1.0])),
                             request=FrameRequest(start_time_s=0.0, rng=None))
        once = frame.valid & (frame.extras["wraps"] == 1)
        lost = (frame.range_clean_m.astype(np.float64) - frame.range_m.astype(np.float64))[once]
        counts.append(int(once.sum()))
        measured.append(float(np.median(lost)) if len(lost) else math.nan)
        spreads.append(float(lost.max() - lost.min()) if len(lost) else math.nan)
        expected.append(speed_of_light_m_s / (2.0 * frequency_hz))
    return make_check(
        id="depth.tof.phase-wrap", title="ToF camera (SR4000) back-folding at c / (2 f_mod)",
        quantity="range lost by a wall that folds once", unit="m",
        reference=(f"{_THESIS}, §6.3.3 (distance c (phi + n 2 pi) / omega, back-folding; eq. 6.3); MESA "
                   "Imaging SR4000 data sheet (30 MHz: 5 m, 15 MHz: 10 m calibrated range); c = 299 792 458 m/s"),
        expected=expected, measured=measured, tolerance=1e-4,
        labels=[f"{f / 1e6:g} MHz, wall at {d:g} m" for f, d in cases],
        method=(f"tof.simulate() of a 176x144 SR4000 frame ({', '.join(sorted(engines))} engine), noise off, "
                "reflectivity 1.0, wall x = d; median of range_clean_m - range_m where extras['wraps'] == 1"),
        tolerance_basis="1e-4 m: ~100 float32 ulps at 10 m; the difference of two ranges of one hit is exact "
                        "up to the float32 fold",
        detail="; ".join(f"{f / 1e6:g} MHz: {n} folded pixels, spread {s:.2g} m"
                         for (f, _), n, s in zip(cases, counts, spreads)),
    )


#: Depths of the check (thesis §6.3.4.2 and Khoshelham & Elberink's Figure 6 range).
_KINECT_DEPTHS_M = (1.0, 2.0, 4.0)
#: The Kinect's IR camera: 58.5 deg horizontal field of view over 640 px (Microsoft Kinect SDK), 7.5 cm
#: baseline (BlenSor ``kinect.py``; Khoshelham & Elberink 2012 give 7.5 cm).
_KINECT_FOV_H_DEG = 58.5
_KINECT_WIDTH_PX = 640
_KINECT_BASELINE_M = 0.075


def _kinect_focal_baseline_px_m() -> float:
    return (0.5 * _KINECT_WIDTH_PX / math.tan(math.radians(_KINECT_FOV_H_DEG) / 2.0)) * _KINECT_BASELINE_M


@register("depth.kinect.depth-steps", "Kinect disparity quantisation: depth steps (eq. 6.4)")
def check_kinect_depth_steps(*, quantize: Callable[..., Any] = kinect.quantize_disparity,
                             depths_m: Sequence[float] = _KINECT_DEPTHS_M, step_px: float = 0.125) -> Check:
    """Spacing of the depth levels the Kinect model reports at 1, 2 and 4 m, against ``z^2 dd / (f b)``.

    Parameters
    ----------
    quantize : callable
        The disparity quantiser under test (default
        :func:`railcert.sensors.depth.kinect.quantize_disparity`, eq. 6.4).
    depths_m : sequence of float
    step_px : float
        The reference disparity step, 1/8 px (thesis §6.3.4.2).

    Returns
    -------
    Check

    Notes
    -----
    Depths ``z`` are swept in 0.01 mm steps around each depth, converted to
    disparity and back through the model (``disparity_from_depth``, the
    quantiser, ``depth_from_disparity``); the measured step is the distance
    between the two reported levels that bracket ``z``.  The reference is
    the first-order resolution ``z^2 dd / (f b)`` (the depth resolution of
    Khoshelham & Elberink 2012, with ``dd`` = 1/8 px, ``f`` from 58.5 deg over 640 px and
    ``b`` = 7.5 cm): 2.9 mm, 11.7 mm and 46.7 mm.  The exact spacing of two
    levels differs from it by a relative ``~dd / d``; tolerance ``2 dd /
    d`` at the farthest depth (2.3 % at 4 m), so a wrong step (1/4 px doubles
    it) or a wrong baseline fails.
    """
    spec = kinect.kinect_spec()
    fb = _kinect_focal_baseline_px_m()
    measured = []
    for z in depths_m:
        sweep = z + np.arange(-0.2, 0.2, 1e-5) * z
        levels = np.unique(kinect.depth_from_disparity(quantize(kinect.disparity_from_depth(sweep, spec)), spec))
        above, below = levels[levels >= z], levels[levels < z]
        measured.append(float(above.min() - below.max()) if len(above) and len(below) else math.nan)
    depths = np.asarray(depths_m, dtype=np.float64)
    expected = depths * depths * step_px / fb
    tolerance = 2.0 * step_px / (fb / depths.max())
    return make_check(
        id="depth.kinect.depth-steps", title="Kinect depth quantisation steps (eq. 6.4)",
        quantity="distance between consecutive reported depth levels", unit="m",
        reference=(f"{_THESIS}, §6.3.4.2, eq. 6.4 (d_Q = sgn(d) floor(|8 d| + 0.5) / 8); {_KHOSHELHAM} "
                   "(depth resolution: the derivative of z = f b / d, z^2 dd / (f b)); Microsoft Kinect SDK 58.5 deg field of view"),
        expected=expected, measured=measured, tolerance=tolerance, comparison="rel",
        labels=[f"z = {z:g} m" for z in depths_m],
        method=("depth_from_disparity(quantize(disparity_from_depth(z))) on a 1e-5 relative sweep of z around "
                "each depth (kinect_spec() defaults); the gap between the reported levels bracketing z"),
        tolerance_basis=(f"relative 2 dd / d at {depths.max():g} m (d = f b / z = {fb / depths.max():.3g} px): "
                         "the first-order formula's own error"),
        detail=f"f b = {fb:.4f} px m here, {spec.focal_baseline_px_m:.4f} px m in kinect_spec()",
    )


@register("depth.kinect.wall-depth", "Kinect depth of a wall at 2 m (eq. 6.4 through the simulation)",
          uses_engine=True)
def check_kinect_wall_depth(*, engine_name: str | None = None, wall_m: float = 2.0, step_px: float = 0.125) -> Check:
    """A wall facing the Kinect at 2 m reports the quantised level ``f b / d_Q``, ``d_Q`` from eq. 6.4.

    Parameters
    ----------
    engine_name : {"mitsuba", "open3d"} or None
    wall_m : float
    step_px : float
        The reference disparity step (1/8 px).

    Returns
    -------
    Check

    Notes
    -----
    Expected: ``d = f b / z`` with ``f`` from 58.5 deg over 640 px and ``b``
    = 7.5 cm, rounded to the nearest 1/8 px as eq. 6.4 prints it, depth
    ``f b / d_Q`` (2.0049 m at 2 m).  Measured: the median and the extremes
    of the valid pixels' depth from :func:`railcert.sensors.depth.kinect.simulate`
    (speckle seed 2012, noise off).  Tolerance 1e-5 relative: the frame's
    float32 range (~6e-8 relative) times the pixel ray's float32 optical-axis
    component; one disparity level is 0.6 % at 2 m.
    """
    spec = kinect.kinect_spec(noise=False)
    fb = _kinect_focal_baseline_px_m()
    d = fb / wall_m
    d_q = math.copysign(math.floor(abs(d) / step_px + 0.5) * step_px, d)
    engine = make_engine(engine_name, [MeshInstance(0, *wall_x(wall_m, 20.0, -20.0, 20.0))])
    speckles = kinect.draw_speckle_map(spec, np.random.default_rng(2012))
    frame = kinect.simulate(spec, engine, static_pose_fn(np.eye(4)),
                            scene=SceneOptics(reflectivity_by_object=np.array([0.5])),
                            request=FrameRequest(start_time_s=0.0, rng=None, speckle_map=speckles))
    depth = frame.depth_m[frame.valid].astype(np.float64)
    measured = [float(np.median(depth)), float(depth.min()), float(depth.max())] if len(depth) else [math.nan] * 3
    return make_check(
        id="depth.kinect.wall-depth", title=f"Kinect depth of a wall at {wall_m:g} m (eq. 6.4)",
        quantity="reported depth of a frontal wall (median, min, max over valid pixels)", unit="m",
        reference=(f"{_THESIS}, §6.3.4.2, eq. 6.4; triangulation z = f b / d ({_KHOSHELHAM})"),
        expected=[fb / d_q] * 3, measured=measured, tolerance=1e-5, comparison="rel",
        labels=["median", "min", "max"],
        method=(f"kinect.simulate() of one 640x480 frame ({type(engine).__name__} engine), wall x = {wall_m:g} m, "
                "speckle map seed 2012, noise off; depth_m of the valid pixels"),
        tolerance_basis="1e-5 relative: float32 range times float32 ray component; one level is 0.6 % at 2 m",
        detail=f"{len(depth)} valid pixels of {spec.width_px * spec.height_px}; d = {d:.4f} px -> d_Q = {d_q:g} px",
    )
