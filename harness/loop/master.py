"""Fixed-step co-simulation master: sensor -> detector latency -> policy -> CANopen -> control module -> FMU.

One step of ``step_s`` at ``t = t0 + k step_s`` (integer ``k``, no accumulated
time) runs, in this order:

1. the control module's heartbeat and TPDOs due at ``t`` (state of the last step; at ``t0`` the train's
   initial state, measured before the module boots);
   the bus settles, so the autonomy's view of the module is that of ``t``;
2. if a sensor frame is due at step ``k``: ``sense(t, train_state)`` at the
   train's true state; its detections become available at the first step
   at or after ``t + detector_latency_s``;
3. the policy, with the detections available now, decides; the autonomy
   sends its RPDO1 (on change and cyclically) and heartbeat over CANopen;
4. the bus settles (every frame of this process handled, see
   :meth:`~railcert.harness.loop.canbus.LoopBus.settle`);
5. the control module turns the accepted commands into traction and brake
   demands; they are the FMU's inputs for the step;
6. the FMU steps to ``t + step_s``; a crossing of the obstacle position is a
   collision (speed at impact interpolated in the step as for constant
   acceleration: ``v^2`` linear in position).

Sensor frames are on the step grid: frame ``n`` at step
``round((sensor_phase_s + n / sensor_rate_hz) / step_s)``.  The run ends at
``duration_s``, at a collision, or (``stop_at_standstill``) when the train
comes to a stop.

Everything is simulation time; :class:`~railcert.harness.loop.canbus.LoopBus` stamps
frames with it and delivers them in this thread when it settles (no canopen
or python-can thread, no wall-clock timer).  Results: :class:`LoopResult`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from .autonomy import Autonomy
from .canbus import BusConfig, CanStatistics, LoopBus
from .control_module import AppliedCommand, ControlLimits, ControlModule
from .dynamics import TrainParameters, TrainState
from .fmu_train import FmuTrain, builtin_fmu
from .errors import LoopError, PolicyError
from .policy import Decision, DetectionEvent, PolicyContext, PolicyInput, RangeDetection
from .reference_train import ReferenceTrain

__all__ = ["LoopSeries", "DecisionRecord", "DecisionLog", "LoopResult", "LoopSetup", "build_loop", "run_loop"]

_STOP_MPS = 1e-9


@dataclass(frozen=True, eq=False)
class LoopSeries:
    """Time series of a run, one row per step start (arrays of shape (N,)).

    Attributes
    ----------
    time_s, position_m, velocity_mps, acceleration_mps2 : ndarray
        The train at the start of each step (and one final row at the end).
    target_speed_mps : ndarray
        Target in force at the control module.
    traction_command, brake_command : ndarray
        What the control module applied for the step (FMU inputs).
    emergency, horn : ndarray of bool
    brake_level : ndarray
        Applied brake level the FMU reports (NaN if it does not).
    """

    time_s: np.ndarray
    position_m: np.ndarray
    velocity_mps: np.ndarray
    acceleration_mps2: np.ndarray
    target_speed_mps: np.ndarray
    traction_command: np.ndarray
    brake_command: np.ndarray
    emergency: np.ndarray
    horn: np.ndarray
    brake_level: np.ndarray

    def as_dict(self) -> dict:
        """Column name -> array (for recording)."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


@dataclass(frozen=True)
class DecisionRecord:
    """A change of the policy's decision."""

    time_s: float
    decision: Decision
    false_alarm: bool


