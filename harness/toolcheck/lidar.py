"""Tool-validation checks of the Velodyne LiDAR model (thesis §6.3.1): geometry, eq. 6.1, eq. 6.2.

Every check simulates with railcert's real code path
(:func:`railcert.sensors.lidar.simulate` through a ray engine of
:mod:`railcert.sensors.engines`) or calls the public function the simulation
itself uses, and compares with a value computed here independently from the
reference (calibration file, data sheet, thesis).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from railcert.harness.frames import pose_matrix
from railcert.sensors.engines import MeshInstance, make_engine
from railcert.sensors.lidar import detected, draw_laser_bias, fire, simulate, velodyne_spec
from railcert.sensors.lidar.testing import quad_mesh, static_pose_fn, wall_x
from railcert.sensors.lidar.velodyne import CALIBRATION_DIR
from railcert.sensors.range import FrameRequest, SceneOptics

from .core import Check, ToolCheckError, make_check, register

if TYPE_CHECKING:  # annotations only: not imported at run time
    from railcert.sensors.lidar.calibration import VelodyneCalibration
    from railcert.sensors.lidar.velodyne_model import VelodyneSpec

__all__ = [
    "ROOF_LIDAR_HEIGHT_M",
    "expected_ring_radii_m",
    "check_ring_radii_utexas",
    "check_ring_radii_sztaki",
    "check_sigma_ray",
    "check_laser_bias",
    "check_per_laser_sigma",
    "check_sigma_bias",
    "check_reflectivity_range",
    "check_wall_cutoff",
]

#: Mount height of the roof LiDAR above the top of rail in the branch-line scenarios
#: (``scenarios/common/branch_line.yaml``: ``roof_lidar.mount.z_m = 3.9``, "on the cab roof ... as on
#: the thesis's test train (§3)").  Any height would do for the geometry; this is the one campaigns use.
ROOF_LIDAR_HEIGHT_M = 3.9

#: Reflectivity of the ground plane in the ring check: above r_upper = 0.80 so that eq. 6.1 lets every
#: ring up to max_range return (thesis §6.3.1).
_GROUND_REFLECTIVITY = 0.9

_THESIS = "M. Gschwandtner, Support Framework for Obstacle Detection on Autonomous Trains, PhD thesis, " \
          "University of Salzburg, 2012"


def expected_ring_radii_m(calibration: VelodyneCalibration, height_m: float) -> np.ndarray:
    """Ring radius on flat ground of every laser, from its calibration alone (ROS ``rawdata.cc`` geometry).

    A point at range ``d`` of laser ``i`` lies at ``z = vo cos v + d sin v`` and horizontally at
    ``xy = d cos v - vo sin v`` with the offset ``ho`` across (ROS ``velodyne_pointcloud``
    ``RawData::unpack``).  Setting ``z = -h`` gives ``d = (h + vo cos v) / (-sin v)`` and

    .. math::  r = \\sqrt{\\Big(\\frac{h}{\\tan(-v)} + \\frac{vo}{\\sin(-v)}\\Big)^2 + ho^2},

    which is ``h / tan(-v)`` for a laser without offsets.

    Parameters
    ----------
    calibration : railcert.sensors.lidar.VelodyneCalibration
    height_m : float
        Sensor origin above the ground plane.

    Returns
    -------
    radius_m, slant_range_m : ndarray of shape (L,)
        ``inf`` for lasers at or above the horizon.
    """
    v = np.asarray(calibration.vert_correction_rad, dtype=np.float64)
    vo = np.asarray(calibration.vert_offset_correction_m, dtype=np.float64)
    ho = np.asarray(calibration.horiz_offset_correction_m, dtype=np.float64)
    down = v < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = np.where(down, height_m / np.tan(-v) + vo / np.sin(-v), np.inf)
        slant = np.where(down, (height_m + vo * np.cos(v)) / np.sin(-v), np.inf)
    return np.where(down, np.hypot(xy, ho), np.inf), slant


def _ring_radii(calibration_file: str, *, id: str, height_m: float, engine_name, reference_radii_m=None) -> Check:
    spec = velodyne_spec(calibration_file=CALIBRATION_DIR / calibration_file, noise=False)
    radius, slant = expected_ring_radii_m(spec.calibration, height_m)
    if reference_radii_m is not None:
        radius = np.asarray(reference_radii_m, dtype=np.float64)
        if radius.shape != slant.shape:
            raise ToolCheckError(f"reference_radii_m has shape {radius.shape}; give one radius per laser, "
                                 f"shape {slant.shape}")
    # rings whose slant range stays 5 % inside max_range: beyond it nothing returns by design
    lasers = np.flatnonzero(slant <= 0.95 * spec.max_range_m)
    half = 1.05 * spec.max_range_m
    ground = quad_mesh([[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]])
    engine = make_engine(engine_name, [MeshInstance(0, *ground)])
    frame = simulate(spec, engine, static_pose_fn(pose_matrix(np.eye(3), [0.0, 0.0, height_m])),
                     scene=SceneOptics(reflectivity_by_object=np.array([_GROUND_REFLECTIVITY])),
                     request=FrameRequest(start_time_s=0.0, rng=None))
    p = frame.points
    r = np.hypot(p["x_m"].astype(np.float64), p["y_m"].astype(np.float64))
    laser = p["laser_id"].astype(np.int64)
    measured, spread, counts = [], [], []
    for i in lasers:
        on = r[laser == i]
        counts.append(len(on))
        measured.append(float(on.mean()) if len(on) else math.nan)
        spread.append(float(on.max() - on.min()) if len(on) else math.nan)
    # lasers at or above the horizon, or whose ring lies beyond max_range, must return nothing
    unreachable = np.flatnonzero(~(slant <= spec.max_range_m))
    stray = int(np.count_nonzero(np.isin(laser, unreachable)))
    engine_used = type(engine).__name__
    return make_check(
        id=id,
        title=f"Ring radii on flat ground, HDL-64E ({calibration_file}), h = {height_m:g} m",
        quantity="mean horizontal radius of each laser's ring on a flat plane", unit="m",
        reference=(f"calibration file fixtures/velodyne/{calibration_file} (per-laser vert_correction, "
                   "vert_offset_correction, horiz_offset_correction; geometry of ROS velodyne_pointcloud "
                   "rawdata.cc): r = sqrt((h / tan(-v) + vo / sin(-v))^2 + ho^2); "
                   f"{_THESIS}, §6.3.1"),
        expected=radius[lasers], measured=measured, tolerance=1e-4, comparison="rel",
        labels=[f"laser {i}" for i in lasers],
        method=(f"one full rotation ({spec.points_per_rotation} rays, 10 Hz) of simulate() with the {engine_used} "
                f"engine, sensor {height_m:g} m above a {2 * half:g} m square plane of reflectivity "
                f"{_GROUND_REFLECTIVITY}, noise off; per laser the mean of hypot(x_m, y_m) of its clean points"),
        tolerance_basis=("0.01 % of the radius (1 cm at 100 m): the engines intersect in float32 (relative "
                         "precision ~1e-7 per operation, amplified by up to 1/tan(2 deg) = 29 at the flattest "
                         "ring); half the data sheet's 2 cm range accuracy, so any error the tolerance admits is "
                         "invisible next to the sensor's own noise, while a wrong angle (0.01 deg moves the "
                         "flattest ring by 0.5 %) or a missing offset correction fails"),
        detail=(f"{len(lasers)} of {spec.num_lasers} lasers reach the ground within 0.95 max_range; points per "
                f"ring {min(counts)}..{max(counts)}; largest spread within one ring {np.nanmax(spread):.3g} m; "
                f"{stray} points from the {len(unreachable)} lasers that cannot reach the ground (expected 0)"),
    )


@register("lidar.ring-radii.utexas", "Ring radii, HDL-64E S2 (64e_utexas.yaml)", uses_engine=True)
def check_ring_radii_utexas(*, engine_name: str | None = None, height_m: float = ROOF_LIDAR_HEIGHT_M,
                            reference_radii_m: Sequence[float] | None = None) -> Check:
    """Ring radii on flat ground of the default HDL-64E S2 calibration (no origin offsets).

    Parameters
    ----------
    engine_name : {"mitsuba", "open3d"} or None
        Ray engine (None: railcert's default).
    height_m : float
        Mount height above the plane (default :data:`ROOF_LIDAR_HEIGHT_M`).
    reference_radii_m : array_like of shape (64,), optional
        Replace the expected radii (to show that a wrong reference fails).

    Returns
    -------
    Check

    Notes
    -----
    Expected per laser ``r = h / tan(-v)`` (this file has no offsets), see
    :func:`expected_ring_radii_m`.  Tolerance 1e-4 relative: float32 ray
    casting, amplified at grazing incidence (up to 29x at -2 deg), stays well
    below it; it is half the data sheet's 2 cm accuracy at 100 m.
    """
    return _ring_radii("64e_utexas.yaml", id="lidar.ring-radii.utexas", height_m=height_m, engine_name=engine_name,
                       reference_radii_m=reference_radii_m)


@register("lidar.ring-radii.sztaki", "Ring radii, HDL-64E S2.1 with offsets (64e_s2.1-sztaki.yaml)",
          uses_engine=True)
def check_ring_radii_sztaki(*, engine_name: str | None = None, height_m: float = ROOF_LIDAR_HEIGHT_M,
                            reference_radii_m: Sequence[float] | None = None) -> Check:
    """Ring radii on flat ground of an S2.1 calibration with per-laser origin offsets.

    Parameters
    ----------
    engine_name : {"mitsuba", "open3d"} or None
    height_m : float
    reference_radii_m : array_like of shape (64,), optional

    Returns
    -------
    Check

    Notes
    -----
    Expected ``r = sqrt((h / tan(-v) + vo / sin(-v))^2 + ho^2)`` with the
    file's ``vert_offset_correction`` (0.11-0.21 m) and
    ``horiz_offset_correction`` (2.6 cm): leaving the offsets out moves every
    compared ring by at least 2.9 %, far more than the 1e-4 relative
    tolerance (justified as for :func:`check_ring_radii_utexas`).
    """
    return _ring_radii("64e_s2.1-sztaki.yaml", id="lidar.ring-radii.sztaki", height_m=height_m,
                       engine_name=engine_name, reference_radii_m=reference_radii_m)


# ---------------------------------------------------------------------------------------------
# Noise, eq. 6.2
# ---------------------------------------------------------------------------------------------

#: The thesis's wall experiment (§6.3.1.1, Figures 52-53): a plane three metres in front of the scanner.
_WALL_M = 3.0
_RAY_SEED = 11
_BIAS_SEED = 5


def _wall_scan(engine_name, spec):
    engine = make_engine(engine_name, [MeshInstance(0, *wall_x(_WALL_M, 20.0, -15.0, 15.0))])
    bias = draw_laser_bias(spec, np.random.default_rng(_BIAS_SEED))
    frame = simulate(spec, engine, static_pose_fn(np.eye(4)),
                     scene=SceneOptics(reflectivity_by_object=np.array([0.6])),
                     request=FrameRequest(start_time_s=0.0, rng=np.random.default_rng(_RAY_SEED), laser_bias_m=bias))
    p = frame.points
    error = p["distance_noisy_m"].astype(np.float64) - p["distance_m"].astype(np.float64)
    return frame, error, p["laser_id"].astype(np.int64), type(engine).__name__


@register("lidar.noise.sigma-ray", "Per-ray range noise sigma (eq. 6.2)", uses_engine=True)
def check_sigma_ray(*, engine_name: str | None = None, expected_sigma_m: float = 0.02, spec: VelodyneSpec | None = None
                   ) -> Check:
    """Per-ray range noise of eq. 6.2 measured on the thesis's 3 m wall, against the data sheet's 2 cm.

    Parameters
    ----------
    engine_name : {"mitsuba", "open3d"} or None
    expected_sigma_m : float
        The reference sigma_ray (HDL-64E S2 data sheet "<2 cm accuracy (1 sigma)").
    spec : VelodyneSpec, optional
        The sensor simulated (default ``velodyne_spec()``, the HDL-64E S2).

    Returns
    -------
    Check

    Notes
    -----
    ``measured`` is the sample standard deviation of ``distance_noisy -
    distance - bias[laser]`` over ~60,000 returns, fixed seeds.  Its standard
    error is ``sigma / sqrt(2 N)`` (~6e-5 m); the tolerance is 5 standard
    errors computed from the actual N, so a correct model fails with
    probability < 1e-6 for a random seed, while a sigma 2 % off fails.
    """
    spec = velodyne_spec() if spec is None else spec
    frame, error, laser, engine_used = _wall_scan(engine_name, spec)
    residual = error - frame.laser_bias_m[laser]
    n = len(residual)
    tolerance = 5.0 * expected_sigma_m / math.sqrt(2.0 * n) if n else 0.0
    measured = float(np.std(residual, ddof=1)) if n > 1 else math.nan
    return make_check(
        id="lidar.noise.sigma-ray", title="Per-ray range noise sigma_ray (eq. 6.2), HDL-64E S2",
        quantity="standard deviation of the per-ray range error", unit="m",
        reference=(f"{_THESIS}, eq. 6.2 (epsilon_ray ~ N(0, sigma_ray)) and §6.3.1.1 wall experiment; "
                   "Velodyne HDL-64E S2 data sheet: '<2 cm accuracy (1 sigma)'"),
        expected=expected_sigma_m, measured=measured, tolerance=tolerance,
        method=(f"simulate() of one rotation against a wall at x = {_WALL_M:g} m ({engine_used} engine), "
                f"bias seed {_BIAS_SEED}, ray seed {_RAY_SEED}; std (ddof 1) of distance_noisy_m - distance_m "
                f"minus the frame's laser_bias_m over {n} returns"),
        tolerance_basis=f"5 standard errors of a sample standard deviation, 5 sigma / sqrt(2 N), N = {n}",
        detail=f"mean residual {float(residual.mean()) if n else math.nan:.3g} m (expected 0)",
    )


@register("lidar.noise.laser-bias", "Per-laser bias of eq. 6.2 in the returns", uses_engine=True)
def check_laser_bias(*, engine_name: str | None = None, spec: VelodyneSpec | None = None, bias_offset_m: float = 0.0
                    ) -> Check:
    """Each laser's mean range error on the 3 m wall equals its drawn bias epsilon_bias,i (eq. 6.2).

    Parameters
    ----------
    engine_name : {"mitsuba", "open3d"} or None
    spec : VelodyneSpec, optional
    bias_offset_m : float
        Added to the expected biases (a wrong reference, to show the check can fail).

    Returns
    -------
    Check

    Notes
    -----
    Per laser ``k`` the mean of ``distance_noisy - distance`` over its
    ``n_k`` returns has standard error ``sigma_ray / sqrt(n_k)``; the
    tolerance is 5 such errors for the laser with the fewest returns (about
    3 mm), so every laser's bias must show up where it was drawn (the biases
    themselves spread over ±0.2 m).
    """
    spec = velodyne_spec() if spec is None else spec
    frame, error, laser, engine_used = _wall_scan(engine_name, spec)
    ids = np.unique(laser)
    counts = np.array([np.count_nonzero(laser == k) for k in ids])
    measured = [float(error[laser == k].mean()) for k in ids]
    expected = frame.laser_bias_m[ids] + bias_offset_m
    tolerance = 5.0 * spec.sigma_ray_m / math.sqrt(counts.min()) if len(ids) else 0.0
    return make_check(
        id="lidar.noise.laser-bias", title="Per-laser range bias epsilon_bias,i (eq. 6.2), HDL-64E S2",
        quantity="mean range error of each laser on a wall", unit="m",
        reference=f"{_THESIS}, eq. 6.2: dist_noisy = dist_real + epsilon_bias,i + epsilon_ray",
        expected=expected, measured=measured, tolerance=tolerance, labels=[f"laser {k}" for k in ids],
        method=(f"the rotation of lidar.noise.sigma-ray (wall at {_WALL_M:g} m, {engine_used}); expected: the "
                f"biases draw_laser_bias() drew from seed {_BIAS_SEED}"),
        tolerance_basis=(f"5 standard errors of a mean, 5 sigma_ray / sqrt(min n_k), sigma_ray = "
                         f"{spec.sigma_ray_m:g} m, min n_k = {int(counts.min()) if len(ids) else 0}"),
        detail=f"{len(ids)} of {spec.num_lasers} lasers hit the wall; returns per laser {counts.min()}..{counts.max()}",
    )


@register("lidar.noise.per-laser-sigma", "Per-ray noise sigma of every laser (eq. 6.2)", uses_engine=True)
def check_per_laser_sigma(*, engine_name: str | None = None, expected_sigma_m: float = 0.02,
                          spec: VelodyneSpec | None = None) -> Check:
    """Each laser's own spread of the per-ray error on the 3 m wall, against the data sheet's 2 cm.

    Parameters
    ----------
    engine_name : {"mitsuba", "open3d"} or None
    expected_sigma_m : float
        The reference sigma_ray (HDL-64E S2 data sheet "<2 cm accuracy (1 sigma)").
    spec : VelodyneSpec, optional

    Returns
    -------
    Check

    Notes
    -----
    eq. 6.2's epsilon_ray has one sigma for every laser; a model that drew it
    per laser, or let it depend on the laser's bias, would show here and not
    in the pooled :func:`check_sigma_ray`.  Per laser the sample standard
    deviation of ``distance_noisy - distance`` (its bias is a constant and
    drops out) over its ``n_k`` ~940 returns has standard error ``sigma /
    sqrt(2 n_k)``; tolerance 5 of them for the laser with the fewest returns
    (2.3 mm).
    """
    spec = velodyne_spec() if spec is None else spec
    frame, error, laser, engine_used = _wall_scan(engine_name, spec)
    ids = np.unique(laser)
    counts = np.array([np.count_nonzero(laser == k) for k in ids])
    measured = [float(np.std(error[laser == k], ddof=1)) if n > 1 else math.nan for k, n in zip(ids, counts)]
    tolerance = 5.0 * expected_sigma_m / math.sqrt(2.0 * counts.min()) if len(ids) else 0.0
    return make_check(
        id="lidar.noise.per-laser-sigma", title="Per-ray range noise of each laser (eq. 6.2), HDL-64E S2",
        quantity="standard deviation of each laser's range error on a wall", unit="m",
        reference=(f"{_THESIS}, eq. 6.2 (epsilon_ray ~ N(0, sigma_ray), the same for every laser); Velodyne "
                   "HDL-64E S2 data sheet: '<2 cm accuracy (1 sigma)'"),
        expected=[expected_sigma_m] * len(ids), measured=measured, tolerance=tolerance,
        labels=[f"laser {k}" for k in ids],
        method=(f"the rotation of lidar.noise.sigma-ray (wall at {_WALL_M:g} m, {engine_used}); per laser std "
                "(ddof 1) of distance_noisy_m - distance_m"),
        tolerance_basis=(f"5 standard errors of a sample standard deviation, 5 sigma / sqrt(2 min n_k), "
                         f"min n_k = {int(counts.min()) if len(ids) else 0}"),
        detail=f"{len(ids)} lasers; returns per laser {counts.min()}..{counts.max()}",
    )


@register("lidar.noise.sigma-bias", "Spread of the per-laser bias (eq. 6.2, calibration)")
def check_sigma_bias(*, expected_sigma_m: float = 0.065903, instances: int = 300) -> Check:
    """Standard deviation of the drawn per-laser biases against the calibration file's dist_correction spread.

    Parameters
    ----------
    expected_sigma_m : float
        Sample standard deviation of ``dist_correction`` in ``64e_utexas.yaml``
        (0.065903 m, fixtures/velodyne/SOURCES.md; the thesis's own sensor
        gave 0.063108 m, §6.3.1.1).
    instances : int
        Sensor instances drawn (seeds 0..instances-1), 64 biases each.

    Returns
    -------
    Check

    Notes
    -----
    ``N = 64 * instances`` normal draws; the standard error of their sample
    standard deviation is ``sigma / sqrt(2 N)`` (2.7e-4 m for 300 instances);
    tolerance 5 of them.
    """
    spec = velodyne_spec()
    biases = np.concatenate([draw_laser_bias(spec, np.random.default_rng(seed)) for seed in range(instances)])
    n = len(biases)
    return make_check(
        id="lidar.noise.sigma-bias", title="Spread sigma_bias of the per-laser bias (eq. 6.2), HDL-64E S2",
        quantity="standard deviation of epsilon_bias,i over sensor instances", unit="m",
        reference=(f"{_THESIS}, eq. 6.2 and §6.3.1.1 (sigma from the calibration's distance corrections, "
                   "Figure 51); fixtures/velodyne/64e_utexas.yaml dist_correction, sample std 0.065903 m "
                   "(fixtures/velodyne/SOURCES.md)"),
        expected=expected_sigma_m, measured=float(np.std(biases, ddof=1)),
        tolerance=5.0 * expected_sigma_m / math.sqrt(2.0 * n),
        method=f"draw_laser_bias(velodyne_spec(), default_rng(seed)) for seeds 0..{instances - 1}; std (ddof 1)",
        tolerance_basis=f"5 standard errors of a sample standard deviation, 5 sigma / sqrt(2 N), N = {n}",
        detail=f"spec.sigma_bias_m = {spec.sigma_bias_m:.6f} m; mean bias {float(biases.mean()):.3g} m (expected 0)",
    )


# ---------------------------------------------------------------------------------------------
# Reflectivity-limited range, eq. 6.1
# ---------------------------------------------------------------------------------------------

_RANGE_STEP_M = 1e-3


@register("lidar.eq61.max-range", "Reflectivity-limited range (eq. 6.1)")
def check_reflectivity_range(*, reflectivities: Sequence[float] = (0.1, 0.2, 0.5, 0.8, 0.9),
                             detected_fn: Callable[..., Any] = detected, d_lower_m: float = 50.0, r_lower: float = 0.10,
                             d_upper_m: float = 120.0, r_upper: float = 0.80) -> Check:
    """Largest range at which a target of reflectivity rho returns, against the thesis's 10 %/50 m, 80 %/120 m.

    Parameters
    ----------
    reflectivities : sequence of float
    detected_fn : callable
        ``detected_fn(distance_m, reflectivity, spec) -> bool array``; default
        :func:`railcert.sensors.lidar.detected`, the rule :func:`simulate` applies.
    d_lower_m, r_lower, d_upper_m, r_upper : float
        The reference figures (thesis §6.3.1, HDL-64E S2 data sheet).

    Returns
    -------
    Check

    Notes
    -----
    Expected ``min(d_upper, d_lower + (rho - r_lower) (d_upper - d_lower) /
    (r_upper - r_lower))``, the linear interpolation of the thesis text and
    Figure 49 (60 m at rho = 0.2; 120 m at 0.8 and 0.9, where the data sheet's
    maximum range cuts).  Measured on a 1 mm grid of ranges, so the tolerance
    is 2 mm: one grid step plus the rounding of the ramp at its end points.
    """
    spec = velodyne_spec()
    distances = np.arange(0.0, d_upper_m + 10.0, _RANGE_STEP_M)
    measured = []
    for rho in reflectivities:
        ok = np.asarray(detected_fn(distances, np.full(len(distances), rho), spec), dtype=bool)
        measured.append(float(distances[ok].max()) if ok.any() else math.nan)
    rho = np.asarray(reflectivities, dtype=np.float64)
    expected = np.minimum(d_upper_m, d_lower_m + (rho - r_lower) * (d_upper_m - d_lower_m) / (r_upper - r_lower))
    return make_check(
        id="lidar.eq61.max-range", title="Reflectivity-limited range (eq. 6.1), HDL-64E S2",
        quantity="largest range with a return, per target reflectivity", unit="m",
        reference=(f"{_THESIS}, §6.3.1 and eq. 6.1 with Figure 49 (10 % reflectivity at 50 m, 80 % at 120 m, "
                   "linear in between; the printed numerator misses '- d_lower', erratum documented in "
                   "railcert.sensors.lidar.velodyne.required_reflectivity); Velodyne HDL-64E S2 data sheet "
                   "(50 m for pavement ~0.10, 120 m for cars and foliage ~0.80)"),
        expected=expected, measured=measured, tolerance=2 * _RANGE_STEP_M,
        labels=[f"rho = {r:g}" for r in reflectivities],
        method=(f"detected(d, rho, velodyne_spec()) on d = 0..{d_upper_m + 10:g} m in {_RANGE_STEP_M * 1e3:g} mm "
                "steps; the largest d that returns"),
        tolerance_basis="two grid steps (2 mm): the grid's resolution plus float rounding at the ramp's ends",
        detail=f"spec: d_lower {spec.d_lower_m:g} m, r_lower {spec.r_lower:g}, max_range {spec.max_range_m:g} m, "
               f"r_upper {spec.r_upper:g}",
    )


#: A wall 55 m ahead, wide enough to reach 100 m slant range: the cut-offs of rho = 0.2 and 0.5 lie on it.
_CUTOFF_WALL_M = 55.0
_CUTOFF_REFLECTIVITIES = (0.2, 0.5)


@register("lidar.eq61.wall-cutoff", "Reflectivity cut-off of eq. 6.1 in a simulated scan", uses_engine=True)
def check_wall_cutoff(*, engine_name: str | None = None, reflectivities: Sequence[float] = _CUTOFF_REFLECTIVITIES,
                      d_lower_m: float = 50.0, r_lower: float = 0.10, d_upper_m: float = 120.0, r_upper: float = 0.80
                     ) -> Check:
    """Farthest return of a simulated scan of a dark wall, against eq. 6.1's cut-off on the same rays.

    Parameters
    ----------
    engine_name : {"mitsuba", "open3d"} or None
    reflectivities : sequence of float
        Wall reflectivities (each scan has one wall).
    d_lower_m, r_lower, d_upper_m, r_upper : float
        The reference figures (thesis §6.3.1: 10 % at 50 m, 80 % at 120 m).

    Returns
    -------
    Check

    Notes
    -----
    The wall at x = 55 m is seen from 55 m to beyond 100 m.  Expected: cast the
    rotation's rays (:func:`railcert.sensors.lidar.fire`) into the same engine
    directly and keep the largest hit range not beyond the thesis's cut-off
    ``d_lower + (rho - r_lower) (d_upper - d_lower) / (r_upper - r_lower)``
    (60 m for rho = 0.2, 90 m for 0.5).  Measured: the largest ``distance_m``
    :func:`railcert.sensors.lidar.simulate` returns, noise off.  Both are the
    same float32 hit of the same ray when the rule is right, so the
    tolerance is 1e-3 m; an r_upper of 0.79 instead of 0.80 moves the
    farthest return by 0.14 m (rho = 0.2) and 0.58 m (rho = 0.5).
    """
    spec = velodyne_spec(noise=False)
    engine = make_engine(engine_name, [MeshInstance(0, *wall_x(_CUTOFF_WALL_M, 120.0, -40.0, 40.0))])
    table = fire(spec, 0.0)
    hits = engine.cast(table.origin_sensor, table.direction_sensor, table.time_s)
    t = hits.t_hit.astype(np.float64)
    expected, measured, counts = [], [], []
    for rho in reflectivities:
        cutoff = d_lower_m + (rho - r_lower) * (d_upper_m - d_lower_m) / (r_upper - r_lower)
        inside = t[np.isfinite(t) & (t <= min(cutoff, d_upper_m))]
        frame = simulate(spec, engine, static_pose_fn(np.eye(4)),
                         scene=SceneOptics(reflectivity_by_object=np.array([rho])),
                         request=FrameRequest(start_time_s=0.0, rng=None))
        returned = frame.points["distance_m"].astype(np.float64)
        expected.append(float(inside.max()) if len(inside) else math.nan)
        measured.append(float(returned.max()) if len(returned) else math.nan)
        counts.append((len(returned), len(inside)))
    return make_check(
        id="lidar.eq61.wall-cutoff", title="Reflectivity cut-off (eq. 6.1) in a simulated HDL-64E S2 scan",
        quantity="farthest return on a wall of reflectivity rho", unit="m",
        reference=(f"{_THESIS}, §6.3.1, eq. 6.1 and Figure 49 (10 % at 50 m, 80 % at 120 m, linear between; "
                   "erratum as in lidar.eq61.max-range)"),
        expected=expected, measured=measured, tolerance=1e-3,
        labels=[f"rho = {r:g}" for r in reflectivities],
        method=(f"simulate() of one rotation ({type(engine).__name__} engine), wall x = {_CUTOFF_WALL_M:g} m, noise "
                "off; expected from engine.cast() of fire()'s rays and the thesis's cut-off"),
        tolerance_basis="1e-3 m: the same float32 hit of the same ray on both sides when the rule is right",
        detail="returns / rays within the cut-off: " + ", ".join(f"rho {r:g}: {a} / {b}"
                                                                   for r, (a, b) in zip(reflectivities, counts)),
    )
