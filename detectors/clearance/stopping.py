"""Stopping distance and the length of the clearance ahead of the train.

The clearance the detector must watch reaches from the train's front to where
the train can stop, plus a margin: an obstacle beyond that can still be
detected later.  This module computes that distance in the mean-value form of
EN 14531-1 ("Railway applications -- Methods for calculation of stopping and
slowing distances and immobilization braking -- Part 1: General algorithms
utilizing mean value calculation for train sets or single vehicles", CEN,
2015+A1:2018)::

    s = v0 * (t_reaction + t_e) + v0^2 / (2 a_e),      t_e = t_a + t_ae / 2

* ``t_reaction``: reaction time of the *autonomous system* (perception,
  decision, command to the brake) -- a railcert input, not part of
  EN 14531-1;
* ``t_a``: brake delay (command to the start of force build-up) and
  ``t_ae``: build-up time (start to full force), so ``t_e`` is EN 14531-1's
  *equivalent response time*; ERA SUBSET-026 §3.13.2.2.3.2.4 defines the same
  quantity for ETCS as ``T_brake_build_up = T_brake_react + 0.5 *
  T_brake_increase``;
* ``a_e``: mean (equivalent) deceleration once the brake is fully applied.

With ``t_a = 0`` this is ``s = v (t_r + t_e/2) + v^2/(2a)`` in the notation
where ``t_e`` names the build-up time.  A speed-dependent deceleration (a step
function, as ETCS uses) is integrated band by band:
``sum_k (v_k,hi^2 - v_k,lo^2) / (2 a_k)``.

Defaults.  No value for a regional train's deceleration, brake build-up time
or an autonomous system's reaction time could be cited from a document that
railcert can point to, so **they are explicit, required parameters**.  What
*can* be cited is the ETCS brake-position conversion model for "lambda"
trains (ERA SUBSET-026 v4.0.0, Appendix A.3.7-A.3.9), which turns a brake
percentage and a train length into a speed-dependent deceleration and an
equivalent build-up time: :func:`etcs_passenger_brake_model` implements it
for passenger trains in brake position P.  It is a conservative planning
model, not a particular vehicle's data.

Gradient: ``gradient`` is rise over run (positive uphill).  Gravity adds
``g * gradient / (1 + M_rotating)`` to the deceleration, the form of the
SUBSET-026 §3.13.4 gradient model, with the conservative rotating-mass
fractions of SUBSET-026 Appendix A.3.1 (``M_rotating_max = 15 %`` uphill,
``M_rotating_min = 2 %`` downhill).  ``g`` is standard gravity,
9.80665 m/s^2 (3rd CGPM, 1901).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from .errors import ClearanceError

__all__ = [
    "STANDARD_GRAVITY_MPS2",
    "M_ROTATING_MAX",
    "M_ROTATING_MIN",
    "BrakeModel",
    "brake_model",
    "etcs_passenger_brake_model",
    "brake_model_for",
    "braking_distance_m",
    "stopping_distance_m",
    "clearance_length_m",
]

#: Standard acceleration of gravity (3rd CGPM 1901; scipy.constants.g).
STANDARD_GRAVITY_MPS2 = 9.80665
#: Rotating-mass fractions of SUBSET-026 Appendix A.3.1 (fixed values M_rotating_max / M_rotating_min).
M_ROTATING_MAX = 0.15
M_ROTATING_MIN = 0.02

_KMH = 1.0 / 3.6


@dataclass(frozen=True)
class BrakeModel:
    """A brake as EN 14531-1's mean-value method sees it.

    Attributes
    ----------
    speed_limits_mps : tuple of float
        Upper speed bound of each deceleration step, ascending, the last one
        ``inf`` (one step: a constant deceleration).
    deceleration_mps2 : tuple of float
        Deceleration of each step (> 0) on level track.
    equivalent_response_s : float
        ``t_e = t_a + t_ae / 2`` (EN 14531-1; SUBSET-026 ``T_brake_build_up``):
        the train runs on at its speed for this long, then decelerates fully.
    source : str
        Where the numbers come from.
    """

    speed_limits_mps: tuple[float, ...]
    deceleration_mps2: tuple[float, ...]
    equivalent_response_s: float
    source: str

    def __post_init__(self):
        v = np.asarray(self.speed_limits_mps, dtype=np.float64)
        a = np.asarray(self.deceleration_mps2, dtype=np.float64)
        if v.ndim != 1 or len(v) == 0 or v.shape != a.shape:
            raise ClearanceError(f"BrakeModel: speed_limits_mps and deceleration_mps2 must be equal-length "
                                 f"non-empty sequences, got {self.speed_limits_mps!r}, {self.deceleration_mps2!r}")
        if v[-1] != np.inf or np.any(np.diff(v) <= 0) or v[0] <= 0:
            raise ClearanceError(f"BrakeModel.speed_limits_mps={self.speed_limits_mps!r}: must be positive, "
                                 f"strictly ascending and end with inf")
        if not np.all((a > 0) & np.isfinite(a)):
            raise ClearanceError(f"BrakeModel.deceleration_mps2={self.deceleration_mps2!r}: must be positive "
                                 f"and finite (m/s^2)")
        if not (np.isfinite(self.equivalent_response_s) and self.equivalent_response_s >= 0):
            raise ClearanceError(f"BrakeModel.equivalent_response_s={self.equivalent_response_s!r}: must be a "
                                 f"finite time >= 0 in seconds")


def brake_model(*, deceleration_mps2: float, delay_s: float, build_up_s: float,
                source: str = "explicit parameters") -> BrakeModel:
    """A constant-deceleration brake from EN 14531-1's quantities.

    Parameters
    ----------
    deceleration_mps2 : float, keyword-only
        Mean deceleration ``a_e`` once the brake is fully applied (> 0).
    delay_s : float, keyword-only
        ``t_a``: from brake command to the start of force build-up.
    build_up_s : float, keyword-only
        ``t_ae``: from the start of build-up to full force.
    source : str, keyword-only
        Provenance of the numbers, carried into reports.

    Returns
    -------
    BrakeModel
        ``equivalent_response_s = delay_s + build_up_s / 2``.
    """
    for name, value in (("delay_s", delay_s), ("build_up_s", build_up_s)):
        if not (np.isfinite(value) and value >= 0):
            raise ClearanceError(f"{name}={value!r}: must be a finite time >= 0 in seconds")
    return BrakeModel((np.inf,), (float(deceleration_mps2),), float(delay_s) + 0.5 * float(build_up_s), source)


#: SUBSET-026 A.3.7.6 polynomial coefficients (a3_n, a2_n, a1_n, a0_n), n = 1..5, deceleration in m/s^2.
_A_N = (
    (-6.30e-07, 6.10e-05, 4.72e-03, 0.0663),
    (2.73e-07, -4.54e-06, 5.14e-03, 0.1300),
    (5.58e-08, -6.76e-06, 5.81e-03, 0.0479),
    (3.00e-08, -3.85e-06, 5.52e-03, 0.0480),
    (3.23e-09, 1.66e-06, 5.06e-03, 0.0559),
)
#: Upper speed bound of step n (A.3.7.5), km/h.
_BAND_TOP_KMH = (100.0, 120.0, 150.0, 180.0, np.inf)


def etcs_passenger_brake_model(*, brake_percentage: float, train_length_m: float, service: bool = False,
                               target_speed_zero: bool = True) -> BrakeModel:
    """ETCS brake-position conversion model, passenger train in P (ERA SUBSET-026 Appendix A.3).

    Parameters
    ----------
    brake_percentage : float, keyword-only
        Brake percentage ``lambda`` (Train Data), 30..250 % (SUBSET-026
        §3.13.3: conditions for using the conversion model).
    train_length_m : float, keyword-only
        Train length, up to 900 m for passenger trains in P.
    service : bool, keyword-only
        False: emergency brake; True: full service brake.
    target_speed_zero : bool, keyword-only
        True (stopping): ``T_brake_*_cm0``; False: ``T_brake_*_cmt`` (times
        ``kto = 1.20``, A.3.8.5).

    Returns
    -------
    BrakeModel

    Notes
    -----
    * A.3.7.1: ``lambda_0 = lambda`` (emergency), ``min(lambda, 135)`` (service).
    * A.3.7.3-4: first step up to ``V_lim = 16.85 * lambda_0^0.428`` km/h with
      ``AD_0 = 0.0075 * lambda_0 + 0.076`` m/s^2.
    * A.3.7.5-6: further steps ``AD_n = a3 l^3 + a2 l^2 + a1 l + a0`` for the
      speed bands ``(max(V_lim, B_{n-1}), B_n]``, ``B = 100, 120, 150, 180, inf``
      km/h; a band that ``V_lim`` already covers is ignored.
    * A.3.8.1 (emergency): ``T_brake_basic_eb = 2.30 + 0.17 (L/100)^2`` s with
      ``L = max(400 m, train length)``.
    * A.3.9.1 (service): ``T_brake_basic_sb = 3.00 + 1.50 (L/100) + 0.10 (L/100)^2``
      s with ``L`` the train length.
    * These are *equivalent* build-up times (3.13.2.2.3.2.4); the brake
      reaction times of A.3.8.6 / A.3.9.8 (1.42 s / 1.06 s) are part of them.
    * The correction factors an ETCS on-board applies on top (Kdry_rst,
      Kwet_rst, Kv_int, Kr_int, Kt_int) are *not* applied here.
    """
    lam = float(brake_percentage)
    length = float(train_length_m)
    if not 30.0 <= lam <= 250.0:
        raise ClearanceError(f"brake_percentage={brake_percentage!r}: the SUBSET-026 conversion model is valid "
                             f"for 30..250 %")
    if not 0.0 < length <= 900.0:
        raise ClearanceError(f"train_length_m={train_length_m!r}: the SUBSET-026 conversion model for passenger "
                             f"trains in P is valid for 0 < length <= 900 m")
    lam0 = min(lam, 135.0) if service else lam
    v_lim_kmh = 16.85 * lam0 ** 0.428
    limits = [v_lim_kmh]
    decels = [0.0075 * lam0 + 0.076]
    lower = -np.inf
    for (a3, a2, a1, a0), top in zip(_A_N, _BAND_TOP_KMH):
        lo = max(v_lim_kmh, lower)
        if lo < top:
            limits.append(top)
            decels.append(((a3 * lam0 + a2) * lam0 + a1) * lam0 + a0)
        lower = top
    if service:
        t_basic = 3.00 + 1.50 * (length / 100.0) + 0.10 * (length / 100.0) ** 2
        which = "A.3.9.1 (service, passenger in P)"
    else:
        ell = max(400.0, length)
        t_basic = 2.30 + 0.00 * (ell / 100.0) + 0.17 * (ell / 100.0) ** 2
        which = "A.3.8.1 (emergency, passenger in P)"
    t_e = t_basic if target_speed_zero else 1.20 * t_basic
    return BrakeModel(tuple(v * _KMH for v in limits), tuple(decels), t_e,
                      f"ERA SUBSET-026 v4.0.0 Appendix A.3.7 and {which}: brake percentage {lam:g} %, "
                      f"train length {length:g} m, {'cm0' if target_speed_zero else 'cmt'}; no correction factors")


def brake_model_for(brake: Any, *, train_length_m: float | None) -> BrakeModel:
    """The :class:`BrakeModel` of a scenario's ``train.brake``.

    Parameters
    ----------
    brake : railcert.harness.scenario.model.BrakeSpec
        Either ``deceleration_mps2`` + ``delay_s`` + ``build_up_s`` (explicit,
        :func:`brake_model`) or ``brake_percentage`` (ETCS conversion model,
        :func:`etcs_passenger_brake_model`); ``emergency=False`` selects the
        full service brake of the conversion model.
    train_length_m : float or None, keyword-only
        Needed by the conversion model (``TrainSpec.length_m``).

    Raises
    ------
    ClearanceError
        Neither or both forms are given, or the conversion model lacks the length.
    """
    explicit = [getattr(brake, k, None) for k in ("deceleration_mps2", "delay_s", "build_up_s")]
    percentage = getattr(brake, "brake_percentage", None)
    emergency = bool(getattr(brake, "emergency", True))
    if percentage is not None and all(v is None for v in explicit):
        if train_length_m is None:
            raise ClearanceError("train.length_m: not given; the ETCS conversion model (train.brake."
                                 "brake_percentage) needs the train length in metres")
        return etcs_passenger_brake_model(brake_percentage=percentage, train_length_m=train_length_m,
                                          service=not emergency)
    if percentage is None and all(v is not None for v in explicit):
        a, t_a, t_ae = explicit
        return brake_model(deceleration_mps2=a, delay_s=t_a, build_up_s=t_ae,
                           source=f"train.brake: deceleration {a:g} m/s^2, delay {t_a:g} s, build-up {t_ae:g} s")
    raise ClearanceError(f"train.brake={brake!r}: give either deceleration_mps2, delay_s and build_up_s, or "
                         f"brake_percentage alone")


def _effective_decelerations(model: BrakeModel, gradient: float) -> np.ndarray:
    if not np.isfinite(gradient):
        raise ClearanceError(f"gradient={gradient!r}: must be finite (rise over run)")
    rotating = M_ROTATING_MAX if gradient > 0 else M_ROTATING_MIN
    return np.asarray(model.deceleration_mps2) + STANDARD_GRAVITY_MPS2 * gradient / (1.0 + rotating)


def braking_distance_m(speed_mps: npt.ArrayLike, model: BrakeModel, *, gradient: float = 0.0) -> np.ndarray:
    """Distance travelled while fully braked from ``speed_mps`` to standstill.

    Parameters
    ----------
    speed_mps : float or ndarray of shape (N,)
        Speed when full deceleration starts (>= 0).
    model : BrakeModel
    gradient : float, keyword-only
        Rise over run, positive uphill.

    Returns
    -------
    ndarray of shape (N,)
        ``sum_k (v_k,hi^2 - v_k,lo^2) / (2 a_k)`` over the deceleration steps
        below the speed; ``inf`` where a step's effective deceleration is not
        positive (a downhill the brake cannot hold).
    """
    v = np.asarray(speed_mps, dtype=np.float64)
    if np.any(~(v >= 0.0)) or not np.all(np.isfinite(v)):
        raise ClearanceError(f"speed_mps: must be finite and >= 0, got {v}")
    a = _effective_decelerations(model, gradient)
    tops = np.asarray(model.speed_limits_mps)
    bottoms = np.r_[0.0, tops[:-1]]
    hi = np.minimum(v[..., None], tops)
    lo = np.minimum(v[..., None], bottoms)
    with np.errstate(divide="ignore", invalid="ignore"):
        per_band = np.where(hi > lo, (hi * hi - lo * lo) / (2.0 * a), 0.0)
    cannot_stop = np.any((hi > lo) & ~(a > 0.0), axis=-1)
    return np.where(cannot_stop, np.inf, per_band.sum(axis=-1))


def stopping_distance_m(speed_mps: npt.ArrayLike, model: BrakeModel, *, reaction_time_s: float, gradient: float = 0.0
                       ) -> np.ndarray:
    """Stopping distance: ``v (t_reaction + t_e) + braking distance`` (EN 14531-1, mean value).

    Parameters
    ----------
    speed_mps : float or ndarray of shape (N,)
        Speed when the obstacle is detected.
    model : BrakeModel
        From :func:`brake_model` or :func:`etcs_passenger_brake_model`.
    reaction_time_s : float, keyword-only
        Reaction time of the autonomous system (detection to brake command);
        no default: there is no citable value.
    gradient : float, keyword-only
        Rise over run, positive uphill (applied to the braking phase only).

    Returns
    -------
    ndarray of shape (N,)
        Metres from the point of detection to standstill.
    """
    if not (np.isfinite(reaction_time_s) and reaction_time_s >= 0):
        raise ClearanceError(f"reaction_time_s={reaction_time_s!r}: must be a finite time >= 0 in seconds")
    v = np.asarray(speed_mps, dtype=np.float64)
    return v * (reaction_time_s + model.equivalent_response_s) + braking_distance_m(v, model, gradient=gradient)


def clearance_length_m(speed_mps: npt.ArrayLike, model: BrakeModel, *, reaction_time_s: float, margin_m: float,
                       gradient: float = 0.0) -> np.ndarray:
    """How far ahead the clearance reaches: stopping distance plus a margin.

    Parameters
    ----------
    speed_mps : float or ndarray of shape (N,)
    model : BrakeModel
    reaction_time_s : float, keyword-only
    margin_m : float, keyword-only
        Extra length beyond the stopping point (>= 0); no default.
    gradient : float, keyword-only

    Returns
    -------
    ndarray of shape (N,)
        Use as ``s_range_m=(s_front, s_front + length)`` in
        :func:`~railcert.detectors.clearance.swept.inside_swept_profile`.
    """
    if not (np.isfinite(margin_m) and margin_m >= 0):
        raise ClearanceError(f"margin_m={margin_m!r}: must be a finite length >= 0 in metres")
    return stopping_distance_m(speed_mps, model, reaction_time_s=reaction_time_s, gradient=gradient) + margin_m
