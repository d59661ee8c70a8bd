"""The train's longitudinal dynamics in the loop: the model, its parameters and the train's state.

The model runs in the built-in FMU (:class:`railcert.harness.loop.fmu_train.FmuTrain`)
and in a Python oracle (:class:`railcert.harness.loop.reference_train.ReferenceTrain`).

Model (the built-in FMU, ``harness/loop/fmu/``, and :class:`ReferenceTrain`)::

    m (1 + rho) dv/dt = tau F_max(v) - b a_eb m (1 + rho) - (A + B v + C v^2) - m g i
    F_max(v) = min(F_0, P / v),    dx/dt = v,    v >= 0 (no roll-back)

* ``tau`` = ``traction_command`` in [0, 1]; ``b`` = applied brake level in
  [0, 1] (fraction of the emergency-brake force, so full braking decelerates
  by ``a_eb`` on level track without resistance);
* ``brake_command`` in [0, 1] asks for a brake level.  1 is the emergency
  brake (the last position of a driver's brake valve), anything below is the
  service brake.  A change takes effect after the delay ``t_a`` and the force
  then ramps linearly, reaching the new level after the build-up time
  ``t_ae`` (EN 14531-1: "Railway applications -- Methods for calculation of
  stopping and slowing distances and immobilization braking -- Part 1",
  CEN 2015+A1:2018; its equivalent response time is ``t_e = t_a + t_ae/2``);
  a decrease releases over ``brake_release_s`` after the service delay;
* ``i`` = gradient (rise over run), ``g`` = 9.80665 m/s^2.

For this model the stopping distance from speed ``v`` with the emergency
brake on level track without resistance is exactly (when the train is still
moving at the end of the build-up)::

    s = v (t_r + t_a) + (v t_ae - a t_ae^2 / 6) + (v - a t_ae / 2)^2 / (2 a)
      = v (t_r + t_e) + v^2 / (2 a) - a t_ae^2 / 24

i.e. EN 14531-1's mean-value form (:func:`railcert.detectors.clearance.stopping_distance_m`)
minus ``a t_ae^2 / 24`` (:func:`closed_form_stopping_distance_m`).

Parameters of a regional railcar (:meth:`TrainParameters.regional_dmu`), each
with its source (see also ``harness/loop/fmu/SOURCES.md``):

* mass 190 t, inertia coefficient 1.05 (``rho = 0.05``), Davis A = 1596 N,
  B = 60.876 N s/m, C = 5.17104 N s^2/m^2, maximum tractive effort 158 kN,
  comfort acceleration 0.25 m/s^2, service deceleration ("const_gamma")
  0.5 m/s^2, 160 km/h, 80 m: OSRD's "DMU Regional train"
  (OpenRailAssociation/osrd ``tests/data/rolling_stocks/realistic/dmu-regional-train.json``
  at commit c66f341d2b2d6fc3b11bb74f31af815cbd29fa96).  The power limit
  900 kW is read off its effort curve (108 kN at 30 km/h, 81 kN at 40 km/h,
  54 kN at 60 km/h: ``F v`` = 900 kW).
* Emergency brake 1.201 m/s^2: ERA SUBSET-026 v4.0.0 A.3.7.3 (conversion
  model, brake percentage 150 %, valid below 143.9 km/h); equivalent response
  time 5.02 s (A.3.8.1, train length <= 400 m), service 4.264 s (A.3.9.1,
  80 m).  The split into ``t_a`` and ``t_ae`` uses ``t_ae = 4 s``, the middle
  of the 3..5 s application time of brake position P (UIC 540 / EN 15355);
  release 17.5 s, the middle of their 15..20 s release time.  These are
  conservative planning values; a scenario's ``train.brake`` replaces the
  emergency brake (:meth:`TrainParameters.with_brake`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Mapping

import numpy as np

from railcert.detectors.clearance import brake_model_for

from .errors import FmuError

__all__ = [
    "STANDARD_GRAVITY_MPS2", "FMU_ROLES", "REQUIRED_ROLES", "BUILTIN_VARIABLES", "TrainParameters", "TrainState",
    "Trajectory", "check_commands",
]

STANDARD_GRAVITY_MPS2 = 9.80665
_KMH = 1.0 / 3.6

#: Roles a vehicle FMU's variables play in the loop (``world.loop.fmu.variables`` keys), with the
#: causality each needs.  Same names as ``railcert.harness.scenario.world_schema.FMU_VARIABLE_ROLES``.
FMU_ROLES: Mapping[str, str] = {
    "brake_command": "input",
    "traction_command": "input",
    "position": "output",
    "velocity": "output",
    "acceleration": "output",
}
#: Roles an FMU must provide; without ``acceleration`` the loop differentiates the velocity.
REQUIRED_ROLES = ("brake_command", "traction_command", "position", "velocity")
#: Variable names of the built-in FMU for each role (and its gradient input).
BUILTIN_VARIABLES: Mapping[str, str] = {role: role for role in FMU_ROLES}



@dataclass(frozen=True)
class TrainParameters:
    """Parameters of the longitudinal model (the built-in FMU's parameters, SI units).

    Attributes
    ----------
    mass_kg, rotating_mass_factor : float
        Mass and rotating-mass supplement ``rho`` (effective mass ``m (1 + rho)``).
    davis_a_n, davis_b_n_per_mps, davis_c_n_per_mps2 : float
        Running resistance ``A + B v + C v^2`` in N with ``v`` in m/s.
    max_traction_force_n, max_traction_power_w : float
        Tractive-effort and power limit (``F <= min(F_0, P / v)``; ``P = 0``: none).
    emergency_deceleration_mps2 : float
        Deceleration of the full (emergency) brake, ``brake_command = 1``.
    emergency_delay_s, emergency_build_up_s : float
        EN 14531-1 ``t_a`` and ``t_ae`` of the emergency brake.
    service_delay_s, service_build_up_s : float
        The same for the service brake (commands below 1).
    brake_release_s : float
        Time to release the brake.
    service_deceleration_mps2 : float
        Full service-brake deceleration: the control module's limit for
        service braking (the FMU itself knows only ``brake_command``).
    comfort_acceleration_mps2 : float
        The control module's acceleration limit.
    max_speed_mps, length_m : float
    internal_step_s : float
        Largest internal integration step of the FMU and the reference.
    source : str
        Where the numbers come from.
    """

    mass_kg: float
    rotating_mass_factor: float
    davis_a_n: float
    davis_b_n_per_mps: float
    davis_c_n_per_mps2: float
    max_traction_force_n: float
    max_traction_power_w: float
    emergency_deceleration_mps2: float
    emergency_delay_s: float
    emergency_build_up_s: float
    service_delay_s: float
    service_build_up_s: float
    brake_release_s: float
    service_deceleration_mps2: float
    comfort_acceleration_mps2: float
    max_speed_mps: float
    length_m: float
    internal_step_s: float = 1e-3
    source: str = "explicit parameters"

    def __post_init__(self):
        positive = ("mass_kg", "emergency_deceleration_mps2", "service_deceleration_mps2",
                    "comfort_acceleration_mps2", "max_speed_mps", "length_m", "internal_step_s")
        for f in fields(self):
            if f.name == "source":
                continue
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise FmuError(f"TrainParameters.{f.name}={value!r}: must be a finite number")
            if f.name in positive and not value > 0:
                raise FmuError(f"TrainParameters.{f.name}={value!r}: must be > 0")
            if value < 0:
                raise FmuError(f"TrainParameters.{f.name}={value!r}: must be >= 0")
        if self.internal_step_s > 1.0:
            raise FmuError(f"TrainParameters.internal_step_s={self.internal_step_s!r}: must be in (0, 1] s")
        if self.service_deceleration_mps2 > self.emergency_deceleration_mps2:
            raise FmuError(f"TrainParameters.service_deceleration_mps2={self.service_deceleration_mps2!r}: must "
                           f"not exceed emergency_deceleration_mps2={self.emergency_deceleration_mps2!r}")

    @property
    def effective_mass_kg(self) -> float:
        """``m (1 + rho)``."""
        return self.mass_kg * (1.0 + self.rotating_mass_factor)

    @property
    def emergency_response_s(self) -> float:
        """EN 14531-1 equivalent response time of the emergency brake, ``t_a + t_ae / 2``."""
        return self.emergency_delay_s + 0.5 * self.emergency_build_up_s

    def max_traction_force_at(self, speed_mps: float) -> float:
        """``min(F_0, P / v)`` (``F_0`` at standstill or without a power limit)."""
        f = self.max_traction_force_n
        if self.max_traction_power_w > 0.0 and speed_mps > 0.0 and self.max_traction_power_w / speed_mps < f:
            f = self.max_traction_power_w / speed_mps
        return f

    def resistance_n(self, speed_mps: float) -> float:
        """Davis resistance ``A + B v + C v^2`` (N)."""
        return self.davis_a_n + self.davis_b_n_per_mps * speed_mps + self.davis_c_n_per_mps2 * speed_mps * speed_mps

    @classmethod
    def regional_dmu(cls, **overrides: Any) -> "TrainParameters":
        """A regional diesel multiple unit (sources in the module docstring); keywords override fields."""
        values = dict(
            mass_kg=190000.0, rotating_mass_factor=0.05, davis_a_n=1596.0, davis_b_n_per_mps=60.876,
            davis_c_n_per_mps2=5.17104, max_traction_force_n=158000.0, max_traction_power_w=900000.0,
            emergency_deceleration_mps2=1.201, emergency_delay_s=3.02, emergency_build_up_s=4.0,
            service_delay_s=2.264, service_build_up_s=4.0, brake_release_s=17.5,
            service_deceleration_mps2=0.5, comfort_acceleration_mps2=0.25, max_speed_mps=160.0 * _KMH,
            length_m=80.0, internal_step_s=1e-3,
            source=("OSRD 'DMU Regional train' (OpenRailAssociation/osrd tests/data/rolling_stocks/realistic/"
                    "dmu-regional-train.json @ c66f341d); brake: ERA SUBSET-026 v4.0.0 A.3.7-A.3.9 "
                    "(brake percentage 150 %, 80 m) split with UIC 540 / EN 15355 position-P times"))
        unknown = set(overrides) - set(values)
        if unknown:
            raise FmuError(f"TrainParameters.regional_dmu: unknown field(s) {sorted(unknown)}; allowed: "
                           f"{', '.join(sorted(values))}")
        values.update(overrides)
        return cls(**values)

    def with_brake(self, brake: Any, *, train_length_m: float | None = None) -> "TrainParameters":
        """These parameters with the emergency brake of a scenario's ``train.brake``.

        Parameters
        ----------
        brake : railcert.harness.scenario.model.BrakeSpec
            Explicit form (``deceleration_mps2``, ``delay_s``, ``build_up_s``)
            replaces ``emergency_*`` directly.  The ETCS conversion model
            (``brake_percentage``) gives a speed-dependent deceleration the FMU
            cannot represent: the smallest deceleration of the bands up to
            :attr:`max_speed_mps` (conservative) is used, with ``t_a = 0`` and
            ``t_ae = 2 t_e`` so that EN 14531-1's ``t_e`` is kept.
        train_length_m : float or None, keyword-only
            For the conversion model (default: :attr:`length_m`).

        Returns
        -------
        TrainParameters
        """
        model = brake_model_for(brake, train_length_m=train_length_m if train_length_m is not None else self.length_m)
        if getattr(brake, "brake_percentage", None) is None:
            changes = dict(emergency_deceleration_mps2=float(brake.deceleration_mps2),
                           emergency_delay_s=float(brake.delay_s), emergency_build_up_s=float(brake.build_up_s))
        else:
            lower = (0.0,) + tuple(model.speed_limits_mps[:-1])
            usable = [a for a, lo in zip(model.deceleration_mps2, lower) if lo < self.max_speed_mps]
            changes = dict(emergency_deceleration_mps2=float(min(usable)), emergency_delay_s=0.0,
                           emergency_build_up_s=2.0 * model.equivalent_response_s)
        service = min(self.service_deceleration_mps2, changes["emergency_deceleration_mps2"])
        return replace(self, service_deceleration_mps2=service, source=f"{self.source}; brake: {model.source}",
                       **changes)

    def fmu_start_values(self, *, initial_position_m: float = 0.0, initial_velocity_mps: float = 0.0) -> dict:
        """Parameter values for the built-in FMU (its variable names)."""
        names = ("mass_kg", "rotating_mass_factor", "davis_a_n", "davis_b_n_per_mps", "davis_c_n_per_mps2",
                 "max_traction_force_n", "max_traction_power_w", "emergency_deceleration_mps2",
                 "emergency_delay_s", "emergency_build_up_s", "service_delay_s", "service_build_up_s",
                 "brake_release_s", "internal_step_s")
        values = {name: float(getattr(self, name)) for name in names}
        values["initial_position_m"] = float(initial_position_m)
        values["initial_velocity_mps"] = float(initial_velocity_mps)
        return values


@dataclass(frozen=True)
class TrainState:
    """The train as the loop sees it after a step.

    Attributes
    ----------
    time_s : float
    position_m : float
        Front of the train along the track (arc length).
    velocity_mps, acceleration_mps2 : float
    brake_level : float or None
        Applied brake force as a fraction of the emergency-brake force (None:
        the FMU does not report it).
    """

    time_s: float
    position_m: float
    velocity_mps: float
    acceleration_mps2: float
    brake_level: float | None = None

    @property
    def speed_kmh(self) -> float:
        return self.velocity_mps * 3.6


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Samples of a run: arrays of shape (N,) (time, position, velocity, acceleration, brake level)."""

    time_s: np.ndarray
    position_m: np.ndarray
    velocity_mps: np.ndarray
    acceleration_mps2: np.ndarray
    brake_level: np.ndarray


def check_commands(**commands: float) -> None:
    """Check a train's inputs (``traction_command``, ``brake_command``): finite, in [0, 1].

    Raises
    ------
    FmuError
        A command outside [0, 1] (names it and its value).
    """
    for name, value in commands.items():
        if not (math.isfinite(value) and 0.0 <= value <= 1.0):
            raise FmuError(f"{name}={value!r}: allowed range [0, 1]")
