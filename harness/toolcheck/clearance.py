"""Tool-validation checks of the track clearance: the curve outline (eq. 4.1-4.3) and the stopping distance."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from scipy import integrate

from railcert.detectors.clearance import loading_gauge, stopping
from railcert.detectors.clearance.outline import DEFAULT_EPSILON_M, dynamic_outline

from .core import Check, make_check, register

__all__ = ["outline_by_construction_m", "check_curve_outline", "check_stopping_en14531",
           "check_stopping_etcs"]

_THESIS = "M. Gschwandtner, Support Framework for Obstacle Detection on Autonomous Trains, PhD thesis, " \
          "University of Salzburg, 2012"

#: Curve radii of the check: a tight branch-line curve, a usual one, a main-line one.
_RADII_M = (150.0, 300.0, 1000.0)
#: Vehicle of the check: a 26.4 m body on bogie centres 19.0 m apart (as on UIC-Z type coaches); the
#: geometry holds for any vehicle, these make the overthrows realistic (0.3 m at 150 m).
_LENGTH_M = 26.4
_PIVOTS_M = 19.0


def outline_by_construction_m(radius_m: float, *, axle_distance_m: float, width_m: float, length_m: float,
                              epsilon_m: float) -> tuple[float, float]:
    """``(t_inner, t_outer)`` from coordinates: the vehicle rectangle placed with both pivots on the curve.

    Curve centre at the origin; the pivots at angles ``+-asin(d / 2r)`` on the
    circle of radius ``r``; the body is the rectangle of length ``L`` and
    width ``G`` centred on the chord between them.  ``t_inner = r - |e_i|`` (the
    mid-point of the inner long side), ``t_outer = |e_o'| - r`` (the outer
    corner), each plus ``epsilon`` (thesis Figures 26-28, text after Figure 28).

    Parameters
    ----------
    radius_m : float
        Curve radius of the track centreline (> ``axle_distance_m / 2``).
    axle_distance_m, width_m, length_m, epsilon_m : float, keyword-only
        ``d_axle``, ``G_max``, ``L`` and the margin, metres.

    Returns
    -------
    t_inner_m, t_outer_m : float
        Thresholds from the centreline toward and away from the curve centre.
    """
    theta = math.asin(axle_distance_m / (2.0 * radius_m))
    pivots = radius_m * np.array([[math.sin(theta), math.cos(theta)], [-math.sin(theta), math.cos(theta)]])
    mid = pivots.mean(axis=0)
    along = (pivots[0] - pivots[1]) / np.linalg.norm(pivots[0] - pivots[1])
    outward = mid / np.linalg.norm(mid)
    inner_mid = mid - 0.5 * width_m * outward
    corners = [mid + s * 0.5 * length_m * along + 0.5 * width_m * outward for s in (-1.0, 1.0)]
    t_inner = radius_m - float(np.linalg.norm(inner_mid)) + epsilon_m
    t_outer = max(float(np.linalg.norm(c)) for c in corners) - radius_m + epsilon_m
    return t_inner, t_outer


@register("clearance.outline.eq41-43", "Curve-dependent clearance outline (thesis eq. 4.1-4.3)")
def check_curve_outline(*, outline_fn: Callable[..., Any] = dynamic_outline, radii_m: Sequence[float] = _RADII_M,
                        epsilon_m: float = DEFAULT_EPSILON_M, gauge: str = "UIC-G1") -> Check:
    """Inner and outer thresholds of the dynamic outline against the vehicle placed in the curve by coordinates.

    Parameters
    ----------
    outline_fn : callable
        The outline under test (default
        :func:`railcert.detectors.clearance.outline.dynamic_outline`).
    radii_m : sequence of float
    epsilon_m : float
    gauge : str
        Loading gauge whose full width is ``G_max`` (UIC-G1: 3.15 m).

    Returns
    -------
    Check

    Notes
    -----
    Expected by :func:`outline_by_construction_m`, which never uses eq. 4.1-4.3:
    it builds the pivots, chord, rectangle and corner as vectors.  The radii
    are 150-1000 m, so the direct differences lose ~``r * 2e-16`` to
    cancellation; tolerance 1e-9 m absolute (1 nm), far below anything
    physical, so any algebraic slip (a missing ``G/2``, ``L`` for ``L/2``) fails.
    """
    width = loading_gauge(gauge).max_width_m
    expected, measured, labels = [], [], []
    for r in radii_m:
        t_in, t_out = outline_by_construction_m(r, axle_distance_m=_PIVOTS_M, width_m=width, length_m=_LENGTH_M,
                                                epsilon_m=epsilon_m)
        got = outline_fn(r, axle_distance_m=_PIVOTS_M, width_m=width, length_m=_LENGTH_M, epsilon_m=epsilon_m)
        expected += [t_in, t_out]
        measured += [float(got.t_inner_m), float(got.t_outer_m)]
        labels += [f"t_inner, r = {r:g} m", f"t_outer, r = {r:g} m"]
    return make_check(
        id="clearance.outline.eq41-43", title="Curve-dependent clearance outline (eq. 4.1-4.3)",
        quantity="lateral threshold of the obstacle space from the track centreline", unit="m",
        reference=(f"{_THESIS}, §4.2.2, eq. 4.1 h_c = sqrt(r^2 - (d_axle/2)^2), eq. 4.2 r_ei = h_c - G_max/2, "
                   "eq. 4.3 r_eo' = sqrt((h_c + G_max/2)^2 + (L/2)^2), t_inner = (r - r_ei) + eps, "
                   "t_outer = (r_eo' - r) + eps; G_max of the UIC G1 (Berne) gauge, 3.15 m"),
        expected=expected, measured=measured, tolerance=1e-9, labels=labels,
        method=(f"dynamic_outline(r, axle_distance_m={_PIVOTS_M:g}, width_m={width:g}, length_m={_LENGTH_M:g}, "
                f"epsilon_m={epsilon_m:g}) against the vehicle rectangle built from coordinates"),
        tolerance_basis="1e-9 m: double-precision cancellation at r <= 1000 m is ~2e-13 m",
        detail=f"gauge {gauge}: G_max = {width:g} m; vehicle L = {_LENGTH_M:g} m, d_axle = {_PIVOTS_M:g} m",
    )


def _travelled_m(speed_mps: float, *, response_s: float, decel_of_speed, limits_mps) -> float:
    """Distance to standstill by integrating ``ds = v dv / a(v)`` band by band with scipy's quad.

    Independent of :func:`railcert.detectors.clearance.stopping.braking_distance_m`'s
    closed-form band sum: each band is integrated numerically, breaks at the band limits.

    Parameters
    ----------
    speed_mps : float
        Speed at detection.
    response_s : float, keyword-only
        Time run at ``speed_mps`` before full deceleration (reaction plus equivalent response).
    decel_of_speed : callable, keyword-only
        ``a(v)`` in m/s^2, constant inside each band.
    limits_mps : sequence of float, keyword-only
        Upper speed of each band, ascending, the last ``inf``.

    Returns
    -------
    float
        Metres from detection to standstill.
    """
    total = speed_mps * response_s
    lower = 0.0
    for top in limits_mps:
        hi = min(speed_mps, top)
        if hi > lower:
            a = decel_of_speed(0.5 * (lower + hi))
            value, _ = integrate.quad(lambda v: v / a, lower, hi, epsabs=0.0, epsrel=1e-13)
            total += value
        lower = top
    return total


_EN14531_SPEEDS_MPS = (10.0, 20.0, 100.0 / 3.6)


@register("clearance.stopping.en14531", "Stopping distance, EN 14531-1 mean-value method")
def check_stopping_en14531(*, stopping_fn: Callable[..., Any] = stopping.stopping_distance_m,
                           speeds_mps: Sequence[float] = _EN14531_SPEEDS_MPS, deceleration_mps2: float = 1.0,
                           delay_s: float = 0.5, build_up_s: float = 2.0, reaction_time_s: float = 1.0) -> Check:
    """Constant-deceleration stopping distance against EN 14531-1's ``v (t_r + t_a + t_ae / 2) + v^2 / (2 a)``.

    Parameters
    ----------
    stopping_fn : callable
        ``stopping_fn(speed, model, reaction_time_s=) -> m``; default
        :func:`railcert.detectors.clearance.stopping.stopping_distance_m`.
    speeds_mps : sequence of float
    deceleration_mps2, delay_s, build_up_s, reaction_time_s : float
        The example brake (explicit inputs; no citable vehicle values exist).

    Returns
    -------
    Check

    Notes
    -----
    Expected by numerical integration of the motion (:func:`_travelled_m`):
    the train runs at ``v`` for ``t_r + t_e`` with EN 14531-1's equivalent
    response time ``t_e = t_a + t_ae / 2``, then decelerates at ``a``.  At
    20 m/s: 20 (1 + 1.5) + 400 / 2 = 250 m.  Tolerance 1e-6 m (quadrature to
    1e-13 relative); a missing half of ``t_ae`` moves it by ``v t_ae / 2`` = 20 m.
    """
    model = stopping.brake_model(deceleration_mps2=deceleration_mps2, delay_s=delay_s, build_up_s=build_up_s)
    t_e = delay_s + 0.5 * build_up_s
    expected = [_travelled_m(v, response_s=reaction_time_s + t_e, decel_of_speed=lambda _v: deceleration_mps2,
                             limits_mps=(math.inf,)) for v in speeds_mps]
    measured = [float(stopping_fn(v, model, reaction_time_s=reaction_time_s)) for v in speeds_mps]
    return make_check(
        id="clearance.stopping.en14531", title="Stopping distance, EN 14531-1 mean value (constant deceleration)",
        quantity="distance from detection to standstill", unit="m",
        reference=("EN 14531-1:2015+A1:2018, Railway applications - Methods for calculation of stopping and "
                   "slowing distances and immobilization braking - Part 1, mean-value method with the "
                   "equivalent response time t_e = t_a + t_ae / 2"),
        expected=expected, measured=measured, tolerance=1e-6, labels=[f"v = {v:.4g} m/s" for v in speeds_mps],
        method=(f"stopping_distance_m(v, brake_model(deceleration_mps2={deceleration_mps2:g}, delay_s={delay_s:g}, "
                f"build_up_s={build_up_s:g}), reaction_time_s={reaction_time_s:g})"),
        tolerance_basis="1e-6 m: numerical quadrature to 1e-13 relative on distances below 1 km",
        detail=f"equivalent response time t_e = {model.equivalent_response_s:g} s",
    )


def _subset026_deceleration(lam: float, v_kmh: float) -> float:
    """SUBSET-026 A.3.7 deceleration of a passenger train in P at ``v_kmh``, transcribed from the appendix."""
    if v_kmh <= 16.85 * lam ** 0.428:  # A.3.7.3-4: V_lim and AD_0
        return 0.0075 * lam + 0.076
    bands = ((100.0, (-6.30e-07, 6.10e-05, 4.72e-03, 0.0663)), (120.0, (2.73e-07, -4.54e-06, 5.14e-03, 0.1300)),
             (150.0, (5.58e-08, -6.76e-06, 5.81e-03, 0.0479)), (180.0, (3.00e-08, -3.85e-06, 5.52e-03, 0.0480)),
             (math.inf, (3.23e-09, 1.66e-06, 5.06e-03, 0.0559)))
    # A.3.7.5-6: the first band whose top is at or above the speed (the last one is unbounded)
    a3, a2, a1, a0 = next(coefficients for top, coefficients in bands if v_kmh <= top)
    return a3 * lam ** 3 + a2 * lam ** 2 + a1 * lam + a0


_ETCS_SPEEDS_MPS = (30.0, 45.0, 55.0)


@register("clearance.stopping.etcs", "Stopping distance, ETCS conversion model (SUBSET-026 A.3)")
def check_stopping_etcs(*, stopping_fn: Callable[..., Any] = stopping.stopping_distance_m,
                        speeds_mps: Sequence[float] = _ETCS_SPEEDS_MPS, brake_percentage: float = 135.0,
                        train_length_m: float = 100.0, reaction_time_s: float = 1.0) -> Check:
    """Emergency stopping distance of the ETCS lambda conversion model against the motion integrated numerically.

    Parameters
    ----------
    stopping_fn : callable
        Default :func:`railcert.detectors.clearance.stopping.stopping_distance_m`.
    speeds_mps : sequence of float
        30 m/s stays in the first step; 45 and 55 m/s cross two and three steps.
    brake_percentage, train_length_m, reaction_time_s : float

    Returns
    -------
    Check

    Notes
    -----
    Expected: deceleration steps and the emergency build-up time
    ``T_brake_basic_eb = 2.30 + 0.17 (max(400, L) / 100)^2`` transcribed here
    from ERA SUBSET-026 v4.0.0 Appendix A.3.7-A.3.8 (independently of
    :func:`~railcert.detectors.clearance.stopping.etcs_passenger_brake_model`),
    integrated with :func:`_travelled_m`.  At 30 m/s, lambda 135 %: 30 (1 +
    5.02) + 900 / (2 x 1.0885) = 594.013 m.  Tolerance 1e-6 m, as for the
    EN 14531-1 check; a band edge in the wrong unit moves it by metres.
    """
    lam, kmh = float(brake_percentage), 1.0 / 3.6
    t_basic = 2.30 + 0.17 * (max(400.0, train_length_m) / 100.0) ** 2
    limits = [16.85 * lam ** 0.428, 100.0, 120.0, 150.0, 180.0, math.inf]
    limits = sorted({max(limits[0], x) for x in limits})  # bands below V_lim merge into AD_0 (A.3.7.5)
    expected = [_travelled_m(v, response_s=reaction_time_s + t_basic,
                             decel_of_speed=lambda u: _subset026_deceleration(lam, u / kmh),
                             limits_mps=[x * kmh for x in limits]) for v in speeds_mps]
    model = stopping.etcs_passenger_brake_model(brake_percentage=lam, train_length_m=train_length_m)
    measured = [float(stopping_fn(v, model, reaction_time_s=reaction_time_s)) for v in speeds_mps]
    return make_check(
        id="clearance.stopping.etcs", title=f"Stopping distance, ETCS conversion model (lambda {lam:g} %)",
        quantity="emergency stopping distance from detection to standstill", unit="m",
        reference=("ERA SUBSET-026 v4.0.0, Appendix A.3.7 (deceleration from the brake percentage, passenger "
                   "train in P) and A.3.8.1 (T_brake_basic_eb); EN 14531-1 mean-value form"),
        expected=expected, measured=measured, tolerance=1e-6, labels=[f"v = {v:g} m/s" for v in speeds_mps],
        method=(f"stopping_distance_m(v, etcs_passenger_brake_model(brake_percentage={lam:g}, "
                f"train_length_m={train_length_m:g}), reaction_time_s={reaction_time_s:g})"),
        tolerance_basis="1e-6 m: numerical quadrature to 1e-13 relative on distances below 2 km",
        detail=(f"T_brake_basic_eb = {t_basic:g} s; V_lim = {limits[0]:.2f} km/h; model steps "
                + ", ".join(f"{a:.4f}" for a in model.deceleration_mps2) + " m/s^2"),
    )