@dataclass(frozen=True, eq=False)
class LoopResult:
    """Outcome of one closed-loop case.

    Attributes
    ----------
    outcome : str
        ``"stopped"`` (at standstill, no collision), ``"collision"``, or
        ``"running"`` (neither when the run ended).
    stopped : bool
    stop_margin_m : float or None
        Obstacle position minus the train front at standstill; None after a
        collision or without an obstacle.
    impact_speed_kmh : float or None
        Speed when the front reached the obstacle; None without a collision.
    collision_time_s, standstill_time_s : float or None
    first_detection_s : float or None
        Capture time of the first frame with a detection in the clearance.
    detection_to_standstill_s : float or None
        ``standstill_time_s - first_detection_s``.
    emergency_brakes : int
        Emergency-brake applications at the control module.
    unnecessary_stops : int
        Stop decisions (emergency brake or target 0) not explained by the
        case's obstacle (none, or farther than ``match_tolerance_m`` from it).
    watchdog_trips : int
    can : CanStatistics
    rejections : tuple of Rejection
    decisions : tuple of DecisionRecord
    series : LoopSeries
    can_frames : tuple of CanFrame
        Every frame of the run with its simulation time.
    step_s, end_time_s : float
    """

    outcome: str
    stopped: bool
    stop_margin_m: float | None
    impact_speed_kmh: float | None
    collision_time_s: float | None
    standstill_time_s: float | None
    first_detection_s: float | None
    detection_to_standstill_s: float | None
    emergency_brakes: int
    unnecessary_stops: int
    watchdog_trips: int
    can: CanStatistics
    rejections: tuple
    decisions: tuple
    series: LoopSeries
    can_frames: tuple
    step_s: float
    end_time_s: float

    def row(self) -> dict:
        """The result columns of issue 8 and the counters, for a results table."""
        return {"stopped": self.stopped, "stop_margin_m": self.stop_margin_m,
                "impact_speed_kmh": self.impact_speed_kmh, "outcome": self.outcome,
                "first_detection_s": self.first_detection_s,
                "detection_to_standstill_s": self.detection_to_standstill_s,
                "emergency_brakes": self.emergency_brakes, "unnecessary_stops": self.unnecessary_stops,
                "can_frames": self.can.frames, "can_abort_codes": dict(self.can.abort_codes)}


@dataclass(eq=False)
class LoopSetup:
    """The parts of a closed loop wired to one bus (see :func:`build_loop`); close it when done."""

    bus: LoopBus
    train_fmu: object
    control_module: ControlModule
    autonomy: Autonomy

    def close(self) -> None:
        try:
            self.train_fmu.close()
        finally:
            self.bus.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def build_loop(train: TrainParameters, limits: ControlLimits, *, initial_speed_mps: float,
               initial_position_m: float = 0.0, bus: BusConfig | None = None, fmu_path: Path | str | None = None,
               fmu_variables: Mapping[str, str] | None = None, fmu_start_values: Mapping[str, float] | None = None,
               use_reference_dynamics: bool = False, heartbeat_consumer_ms: int = 250,
               autonomy_options: Mapping | None = None, fmu_cache_dir: Path | str | None = None) -> LoopSetup:
    """Wire the built-in (or a user's) FMU, the control module and the autonomy to a new bus.

    Parameters
    ----------
    train : TrainParameters
    limits : ControlLimits
    initial_speed_mps, initial_position_m : float, keyword-only
    bus : BusConfig or None, keyword-only
        Default: a fresh virtual bus.
    fmu_path : path or None, keyword-only
        A user's vehicle FMU; None builds and uses the built-in one (with
        ``train`` as its parameters).
    fmu_variables : mapping or None, keyword-only
        Role -> variable name for a user's FMU.
    fmu_start_values : mapping or None, keyword-only
        Parameters for a user's FMU (by variable name).
    use_reference_dynamics : bool, keyword-only
        Run :class:`~railcert.harness.loop.reference_train.ReferenceTrain` instead of an FMU (tests, no compiler).
    heartbeat_consumer_ms : int, keyword-only
    autonomy_options : mapping or None, keyword-only
        Keywords for :class:`~railcert.harness.loop.autonomy.Autonomy`.
    fmu_cache_dir : path or None, keyword-only
        railcert's cache directory for the built-in FMU (default:
        ``$RAILCERT_CACHE_DIR``, else the XDG user cache; see
        :func:`~railcert.harness.loop.fmu_build.cache_root`).

    Returns
    -------
    LoopSetup
    """
    link = LoopBus(bus)
    try:
        if use_reference_dynamics:
            train_model = ReferenceTrain(train, initial_position_m=initial_position_m,
                                         initial_velocity_mps=initial_speed_mps)
        elif fmu_path is None:
            train_model = FmuTrain(builtin_fmu(cache_dir=fmu_cache_dir), start_values=train.fmu_start_values(
                initial_position_m=initial_position_m, initial_velocity_mps=initial_speed_mps))
        else:
            train_model = FmuTrain(fmu_path, variables=fmu_variables, start_values=fmu_start_values)
        cm_net = link.network("control_module")
        au_net = link.network("autonomy")
        module = ControlModule(train, limits, heartbeat_consumer_ms=heartbeat_consumer_ms)
        module.attach(cm_net)
        autonomy = Autonomy(au_net, **dict(autonomy_options or {}))
    except Exception:
        link.close()
        raise
    return LoopSetup(link, train_model, module, autonomy)


