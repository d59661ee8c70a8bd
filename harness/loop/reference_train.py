"""The train's dynamics in Python: the oracle the FMU is checked against, and the closed-form stopping distance.

The model and its parameters: :mod:`railcert.harness.loop.dynamics`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .dynamics import STANDARD_GRAVITY_MPS2, TrainParameters, TrainState, Trajectory, check_commands
from .errors import FmuError

__all__ = ["ReferenceTrain", "reference_dynamics", "closed_form_stopping_distance_m"]

_TIME_EPS = 1e-9
_EMERGENCY_LEVEL = 1.0 - 1e-12


# --- the same model in Python (oracle) ----------------------------------------------------------

@dataclass
class _Pending:
    t_active: float
    demand: float
    build_up: float


class ReferenceTrain:
    """Pure-Python integration of the built-in FMU's model, step for step the same algorithm.

    Same interface as :class:`FmuTrain` (:meth:`set_inputs`, :meth:`step`,
    :attr:`state`), so the master can run it and tests can compare the two.

    Parameters
    ----------
    parameters : TrainParameters
    initial_position_m, initial_velocity_mps : float, keyword-only
    start_time_s : float, keyword-only
    brake_command : float, keyword-only
        Brake level already applied at the start.
    """

    def __init__(self, parameters: TrainParameters, *, initial_position_m: float = 0.0,
                 initial_velocity_mps: float = 0.0, start_time_s: float = 0.0, brake_command: float = 0.0):
        if not (math.isfinite(initial_velocity_mps) and initial_velocity_mps >= 0):
            raise FmuError(f"initial_velocity_mps={initial_velocity_mps!r}: must be finite and >= 0")
        self.p = parameters
        self.time_s = float(start_time_s)
        self.position = float(initial_position_m)
        self.velocity = float(initial_velocity_mps)
        self.traction_command = 0.0
        self.brake_command = float(brake_command)
        self.gradient = 0.0
        self.brake_level = float(brake_command)
        self.ramp_rate = 0.0
        self.ramp_end = self.time_s
        self.ramp_target = float(brake_command)
        self.last_brake_command = float(brake_command)
        self.pending: list[_Pending] = []
        self.acceleration = 0.0
        self._advance(self.time_s)
        self._state = self._make_state()

    # physics (same expressions, same order as train_model.c)
    def _m_eff(self) -> float:
        return self.p.mass_kg * (1.0 + self.p.rotating_mass_factor)

    def _traction(self, v: float) -> float:
        fmax = self.p.max_traction_force_n
        if self.p.max_traction_power_w > 0.0 and v > 0.0 and self.p.max_traction_power_w / v < fmax:
            fmax = self.p.max_traction_power_w / v
        return self.traction_command * fmax

    def _brake_force(self, level: float) -> float:
        return level * self.p.emergency_deceleration_mps2 * self._m_eff()

    def _resistance(self, v: float) -> float:
        return self.p.davis_a_n + self.p.davis_b_n_per_mps * v + self.p.davis_c_n_per_mps2 * v * v

    def _gradient_force(self) -> float:
        return self.p.mass_kg * STANDARD_GRAVITY_MPS2 * self.gradient

    def _moving(self, v: float, level: float) -> float:
        force = self._traction(v) - self._brake_force(level) - self._resistance(v) - self._gradient_force()
        return force / self._m_eff()

    def _standstill(self, level: float) -> float:
        driving = self._traction(0.0) - self._gradient_force()
        holding = self._brake_force(level) + self.p.davis_a_n
        if driving > holding:
            return (driving - holding) / self._m_eff()
        return 0.0

    @staticmethod
    def _stop_time(v0: float, a0: float, a1: float, h: float) -> float:
        c = (a1 - a0) / (2.0 * h)
        best = h
        if v0 <= 0.0:
            return 0.0
        if c == 0.0:
            if a0 < 0.0:
                tau = -v0 / a0
                return tau if tau < h else h
            return h
        disc = a0 * a0 - 4.0 * c * v0
        if disc < 0.0:
            disc = 0.0
        sq = math.sqrt(disc)
        q = -0.5 * (a0 + (sq if a0 >= 0.0 else -sq))
        roots = (q / c, v0 / q if q != 0.0 else -1.0)
        for r in roots:
            if 0.0 < r <= h * (1.0 + 1e-12) and r < best:
                best = r
        return best if best < h else h

    def _substep(self, h: float, b0: float, b1: float) -> None:
        v0, x0 = self.velocity, self.position
        if v0 <= 0.0:
            v0 = 0.0
            a0 = self._standstill(b0)
            if a0 <= 0.0:
                self.velocity = 0.0
                return
        else:
            a0 = self._moving(v0, b0)
        vp = v0 + h * a0
        a1 = self._moving(vp if vp > 0.0 else 0.0, b1)
        v1 = v0 + 0.5 * h * (a0 + a1)
        x1 = x0 + h * v0 + h * h * (a0 / 3.0 + a1 / 6.0)
        if v1 < 0.0:
            tau = self._stop_time(v0, a0, a1, h)
            x1 = x0 + v0 * tau + 0.5 * a0 * tau * tau + (a1 - a0) * tau * tau * tau / (6.0 * h)
            v1 = 0.0
        self.position, self.velocity = x1, v1

    def _set_brake_command(self, command: float) -> None:
        self.brake_command = command
        if command == self.last_brake_command:
            return
        self.last_brake_command = command
        if command >= _EMERGENCY_LEVEL:
            delay, build_up = self.p.emergency_delay_s, self.p.emergency_build_up_s
        else:
            delay, build_up = self.p.service_delay_s, self.p.service_build_up_s
        t_active = self.time_s + delay
        while self.pending and self.pending[-1].t_active >= t_active - _TIME_EPS:
            self.pending.pop()
        self.pending.append(_Pending(t_active, command, build_up))

    def _finish_ramp_if_due(self) -> None:
        if self.ramp_rate != 0.0 and self.time_s >= self.ramp_end - _TIME_EPS:
            self.brake_level = self.ramp_target
            self.ramp_rate = 0.0

    def _activate_due(self) -> None:
        self._finish_ramp_if_due()
        while self.pending and self.pending[0].t_active <= self.time_s + _TIME_EPS:
            e = self.pending.pop(0)
            duration = e.build_up if e.demand > self.brake_level else self.p.brake_release_s
            if duration <= 0.0 or e.demand == self.brake_level:
                self.brake_level = e.demand
                self.ramp_rate = 0.0
                self.ramp_target = e.demand
            else:
                self.ramp_rate = (e.demand - self.brake_level) / duration
                self.ramp_end = self.time_s + duration
                self.ramp_target = e.demand

    def _current_acceleration(self) -> float:
        if self.velocity > 0.0:
            return self._moving(self.velocity, self.brake_level)
        return self._standstill(self.brake_level)

    def _advance(self, t_end: float) -> None:
        while self.time_s < t_end - _TIME_EPS:
            nxt = t_end
            to_event = True
            self._activate_due()
            if self.ramp_rate != 0.0 and self.ramp_end < nxt:
                nxt = self.ramp_end
            if self.pending and self.pending[0].t_active < nxt:
                nxt = self.pending[0].t_active
            h = nxt - self.time_s
            if h > self.p.internal_step_s:
                h = self.p.internal_step_s
                to_event = False
            b0 = self.brake_level
            b1 = b0 + self.ramp_rate * h if self.ramp_rate != 0.0 else b0
            if h > 0.0:
                self._substep(h, b0, b1)
            self.time_s = nxt if to_event else self.time_s + h
            self.brake_level = b1
            self._finish_ramp_if_due()
        self.time_s = t_end
        self._activate_due()
        self.acceleration = self._current_acceleration()

    def _make_state(self) -> TrainState:
        return TrainState(self.time_s, self.position, self.velocity, self.acceleration, self.brake_level)

    @property
    def state(self) -> TrainState:
        return self._state

    def set_inputs(self, *, traction_command: float, brake_command: float, gradient: float = 0.0) -> None:
        """Inputs for the next step (as :meth:`FmuTrain.set_inputs`)."""
        check_commands(traction_command=traction_command, brake_command=brake_command)
        if not (math.isfinite(gradient) and -0.1 <= gradient <= 0.1):
            raise FmuError(f"gradient={gradient!r}: allowed range [-0.1, 0.1] (rise over run)")
        self.traction_command = float(traction_command)
        self.gradient = float(gradient)
        self._set_brake_command(float(brake_command))

    def step(self, dt: float) -> TrainState:
        """Advance by ``dt`` seconds."""
        if not (math.isfinite(dt) and dt > 0):
            raise FmuError(f"dt={dt!r}: must be a finite step > 0 in seconds")
        self._advance(self.time_s + dt)
        self._state = self._make_state()
        return self._state

    def close(self) -> None:
        """Nothing to release (same interface as :class:`FmuTrain`)."""


def _as_schedule(value, name: str) -> Callable[[float], float]:
    if callable(value):
        return value
    if isinstance(value, (int, float)):
        constant = float(value)
        return lambda _t: constant
    raise FmuError(f"{name}={value!r}: give a number or a function of time")


def reference_dynamics(parameters: TrainParameters, *, step_s: float, duration_s: float,
                       traction_command: float | Callable[[float], float] = 0.0,
                       brake_command: float | Callable[[float], float] = 0.0,
                       gradient: float | Callable[[float], float] = 0.0, initial_position_m: float = 0.0,
                       initial_velocity_mps: float = 0.0, train: ReferenceTrain | None = None) -> Trajectory:
    """Integrate the model with given input schedules (the test oracle for the FMU).

    Parameters
    ----------
    parameters : TrainParameters
    step_s, duration_s : float, keyword-only
        Communication step and length of the run; ``round(duration_s / step_s)`` steps.
    traction_command, brake_command, gradient : float or callable, keyword-only
        Constant, or ``f(time_s)`` evaluated at the start of each step (held over the step).
    initial_position_m, initial_velocity_mps : float, keyword-only
    train : FmuTrain or ReferenceTrain or None, keyword-only
        Run this train instead of a new :class:`ReferenceTrain` (to drive the
        FMU with exactly the same schedules).

    Returns
    -------
    Trajectory
        ``N + 1`` samples including the initial state.
    """
    if not (math.isfinite(step_s) and step_s > 0 and math.isfinite(duration_s) and duration_s >= 0):
        raise FmuError(f"step_s={step_s!r}, duration_s={duration_s!r}: need step_s > 0 and duration_s >= 0")
    traction = _as_schedule(traction_command, "traction_command")
    brake = _as_schedule(brake_command, "brake_command")
    grade = _as_schedule(gradient, "gradient")
    if train is None:
        train = ReferenceTrain(parameters, initial_position_m=initial_position_m,
                               initial_velocity_mps=initial_velocity_mps)
    steps = int(round(duration_s / step_s))
    rows = [train.state]
    t0 = train.state.time_s
    for k in range(steps):
        t = t0 + k * step_s
        train.set_inputs(traction_command=traction(t), brake_command=brake(t), gradient=grade(t))
        rows.append(train.step(step_s))
    level = [r.brake_level if r.brake_level is not None else np.nan for r in rows]
    return Trajectory(np.array([r.time_s for r in rows]), np.array([r.position_m for r in rows]),
                      np.array([r.velocity_mps for r in rows]), np.array([r.acceleration_mps2 for r in rows]),
                      np.array(level, dtype=np.float64))


def closed_form_stopping_distance_m(speed_mps: float, *, deceleration_mps2: float, delay_s: float,
                                    build_up_s: float, reaction_time_s: float = 0.0) -> float:
    """Exact stopping distance of the model (level track, no resistance): reaction, delay, ramp, full brake.

    Parameters
    ----------
    speed_mps : float
        Speed when the reaction starts.
    deceleration_mps2, delay_s, build_up_s : float, keyword-only
        ``a``, ``t_a``, ``t_ae``.
    reaction_time_s : float, keyword-only
        ``t_r``: time before the brake command.

    Returns
    -------
    float
        ``v (t_r + t_a) + v t_ae - a t_ae^2 / 6 + (v - a t_ae / 2)^2 / (2 a)`` if the
        train is still moving after the ramp, else ``v (t_r + t_a) + v tau - a tau^3 / (6 t_ae)``
        with ``tau = sqrt(2 v t_ae / a)``.
    """
    v, a, t_a, t_ae, t_r = map(float, (speed_mps, deceleration_mps2, delay_s, build_up_s, reaction_time_s))
    if not (v >= 0 and a > 0 and t_a >= 0 and t_ae >= 0 and t_r >= 0):
        raise FmuError(f"closed_form_stopping_distance_m: need speed >= 0, deceleration > 0 and times >= 0, got "
                       f"v={v!r}, a={a!r}, t_a={t_a!r}, t_ae={t_ae!r}, t_r={t_r!r}")
    coast = v * (t_r + t_a)
    if t_ae == 0.0:
        return coast + v * v / (2.0 * a)
    if v > 0.5 * a * t_ae:
        return coast + v * t_ae - a * t_ae * t_ae / 6.0 + (v - 0.5 * a * t_ae) ** 2 / (2.0 * a)
    tau = math.sqrt(2.0 * v * t_ae / a)
    return coast + v * tau - a * tau ** 3 / (6.0 * t_ae)