def _detections(value, time_s: float) -> list[RangeDetection]:
    if value is None:
        return []
    try:
        items = list(value)
    except TypeError:
        raise PolicyError(f"sense(t={time_s!r}) returned {value!r}: expected a list of RangeDetection") from None
    for item in items:
        if not isinstance(item, RangeDetection):
            raise PolicyError(f"sense(t={time_s!r}) returned {item!r}: expected RangeDetection items")
    return items


def run_loop(*, train_fmu: FmuTrain | ReferenceTrain, control_module: ControlModule, autonomy: Autonomy, policy: Callable,
             sense: Callable[[float, TrainState], Sequence[RangeDetection]], duration_s: float,
             detector_latency_s: float, step_s: float = 0.01, obstacle_s_m: float | None = None,
             sensor_rate_hz: float = 10.0, sensor_phase_s: float = 0.0,
             gradient: float | Callable[[float], float] = 0.0,
             stop_at_standstill: bool = True, match_tolerance_m: float = 5.0, bus: LoopBus | None = None,
             context: PolicyContext | None = None, record: bool = True) -> LoopResult:
    """Run one closed-loop case (order of a step: module docstring).

    Parameters
    ----------
    train_fmu : FmuTrain or ReferenceTrain
        At its initial state (its ``time_s`` is the start time).
    control_module : ControlModule
        Attached to the bus (booted here if it is not yet).
    autonomy : Autonomy
        Started up here (NMT) if it is not yet.
    policy : callable
        ``f(PolicyInput) -> Decision`` (:func:`~railcert.harness.loop.policy.load_policy`).
    sense : callable
        ``sense(time_s, train_state) -> list of RangeDetection``, called at each sensor frame.
    duration_s : float, keyword-only
        Simulated time limit.
    detector_latency_s : float, keyword-only
        From a frame's capture to its detections reaching the policy (>= 0).
    step_s : float, keyword-only
        Communication step of the FMU and the bus.
    obstacle_s_m : float or None, keyword-only
        True position of the obstacle (collision check, margin, false alarms).
    sensor_rate_hz, sensor_phase_s : float, keyword-only
        Frame rate and time of the first frame.
    gradient : float or callable, keyword-only
        Rise over run, or ``f(position_m)``; fed to the FMU's gradient input.
    stop_at_standstill : bool, keyword-only
        End the run when the train comes to a stop.
    match_tolerance_m : float, keyword-only
        A stop decision for an obstacle estimate farther than this from
        ``obstacle_s_m`` counts as unnecessary.
    bus : LoopBus or None, keyword-only
        Default: the control module's network's bus.
    context : PolicyContext or None, keyword-only
        Passed in :class:`~railcert.harness.loop.policy.PolicyInput` (default: the policy's ``context`` attribute).
    record : bool, keyword-only
        Keep the time series and the frame log in the result.

    Returns
    -------
    LoopResult
    """
    _check_numbers(step_s=step_s, sensor_rate_hz=sensor_rate_hz, duration_s=duration_s,
                   detector_latency_s=detector_latency_s, sensor_phase_s=sensor_phase_s,
                   match_tolerance_m=match_tolerance_m)
    t0 = float(train_fmu.state.time_s)
    link, frames_start = _start_up(bus, control_module, autonomy, train_fmu.state)
    context = context if context is not None else getattr(policy, "context", None)
    grade = gradient if callable(gradient) else (lambda _s, g=float(gradient): g)
    n_steps, latency_steps, frame_steps = _step_grid(duration_s, detector_latency_s, sensor_phase_s=sensor_phase_s,
                                                     sensor_rate_hz=sensor_rate_hz, step_s=step_s)
    rows = []
    pending: dict[int, list[DetectionEvent]] = {}
    log = DecisionLog(obstacle_s_m=obstacle_s_m, match_tolerance_m=match_tolerance_m)
    first_detection = collision = standstill_time = None
    state = train_fmu.state
    moved = state.velocity_mps > _STOP_MPS
    end_time = t0
    for k in range(n_steps):
        t = t0 + k * step_s
        link.time_s = t
        control_module.tick(t)
        # the policy reads the TPDOs just sent: deliver them now, not whenever a thread would
        link.settle()
        if k in frame_steps:
            events = [DetectionEvent(detection, t, state.position_m, t0 + (k + latency_steps) * step_s)
                      for detection in _detections(sense(t, state), t)]
            pending.setdefault(k + latency_steps, []).extend(events)
            if first_detection is None and any(event.detection.in_clearance for event in events):
                first_detection = t
        decision = _decide(policy, autonomy, state, t, tuple(pending.pop(k, ())), context)
        log.note(t, decision)
        applied = _actuate(decision, autonomy, link, control_module, train_fmu, state, t, step_s, gradient=grade)
        if record:
            rows.append((t, state, applied))
        new = train_fmu.step(step_s)
        end_time = t0 + (k + 1) * step_s
        collision = _collision(state, new, obstacle_s_m, t, step_s)
        came_to_rest = moved and state.velocity_mps > _STOP_MPS >= new.velocity_mps
        moved = moved or new.velocity_mps > _STOP_MPS
        state = new
        if collision is not None:
            break
        if came_to_rest:
            standstill_time = end_time
            if stop_at_standstill:
                break
    return _result(link, control_module, log, state=state, rows=rows, record=record,
                   frames_start=frames_start, t0=t0, end_time=end_time, step_s=step_s, moved=moved,
                   collision=collision, standstill_time=standstill_time, first_detection=first_detection,
                   obstacle_s_m=obstacle_s_m)


def _decide(policy: Callable, autonomy: Autonomy, state: TrainState, t: float,
            new_events: tuple[DetectionEvent, ...], context: object) -> Decision:
    """The policy's decision at ``t``, on the speed the autonomy reports (the train's own before the first TPDO)."""
    reported = autonomy.reported.velocity_mps
    speed = reported if reported is not None else state.velocity_mps
    decision = policy(PolicyInput(t, state.position_m, speed, new_events, context))
    if not isinstance(decision, Decision):
        raise PolicyError(f"policy returned {decision!r} at t={t!r}: expected a Decision")
    return decision


def _check_numbers(**values: float) -> None:
    """``step_s`` and ``sensor_rate_hz`` finite and > 0, the other values finite and >= 0 (LoopError)."""
    for name, value in values.items():
        positive = name in ("step_s", "sensor_rate_hz")
        if not (isinstance(value, (int, float)) and math.isfinite(value) and (value > 0 if positive else value >= 0)):
            raise LoopError(f"{name}={value!r}: must be a finite number {'>' if positive else '>='} 0")


def _start_up(bus: LoopBus | None, control_module: ControlModule, autonomy: Autonomy,
              state: TrainState) -> tuple[LoopBus, int]:
    """The loop's bus, with the control module booted (measuring ``state``) and the autonomy started up (NMT) at
    ``state.time_s`` if not yet, and the length of its frame log then (the loop's own frames follow)."""
    t0 = float(state.time_s)
    link = bus if bus is not None else getattr(control_module.network, "link", None)
    if not isinstance(link, LoopBus):
        raise LoopError("run_loop: the control module is not attached to a LoopBus network; pass bus=")
    link.time_s = t0
    control_module.now_s = t0
    if not autonomy.booted:
        # the first TPDO goes out before the first step: it must carry the train, not a standstill
        control_module.measure(velocity_mps=state.velocity_mps, acceleration_mps2=state.acceleration_mps2)
        control_module.boot()
        link.settle()
    if not autonomy.started:
        autonomy.start_up(time_s=t0)
        link.settle()
    return link, len(link.frames)


def _actuate(decision: Decision, autonomy: Autonomy, link: LoopBus, control_module: ControlModule, train_fmu: object,
             state: TrainState, t: float, step_s: float, *, gradient: Callable[[float], float]) -> AppliedCommand:
    """Send the decision over CANopen, let the control module apply it and set the FMU's inputs for the step."""
    autonomy.command(target_speed_mps=decision.target_speed_mps, horn=decision.horn,
                     emergency_brake=decision.emergency_brake)
    autonomy.tick(t)
    link.settle()
    applied = control_module.step(t, step_s, velocity_mps=state.velocity_mps, acceleration_mps2=state.acceleration_mps2)
    train_fmu.set_inputs(traction_command=applied.traction_command, brake_command=applied.brake_command,
                         gradient=float(gradient(state.position_m)))
    return applied


def _step_grid(duration_s: float, detector_latency_s: float, *, sensor_phase_s: float, sensor_rate_hz: float,
               step_s: float) -> tuple[int, int, set[int]]:
    """Steps of the run, steps of the detector's latency, and the steps with a sensor frame (module docstring)."""
    n_steps = int(math.floor(duration_s / step_s + 1e-9))
    latency_steps = int(math.ceil(detector_latency_s / step_s - 1e-9))
    frame_steps = set()
    n = 0
    while True:
        k = int(round((sensor_phase_s + n / sensor_rate_hz) / step_s))
        if k > n_steps:
            return n_steps, latency_steps, frame_steps
        frame_steps.add(k)
        n += 1


class DecisionLog:
    """The policy's decisions as they change, and the stop decisions the case's obstacle does not explain.

    A stop decision (emergency brake or target 0) that starts a stop is a false alarm when the case has
    no obstacle, the decision names none, or it is farther than ``match_tolerance_m`` from it.
    """

    def __init__(self, *, obstacle_s_m: float | None, match_tolerance_m: float):
        self.obstacle_s_m, self.match_tolerance_m = obstacle_s_m, match_tolerance_m
        self.decisions: list[DecisionRecord] = []
        self.last: Decision | None = None
        self.stopping = False
        self.unnecessary = 0

    def note(self, t: float, decision: Decision) -> None:
        """Record ``decision``, taken at ``t`` (s), if it differs from the previous one."""
        if decision == self.last:
            return
        wants_stop = decision.emergency_brake or decision.target_speed_mps == 0.0
        false_alarm = False
        if wants_stop and not self.stopping:
            est, obstacle = decision.obstacle_s_m, self.obstacle_s_m
            false_alarm = (obstacle is None or est is None or abs(est - obstacle) > self.match_tolerance_m)
            self.unnecessary += int(false_alarm)
        self.stopping = wants_stop
        self.decisions.append(DecisionRecord(t, decision, false_alarm))
        self.last = decision


def _collision(state: TrainState, new: TrainState, obstacle_s_m: float | None, t: float,
               step_s: float) -> tuple[float, float] | None:
    """``(impact_kmh, collision_time_s)`` when the front crosses the obstacle in the step, else None.

    The speed at impact is interpolated as for constant acceleration (``v^2`` linear in position).
    """
    if obstacle_s_m is None or not state.position_m < obstacle_s_m <= new.position_m:
        return None
    dx = new.position_m - state.position_m
    frac = (obstacle_s_m - state.position_m) / dx if dx > 0 else 1.0
    v2 = state.velocity_mps ** 2 + (new.velocity_mps ** 2 - state.velocity_mps ** 2) * frac
    return math.sqrt(max(v2, 0.0)) * 3.6, t + frac * step_s


def _result(link: LoopBus, control_module: ControlModule, log: DecisionLog, *, state: TrainState, rows: list,
            record: bool, frames_start: int, t0: float, end_time: float, step_s: float, moved: bool,
            collision: tuple[float, float] | None, standstill_time: float | None, first_detection: float | None,
            obstacle_s_m: float | None) -> LoopResult:
    """The :class:`LoopResult` of a finished run: the end state recorded, the bus settled at ``end_time``."""
    if record:
        rows.append((end_time, state, control_module.applied))
    link.time_s = end_time
    link.settle()
    impact_kmh, collision_time = collision if collision is not None else (None, None)
    at_rest = state.velocity_mps <= _STOP_MPS
    if collision is not None:
        outcome, stopped = "collision", False
    elif at_rest and (standstill_time is not None or not moved):
        outcome, stopped = "stopped", True
    else:
        outcome, stopped = "running", False
    margin = None
    if stopped and obstacle_s_m is not None:
        margin = obstacle_s_m - state.position_m
    to_standstill = (standstill_time - first_detection
                     if standstill_time is not None and first_detection is not None else None)
    frames = tuple(link.frames[frames_start:])
    stats = CanStatistics.from_frames(frames, duration_s=end_time - t0, bitrate=link.config.bitrate)
    return LoopResult(outcome, stopped, margin, impact_kmh, collision_time, standstill_time, first_detection,
                      to_standstill, control_module.emergency_brake_applications, log.unnecessary,
                      control_module.watchdog_trips, stats, tuple(control_module.rejections), tuple(log.decisions),
                      _series(rows if record else []), frames if record else (), float(step_s), float(end_time))


def _series(rows) -> LoopSeries:
    def col(f, dtype=np.float64):
        return np.array([f(r) for r in rows], dtype=dtype)

    return LoopSeries(
        time_s=col(lambda r: r[0]), position_m=col(lambda r: r[1].position_m),
        velocity_mps=col(lambda r: r[1].velocity_mps), acceleration_mps2=col(lambda r: r[1].acceleration_mps2),
        target_speed_mps=col(lambda r: r[2].target_speed_mps), traction_command=col(lambda r: r[2].traction_command),
        brake_command=col(lambda r: r[2].brake_command), emergency=col(lambda r: r[2].emergency, bool),
        horn=col(lambda r: r[2].horn, bool),
        brake_level=col(lambda r: np.nan if r[1].brake_level is None else r[1].brake_level))
