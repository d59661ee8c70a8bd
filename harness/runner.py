"""Running one case end to end: world, sensors at their rates, detector, scoring.

The train runs along the track from ``start_s_m`` at its speed; every LiDAR
fires at its own rate and the detector runs when a frame completes, on the
newest frame of every sensor.  A case lasts ``world.duration_s`` or, by
default, until the train's P_zero reaches the nearest obstacle in the
clearance, or passes the farthest scenario object when there is none
(at most :data:`MAX_DEFAULT_DURATION_S`; :data:`STANDSTILL_DURATION_S` for a
train that does not move).

:func:`run_case` resolves the case once (:class:`~railcert.harness.expand.ResolvedCase`),
sets it up (:func:`_set_up`: preflight, world, engine, track knowledge,
detector) and hands it to one of two drivers over the same steps: the open
loop (:class:`_OpenLoop`, a schedule of :class:`Event` s processed in time
order) or the closed loop (:func:`_run_closed_loop`,
:func:`railcert.harness.loop.case.run_loop_case`).

Everything here is a function of the case: the same case gives the same
result row, whatever process, worker count or order runs it.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import time
import traceback
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from railcert.detectors.api import Detection, DetectorInput, TrackKnowledge, load_detector
from railcert.detectors.clearance import lateral_limits_m
from railcert.detectors.track import TrackDetectorError, load_track_detector
from railcert.harness import outcomes
from railcert.harness.errors import RailcertError
from railcert.harness.evaluate import (CaseScore, ObjectTruth, checked_detections, failure_causes, object_truth,
                                       record_truth, requirement_verdicts, score_step)
from railcert.harness.expand import Case, ResolvedCase, ballast_rng, resolve_case
# the result columns are declared, with types and units, in the schema module; these names are the public spelling
from railcert.harness.results_schema import CONDITION_COLUMNS, LOOP_COLUMNS, TRACK_COLUMNS
from railcert.harness.scan import scan_case_batch
from railcert.harness.scenario import ScenarioSpec
from railcert.harness.scenario.model import DEFAULT_MIN_VISIBLE_POINTS
from railcert.harness.scenario.mounts import ERROR_KEYS as MOUNT_ERROR_KEYS, mount_error
from railcert.harness.track_eval import ERROR_DISTANCES_M, TrackDetectionRun
from railcert.harness.world.world import build_world
from railcert.sensors.engines import make_engine
from railcert.sensors.failures import FailurePlan
from railcert.sensors.rig import LIDAR_MODELS, lidar_spec_for

__all__ = ["MAX_DEFAULT_DURATION_S", "STANDSTILL_DURATION_S", "NO_OBJECT_DISTANCE_M", "CaseRun", "case_duration_s",
           "duration_to_target_s", "run_case",
           "preflight", "result_row", "CONDITION_COLUMNS", "TRACK_COLUMNS", "LOOP_COLUMNS", "EventKind", "Event",
           "schedule", "birdseye_artefact"]

#: Longest default case (a slow train far from its objects).
MAX_DEFAULT_DURATION_S = 120.0
#: Default duration for a train that does not move.
STANDSTILL_DURATION_S = 1.0
#: How far the train runs in a case without scenario objects, m.
NO_OBJECT_DISTANCE_M = 100.0


class CaseSetupError(RailcertError):
    """The campaign asks for something this release cannot run (said before any case starts)."""


def preflight(world_spec) -> None:
    """Refuse, with a clear message, what cannot be simulated truthfully."""
    track_camera = world_spec.track_detection.camera if world_spec.track_detection is not None else None
    unsimulated = [f"{s.name} ({s.model})" for s in world_spec.sensors
                   if s.model not in LIDAR_MODELS and s.name != track_camera]
    if unsimulated:
        raise CaseSetupError(f"sensors {', '.join(unsimulated)}: campaigns in this release detect obstacles with "
                             f"LiDARs ({', '.join(LIDAR_MODELS)}) and the track with the camera named by "
                             "world.track_detection; depth cameras can be scanned with railcert scan, cameras "
                             "rendered with railcert render")
    if not world_spec.sensors:
        raise CaseSetupError("world.sensors is empty: a campaign needs at least one sensor")
    if not any(s.model in LIDAR_MODELS for s in world_spec.sensors):
        raise CaseSetupError("world.sensors has no LiDAR: the obstacle detectors of a campaign need one "
                             f"({', '.join(LIDAR_MODELS)})")
    if world_spec.track_detection is not None:
        try:
            load_track_detector(world_spec.track_detection.detector)
        except TrackDetectorError as error:
            raise CaseSetupError(f"world.track_detection.detector: {error}") from None
    if world_spec.loop.enabled:
        if world_spec.track_detection is not None:
            raise CaseSetupError("world.loop with world.track_detection: the closed loop runs the LiDARs only in "
                                 "this release; remove one of them")
        if world_spec.failures or world_spec.train.brake is None or world_spec.loop.max_jerk_mps3 is None:
            missing = [name for name, bad in (("world.train.brake", world_spec.train.brake is None),
                                              ("world.loop.max_jerk_mps3", world_spec.loop.max_jerk_mps3 is None))
                       if bad]
            if missing:
                raise CaseSetupError(f"world.loop.enabled needs {' and '.join(missing)} (the control module brakes "
                                     "with the train's brake and limits jerk to its own value)")
            raise CaseSetupError("world.loop with world.failures: failures are not in the closed loop in this "
                                 "release; run them open-loop")


def case_duration_s(world: Any, truths: Sequence[ObjectTruth]) -> float:
    """Default duration (see module docstring), or the scenario's ``world.duration_s``.

    Parameters
    ----------
    world : railcert.harness.world.world.World
    truths : sequence of railcert.harness.evaluate.ObjectTruth
        Where the scenario objects are at t = 0.

    Returns
    -------
    float
        Seconds of simulation time.
    """
    spec = world.spec
    obstacles = [t.nearest_s_m for t in truths if t.in_clearance_swept or t.in_clearance_birdseye]
    if obstacles:
        target = min(obstacles)
    elif truths:
        target = max(t.nearest_s_m for t in truths) + 5.0
    else:
        target = spec.train.start_s_m + NO_OBJECT_DISTANCE_M
    return duration_to_target_s(spec, min(target, world.track.length_m))


def duration_to_target_s(spec: Any, target_s_m: float | None) -> float:
    """The default duration rule once the point the train runs to is chosen (module docstring).

    ``spec.duration_s`` (a world spec) when given; a train that does not move:
    :data:`STANDSTILL_DURATION_S`; else the time to ``target_s_m`` (None: :data:`NO_OBJECT_DISTANCE_M`
    ahead of the start) at the train's speed, at most :data:`MAX_DEFAULT_DURATION_S`.
    """
    if spec.duration_s is not None:
        return float(spec.duration_s)
    speed = spec.train.speed_mps
    if speed <= 0.0:
        return STANDSTILL_DURATION_S
    start = spec.train.start_s_m
    target = start + NO_OBJECT_DISTANCE_M if target_s_m is None else target_s_m
    return float(min(max(target - start, 0.0) / speed, MAX_DEFAULT_DURATION_S)) or STANDSTILL_DURATION_S


@dataclass
class CaseRun:
    """What :func:`run_case` found, before it becomes a result row."""

    score: Any
    verdicts: dict
    causes: dict                     #: requirement -> failure cause (railcert.harness.outcomes.CAUSES) or None
    braking_point_m: float | None
    duration_s: float
    frames: int
    artefact: dict | None = None
    timings_s: dict = field(default_factory=dict)
    track: Any = None                #: railcert.harness.track_eval.TrackDetectionRun when world.track_detection is set
    detected_track_score: Any = None  #: CaseScore with the clearance drawn around the detected track ("both")
    detected_track_verdicts: dict | None = None
    sensor_scores: dict | None = None  #: sensor name -> CaseScore of the detector's single-sensor detections
    loop: Any = None                   #: railcert.harness.loop.master.LoopResult of a closed-loop case
    resolved: ResolvedCase | None = None  #: the case as it ran (world and expect rules resolved once)
    detector_mount: dict | None = None  #: the DETECTOR_MOUNT_COLUMNS of a case with a detector_mount


# --- the schedule of an open-loop case ------------------------------------------------------------------------

class EventKind(IntEnum):
    """What happens at an :class:`Event`; at equal times the events run in this order."""

    CAMERA_EXPOSURE = 0  #: a track-camera exposure starts (before a LiDAR frame of the same time: newest track)
    LIDAR_COMPLETE = 1   #: a LiDAR frame completes (simulated; its ground truth is recorded)
    CAMERA_DELIVERY = 2  #: a camera frame reaches the track detector
    LIDAR_DELIVERY = 3   #: a LiDAR frame reaches the obstacle detector


#: The event kinds that simulate a frame, and the kind of the delivery each one schedules.
_DELIVERY_OF = {EventKind.CAMERA_EXPOSURE: EventKind.CAMERA_DELIVERY,
                EventKind.LIDAR_COMPLETE: EventKind.LIDAR_DELIVERY}


@dataclass(frozen=True, order=True)
class Event:
    """One entry of an open-loop case's schedule, ordered by ``(time_s, kind, sensor, start_s, sequence)``.

    ``sequence`` breaks ties between deliveries of equal time in the order the
    frames completed (it is 0 for the scheduled events), so the frames
    themselves are never compared.
    """

    time_s: float                     #: when it happens, s of simulation time
    kind: EventKind
    sensor: str                       #: the LiDAR, or the track camera
    start_s: float                    #: when the frame's exposure or rotation started, s
    sequence: int = 0
    frame: Any = field(default=None, compare=False)  #: the delivered frame (deliveries only; None: lost)


def schedule(rates_hz: dict[str, float], duration_s: float, camera_times_s: Sequence[float] = (),
             camera: str = "") -> list[Event]:
    """The scheduled events of a case, in time order.

    Parameters
    ----------
    rates_hz : dict of str to float
        LiDAR name -> rotation rate, Hz.  Each completes a frame at
        ``(k + 1) / rate_hz`` for every frame that ends within the case.
    duration_s : float
        Length of the case, s.
    camera_times_s : sequence of float
        When the track camera's exposures start, s.
    camera : str
        The track camera's name.

    Returns
    -------
    list of Event
        :attr:`EventKind.LIDAR_COMPLETE` and :attr:`EventKind.CAMERA_EXPOSURE`
        events, sorted.
    """
    events = [Event(float(t), EventKind.CAMERA_EXPOSURE, camera, float(t)) for t in camera_times_s]
    for name, rate_hz in rates_hz.items():
        period = 1.0 / rate_hz
        count = int(math.floor(duration_s / period + 1e-9))
        events.extend(Event((k + 1) * period, EventKind.LIDAR_COMPLETE, name, k * period) for k in range(count))
    return sorted(events)


@dataclass(frozen=True)
class _Delivered:
    """A frame delivered as it completed (a sensor without failures)."""

    time_s: float
    frame: Any


def _track_rule_distances(rules: Sequence[Any]) -> list[float]:
    return [float(rule.options["distance_m"]) for rule in rules if rule.rule == "track_error_within_m"]


# --- steps shared by the open and the closed loop --------------------------------------------------------------

@dataclass(frozen=True)
class _CaseSetup:
    """A case ready to run: its world, engine, track knowledge, detector and the figures both drivers need."""

    spec: ScenarioSpec
    resolved: ResolvedCase
    world: Any                        #: railcert.harness.world.world.World
    engine: Any
    knowledge: TrackKnowledge
    detector: Callable[..., Any]
    detector_name: str | None
    braking_point_m: float | None
    min_visible_points: int
    truths0: list[ObjectTruth]         #: where the objects are at t = 0
    duration_s: float                  #: the open-loop duration (case_duration_s)

    @property
    def case(self) -> Case:
        return self.resolved.case

    def new_score(self) -> CaseScore:
        """An empty score of the case's clearance test."""
        return CaseScore(test=self.knowledge.test, min_visible_points=self.min_visible_points)

    def truths_at(self, time_s: float, *, moving: bool) -> list[ObjectTruth]:
        """The objects' ground truth at ``time_s`` (the t = 0 truth when nothing moves)."""
        return object_truth(self.world, self.knowledge, time_s) if moving else self.truths0

    def verdicts_and_causes(self, score: CaseScore, **evidence: Any) -> tuple[dict, dict]:
        """Requirement verdicts and failure causes of ``score`` (``evidence``: ``track=`` or ``loop=``)."""
        rules = self.resolved.expect
        verdicts = requirement_verdicts(score, rules, braking_point_m=self.braking_point_m, **evidence)
        causes = failure_causes(score, rules, verdicts, braking_point_m=self.braking_point_m, **evidence)
        return verdicts, causes


def _set_up(spec: ScenarioSpec, resolved: ResolvedCase, *, engine_name: str | None,
            detector_name: str | None) -> _CaseSetup:
    """Preflight, world (from the case's ``world`` stream and the campaign's ballast stream), engine, track
    knowledge and detector of a case."""
    preflight(resolved.world)
    world = build_world(resolved.world, rng=resolved.case.rng("world"), ballast_rng=ballast_rng(spec.seed))
    engine = make_engine(engine_name, world.to_mesh_instances())
    knowledge = TrackKnowledge.from_world(world)
    detector = load_detector(detector_name)
    speed = world.spec.train.speed_mps
    braking_point = knowledge.stopping_distance_m(speed) if knowledge.brake is not None else None
    min_visible = (world.spec.clearance.min_visible_points if world.spec.clearance is not None
                   else DEFAULT_MIN_VISIBLE_POINTS)
    truths0 = object_truth(world, knowledge, 0.0)
    return _CaseSetup(spec=spec, resolved=resolved, world=world, engine=engine, knowledge=knowledge,
                      detector=detector, detector_name=detector_name, braking_point_m=braking_point,
                      min_visible_points=min_visible, truths0=truths0, duration_s=case_duration_s(world, truths0))


def run_case(spec: ScenarioSpec, case: Case, *, engine_name: str | None = None, detector_name: str | None = None,
             want_artefact: bool = True, record_dir: str | Path | None = None,
             record_stem: str | None = None) -> CaseRun:
    """Simulate and score one case.

    ``record_dir``: record a closed-loop case (``world.loop.enabled``) to
    ``record_dir/<record_stem>.mcap`` and its CAN traffic to
    ``record_dir/<record_stem>.asc`` (:mod:`railcert.harness.loop.record`;
    ``record_stem`` defaults to the case id).  The result is the same with
    and without recording; open-loop cases are not recorded.

    Raises whatever the world, the sensors or the detector raise; the
    campaign records it as the case's error.
    """
    timings = {"world_s": 0.0, "simulate_s": 0.0, "detect_s": 0.0, "evaluate_s": 0.0, "camera_s": 0.0, "loop_s": 0.0}
    t0 = time.perf_counter()
    setup = _set_up(spec, resolve_case(spec, case), engine_name=engine_name, detector_name=detector_name)
    timings["world_s"] = time.perf_counter() - t0
    if setup.resolved.world.loop.enabled:
        return _run_closed_loop(setup, timings, record_dir=record_dir, record_stem=record_stem)
    return _OpenLoop(setup, timings, want_artefact=want_artefact).run()


# --- the closed loop ---------------------------------------------------------------------------------------------

def _run_closed_loop(setup: _CaseSetup, timings: dict, *, record_dir: str | Path | None,
                     record_stem: str | None) -> CaseRun:
    """The case in the closed loop (:mod:`railcert.harness.loop.case`), scored like an open-loop case."""
    from railcert.harness.loop.case import run_loop_case  # heavy: the loop stack loads python-can and canopen
    from railcert.harness.loop.record import LoopRecorder  # heavy: loads the loop stack (python-can, canopen)

    world, case = setup.world, setup.case
    loop_duration = float(world.spec.duration_s) if world.spec.duration_s is not None else \
        min(2.0 * setup.duration_s + 10.0, 2.0 * MAX_DEFAULT_DURATION_S)  # braking takes longer than cruising
    recorder = None
    if record_dir is not None:
        recorder = LoopRecorder(Path(record_dir) / f"{record_stem or case.case_id}.mcap")
    t1 = time.perf_counter()
    loop_run = run_loop_case(world, setup.spec, case, knowledge=setup.knowledge, detector=setup.detector,
                             engine=setup.engine, truths0=setup.truths0, duration_s=loop_duration,
                             recorder=recorder, detector_name=setup.detector_name)
    timings["loop_s"] = time.perf_counter() - t1
    if recorder is not None:
        timings["record_s"] = recorder.elapsed_s
    verdicts, causes = setup.verdicts_and_causes(loop_run.score, loop=loop_run.result)
    times_s = loop_run.result.series.time_s
    return CaseRun(score=loop_run.score, verdicts=verdicts, causes=causes, braking_point_m=setup.braking_point_m,
                   duration_s=float(times_s[-1]) if len(times_s) else 0.0, frames=loop_run.frames,
                   timings_s=timings, loop=loop_run.result, resolved=setup.resolved,
                   detector_mount=detector_mount_columns(setup.world))


# --- the open loop -----------------------------------------------------------------------------------------------

#: Frames of a LiDAR an open-loop case simulates in one go (:meth:`_OpenLoop._scan_ahead`).  16 sector frames
#: of the HDL-64E: 1.1 ms less per frame than one by one on one Dr.Jit thread (8: 1.0, 32: 1.0;
#: benchmarks/README.md); the sensor model bounds the rays of one launch (the Velodynes' and the Ibeo's:
#: railcert.sensors.lidar.velodyne_fast.MAX_BATCH_RAYS, 16 full rotations).
FRAME_BATCH = 16


class _OpenLoop:
    """An open-loop case: the train at its speed, the sensors' frames through their failure plans, the detector.

    Sensor failures (``world.failures``): one plan per sensor; a frame reaches
    the detector when the plan delivers it (dead, dropped, frozen, late),
    simulated with the plan's pose and transformed by it.  With
    ``world.track_detection`` the camera's track detector runs too and the
    clearance may be drawn around the detected track (``clearance_track``:
    ``"detected"``; ``"both"`` runs a second detector on it and compares).
    """

    def __init__(self, setup: _CaseSetup, timings: dict, *, want_artefact: bool):
        self.setup, self.timings, self.want_artefact = setup, timings, want_artefact
        world, expect = setup.world, setup.resolved.expect
        self.track_run = None
        if world.spec.track_detection is not None:
            self.track_run = TrackDetectionRun(world, setup.case,
                                               distances_m=ERROR_DISTANCES_M + tuple(_track_rule_distances(expect)))
        self.clearance_track = self.track_run.clearance_track if self.track_run is not None else "map"
        self.second = load_detector(setup.detector_name) if self.clearance_track == "both" else None
        self.score = setup.new_score()
        self.detected_score = setup.new_score() if self.second is not None else None
        self.sensor_scores: dict[str, CaseScore] = {}  # name -> CaseScore of that sensor alone (fusion detectors)
        # each sensor's failures, and the mount its detector believes (detector_mount) on the frames it delivers
        self.plans = {sensor.name: FailurePlan.for_sensor(world.spec, sensor.name,
                                                          mount_belief=world.detector_mount_belief(sensor.name))
                      for sensor in world.spec.sensors}
        self.moving = any(o.is_moving for o in world.objects)
        self.exposures: dict[str, list[Event]] = {}  # each LiDAR's frames, in time order (run)
        self.ahead: dict[tuple[str, float], Any] = {}  # (sensor, start_s) -> frames simulated ahead (_scan_ahead)
        self.latest: dict[str, Any] = {}
        self.artefact_step: tuple | None = None
        self.sequence = 0  # tie-breaker for deliveries of equal time: order of completion, never the frames

    def run(self) -> CaseRun:
        """Process the schedule in time order and score the case."""
        setup, track_run = self.setup, self.track_run
        rates_hz = {sensor.name: lidar_spec_for(sensor).rate_hz for sensor in setup.world.spec.sensors
                    if track_run is None or sensor.name != track_run.camera}
        camera_times = track_run.times_s(setup.duration_s) if track_run is not None else ()
        queue = schedule(rates_hz, setup.duration_s, camera_times, track_run.camera if track_run is not None else "")
        for event in queue:  # sorted
            if event.kind == EventKind.LIDAR_COMPLETE:
                self.exposures.setdefault(event.sensor, []).append(event)
        heapq.heapify(queue)
        while queue:
            event = heapq.heappop(queue)
            t1 = time.perf_counter()
            if event.kind in _DELIVERY_OF:
                for delivered in self._simulate(event):
                    heapq.heappush(queue, delivered)
                self.timings["camera_s" if event.kind == EventKind.CAMERA_EXPOSURE else "simulate_s"] += \
                    time.perf_counter() - t1
            elif event.time_s > setup.duration_s + 1e-9:  # delivered after the case ended (latency): never seen
                continue
            elif event.kind == EventKind.CAMERA_DELIVERY:
                track_run.detect(event.frame)
                self.timings["camera_s"] += time.perf_counter() - t1
            else:
                self._detect_and_score(event, t1)
        return self._case_run()

    def _simulate(self, event: Event) -> list[Event]:
        """Simulate the frame ``event`` completes (or starts, for the camera); its deliveries, as events."""
        setup, camera = self.setup, event.kind == EventKind.CAMERA_EXPOSURE
        plan = self.plans[event.sensor]
        # the failures' stream of the frame (a sensor without failures draws nothing: not made)
        frame, rng = None, plan.frame_rng(setup.case.seed, event.start_s) if plan else None
        done = event.start_s if camera else event.time_s
        if plan.needs_simulation(done):
            pose_wrapper = plan.wrap_pose_fn if plan else None
            if camera:
                frame = self.track_run.render(event.start_s, pose_wrapper=pose_wrapper)
            else:
                frame = self.ahead.pop((event.sensor, event.start_s), None)
                if frame is None:
                    frame = self._scan_ahead(event, plan, pose_wrapper)
            frame = plan.transform(frame, rng) if plan else frame
        if not camera:  # the truth holds whether or not the frame reaches the detector
            truths = setup.truths_at(event.time_s, moving=self.moving)
            for case_score in (self.score, self.detected_score):
                if case_score is not None:
                    record_truth(case_score, truths)
        deliveries = plan.deliver(frame, done, rng) if plan else [_Delivered(done, frame)]
        events = []
        for delivery in deliveries:
            self.sequence += 1
            events.append(Event(float(delivery.time_s), _DELIVERY_OF[event.kind], event.sensor, event.start_s,
                                self.sequence, delivery.frame))
        return events

    def _scan_ahead(self, event: Event, plan: FailurePlan, pose_wrapper: Any) -> Any:
        """The clean frame of ``event``, and those of the sensor's next frames that will be simulated too.

        An open-loop case's frames do not depend on what the detector finds, and each has its own noise
        stream, so simulating up to :data:`FRAME_BATCH` of them in one :func:`scan_case_batch` gives each
        frame's bytes (issue 15: the fused LiDAR frames share one launch, moving actors posed at every frame's
        blocks); the others wait in ``ahead``.
        """
        setup = self.setup
        exposures = self.exposures[event.sensor]
        batch = [event]
        for later in exposures[exposures.index(event) + 1:]:
            if len(batch) == FRAME_BATCH:
                break
            if plan.needs_simulation(later.time_s):
                batch.append(later)
        frames = scan_case_batch(setup.spec, setup.case, event.sensor, times_s=[e.start_s for e in batch],
                                 engine=setup.engine, world=setup.world, pose_wrapper=pose_wrapper)
        for later, frame in zip(batch[1:], frames[1:]):
            self.ahead[(event.sensor, later.start_s)] = frame
        return frames[0]

    def _detections(self, run_detector: Callable[..., Any], track: TrackKnowledge, time_s: float,
                    train_s: float) -> list[Detection]:
        world = self.setup.world
        inp = DetectorInput(time_s=time_s, frames=dict(self.latest), train_pose=world.train_pose_at([time_s])[0],
                            train_s_m=train_s, speed_mps=world.spec.train.speed_mps, track=track)
        return checked_detections(run_detector, inp, detector_name=self.setup.detector_name)

    def _detected_knowledge(self) -> TrackKnowledge:
        # before the camera's first detection (and after a lost one) the newest detection, else the map
        alignment = self.track_run.alignment()
        knowledge = self.setup.knowledge
        return knowledge if alignment is None else dataclasses.replace(knowledge, alignment=alignment)

    def _detect_and_score(self, event: Event, t1: float) -> None:
        """A LiDAR frame reached the detector: run it on the newest frames and score what it found."""
        setup, time_s, knowledge = self.setup, event.time_s, self.setup.knowledge
        self.latest[event.sensor] = event.frame
        train_s = float(setup.world.train.s_at([time_s])[0])
        primary = self._detected_knowledge() if self.clearance_track == "detected" else knowledge
        detections = self._detections(setup.detector, primary, time_s, train_s)
        per_sensor = getattr(setup.detector, "per_sensor", None)  # a fusion detector's single-sensor detections
        second_detections = (self._detections(self.second, self._detected_knowledge(), time_s, train_s)
                             if self.second is not None else None)
        t3 = time.perf_counter()
        truths = setup.truths_at(time_s, moving=self.moving)
        score = self.score
        before = (score.first_detection_s, score.false_alarms)
        score_step(score, time_s=time_s, train_s_m=train_s, truths=truths, detections=detections, frames=self.latest,
                   knowledge=knowledge)
        if self.detected_score is not None:
            score_step(self.detected_score, time_s=time_s, train_s_m=train_s, truths=truths,
                       detections=second_detections, frames=self.latest, knowledge=knowledge)
        if per_sensor is not None:
            for name, found in per_sensor.items():
                single = self.sensor_scores.setdefault(name, setup.new_score())
                record_truth(single, truths)
                score_step(single, time_s=time_s, train_s_m=train_s, truths=truths, detections=found,
                           frames={name: self.latest[name]}, knowledge=knowledge)
        if self.want_artefact and (self.artefact_step is None
                                   or (score.first_detection_s, score.false_alarms) != before):
            # keep the step that explains the verdict: the first detection or the latest false alarm
            self.artefact_step = (time_s, dict(self.latest), detections, truths, train_s)
        self.timings["detect_s"] += t3 - t1
        self.timings["evaluate_s"] += time.perf_counter() - t3

    def _case_run(self) -> CaseRun:
        setup, track_run = self.setup, self.track_run
        verdicts, causes = setup.verdicts_and_causes(self.score, track=track_run)
        detected_verdicts = None
        if self.detected_score is not None:
            detected_verdicts = requirement_verdicts(self.detected_score, setup.resolved.expect,
                                                     braking_point_m=setup.braking_point_m, track=track_run)
        artefact = None
        if self.want_artefact and self.artefact_step is not None:
            artefact = birdseye_artefact(setup.world, setup.knowledge, setup.case, *self.artefact_step)
        return CaseRun(score=self.score, verdicts=verdicts, causes=causes, braking_point_m=setup.braking_point_m,
                       duration_s=setup.duration_s, frames=self.score.steps, artefact=artefact,
                       timings_s=self.timings, track=track_run, detected_track_score=self.detected_score,
                       detected_track_verdicts=detected_verdicts, sensor_scores=self.sensor_scores or None,
                       resolved=setup.resolved, detector_mount=detector_mount_columns(setup.world))


def birdseye_artefact(world: Any, knowledge: TrackKnowledge, case: Case, time_s: float, frames: dict[str, Any],
                      detections: Sequence[Detection], truths: Sequence[ObjectTruth], train_s: float) -> dict:
    """The picture of one time step for the report: track, clearance, objects, points, detections.

    Parameters
    ----------
    world : railcert.harness.world.world.World
    knowledge : railcert.detectors.api.TrackKnowledge
    case : railcert.harness.expand.Case
    time_s : float
        The step's time, s.
    frames : dict of str to frame
        The newest frame of every sensor at the step.
    detections : sequence of railcert.detectors.api.Detection
    truths : sequence of railcert.harness.evaluate.ObjectTruth
    train_s : float
        P_zero's track position at the step, m.

    Returns
    -------
    dict
        JSON-ready: plan-view (x, y) polylines and points in metres (at most
        about 4000 points per sensor, every obstacle point kept).
    """
    s_end = min(train_s + max(knowledge.clearance_length_m(world.spec.train.speed_mps)
                              if knowledge.brake is not None else 120.0, 30.0), world.track.length_m)
    s = np.linspace(max(train_s - 5.0, 0.0), s_end, 200)
    curvature = world.track.curvature_1pm(s)
    left, right = lateral_limits_m(np.full(len(s), knowledge.loading_gauge.max_half_width_m), curvature,
                                   axle_distance_m=knowledge.axle_distance_m,
                                   vehicle_length_m=knowledge.vehicle_length_m, epsilon_m=knowledge.epsilon_m)
    centre = world.track.plan_point(s, np.zeros(len(s)))[:, :2]
    objects = []
    names = {t.name: t for t in truths}
    for obj in world.objects:
        if obj.name not in names:
            continue
        xy = obj.vertices_at(time_s)[:, :2]
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        objects.append({"name": obj.name, "kind": obj.kind,
                        "footprint_xy": [[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]],
                        "in_clearance": names[obj.name].in_clearance(knowledge.test)})
    points_xy, obstacle = [], []
    for sensor, frame in frames.items():
        xyz = frame.xyz_world(noisy=True)
        ps, lateral, _ = knowledge.to_track(xyz)
        keep = (ps >= s[0]) & (ps <= s[-1]) & (np.abs(lateral) <= 6.0)
        marked = np.zeros(len(xyz), dtype=bool)
        for detection in detections:
            if detection.in_clearance and detection.label != "known_object" and sensor in detection.points:
                marked[detection.points[sensor]] = True
        index = np.flatnonzero(keep)
        if len(index) > 4000:  # a picture, not a data file: thin evenly, keep every marked point
            index = np.union1d(index[:: int(math.ceil(len(index) / 4000))], np.flatnonzero(keep & marked))
        points_xy.extend(xyz[index, :2].tolist())
        obstacle.extend(marked[index].tolist())
    return {
        "case_id": case.case_id, "frame_time_s": float(time_s),
        "centreline_xy": centre.tolist(),
        "clearance_left_xy": world.track.plan_point(s, left)[:, :2].tolist(),
        "clearance_right_xy": world.track.plan_point(s, -right)[:, :2].tolist(),
        "train_xy": world.track.plan_point(np.array([train_s]), np.zeros(1))[0, :2].tolist(),
        "objects": objects, "points_xy": points_xy, "point_is_obstacle": obstacle,
        "detections": [{"centre_xy": list(d.centre_m[:2]), "size_m": list(d.size_m), "yaw_rad": d.yaw_rad,
                        "in_clearance": d.in_clearance, "label": d.label} for d in detections],
    }


def _resolved_or_none(spec: ScenarioSpec, case: Case) -> ResolvedCase | None:
    """The resolved case of a crashed run, or None where its world does not resolve (its columns are unknown)."""
    try:
        return resolve_case(spec, case)
    except Exception:  # a case whose world does not resolve crashed; its conditions, loop and track are unknown
        return None


def detector_mount_columns(world: Any) -> dict | None:
    """:data:`~railcert.harness.results_schema.DETECTOR_MOUNT_COLUMNS` of a world: the first sensor (file order)
    with a ``detector_mount`` and its believed minus true mount (:func:`railcert.harness.scenario.mounts.mount_error`);
    None when no sensor has one."""
    for sensor in world.spec.sensors:
        believed = sensor.options.get("detector_mount")
        if believed is not None:
            error = mount_error(world.mount_pose(sensor.name), believed)
            return {"detector_mount_sensor": sensor.name,
                    **{f"detector_mount_error_{key}": error[key] for key in MOUNT_ERROR_KEYS}}
    return None


def result_row(spec: ScenarioSpec, case: Case, run: CaseRun | None, error: BaseException | None, *,
               replay: str) -> dict:
    """One row of results.parquet (see README, "Results").

    Parameters
    ----------
    spec : railcert.harness.scenario.ScenarioSpec
    case : railcert.harness.expand.Case
    run : CaseRun or None
        What :func:`run_case` found; None for a case that crashed.
    error : BaseException or None
        Why the case crashed (its traceback goes into ``error``).
    replay : str
        The command that replays the case.
    """
    resolved = run.resolved if run is not None and run.resolved is not None else _resolved_or_none(spec, case)
    row: dict[str, Any] = {"case_id": case.case_id, "campaign": case.campaign, "scenario": case.scenario,
                           "repeat": case.repeat, "seed": case.seed}
    for name, value in case.params.items():
        row[name] = value
    row.update(_crashed_columns(spec, error) if run is None else _run_columns(spec, run))
    if resolved is not None and resolved.world.track_detection is not None:
        row.update(_track_columns(run))
    row.update(_condition_columns(resolved))
    if resolved is not None and resolved.world.loop.enabled:
        row.update(_loop_columns(run))
    if run is not None and run.detector_mount is not None:
        row.update(run.detector_mount)
    if run is not None and run.sensor_scores:
        for name, single in sorted(run.sensor_scores.items()):
            row[f"detected_by_{name}"] = single.detected if single.obstacle_in_clearance else None
            row[f"first_detection_m_by_{name}"] = single.first_detection_m
            row[f"false_alarms_by_{name}"] = single.false_alarms
    row["replay"] = replay
    return row


def _crashed_columns(spec: ScenarioSpec, error: BaseException | None) -> dict:
    row: dict[str, Any] = {"passed": None}
    for req in spec.requirements:
        row[outcomes.requirement_column(req)] = None
        row[outcomes.outcome_column(req)] = outcomes.CRASHED
        row[outcomes.cause_column(req)] = None
    row.update({"obstacle_in_clearance": None, "obstacle_in_clearance_swept": None,
                "obstacle_in_clearance_birdseye": None, "detected": None, "first_detection_m": None,
                "first_detection_s": None, "braking_point_m": None, "false_alarms": None,
                "known_objects": None, "point_precision": None, "point_recall": None, "frames": None,
                "duration_s": None, "first_visible_m": None, "first_visible_s": None})
    row["error"] = "".join(traceback.format_exception(error)).rstrip() if error is not None else None
    return row


def _run_columns(spec: ScenarioSpec, run: CaseRun) -> dict:
    score = run.score
    applicable = [v for v in run.verdicts.values() if v is not None]
    row: dict[str, Any] = {"passed": all(applicable)}
    for req in spec.requirements:
        verdict = run.verdicts.get(req)
        row[outcomes.requirement_column(req)] = verdict
        row[outcomes.outcome_column(req)] = outcomes.outcome_of(verdict, crashed=False)
        row[outcomes.cause_column(req)] = run.causes.get(req) if verdict is False else None
    row.update({"obstacle_in_clearance": score.obstacle_in_clearance,
                "obstacle_in_clearance_swept": bool(score.swept_names),
                "obstacle_in_clearance_birdseye": bool(score.birdseye_names), "detected": score.detected,
                "first_detection_m": score.first_detection_m, "first_detection_s": score.first_detection_s,
                "braking_point_m": run.braking_point_m, "false_alarms": score.false_alarms,
                "known_objects": score.known_objects, "point_precision": score.point_precision,
                "point_recall": score.point_recall, "frames": run.frames, "duration_s": run.duration_s,
                "first_visible_m": score.first_visible_m, "first_visible_s": score.first_visible_s,
                "error": None})
    return row


def _condition_columns(resolved: ResolvedCase | None) -> dict:
    if resolved is None:
        return dict.fromkeys(CONDITION_COLUMNS)
    world = resolved.world
    weather = world.weather
    failures = "; ".join(f"{f.sensor} {f.mode}" + (f" from {f.start_s:g} s" if f.start_s else "")
                         for f in world.failures) or "none"
    return {"weather_kind": weather.kind,
            "weather_visibility_m": weather.visibility_m if weather.kind == "fog" else None,
            "weather_rain_mm_h": weather.rate_mm_h if weather.kind == "rain" else None,
            "weather_snow_mm_h": weather.rate_mm_h if weather.kind == "snow" else None,
            "failure_modes": failures}


def _loop_columns(run: CaseRun | None) -> dict:
    if run is None or run.loop is None:
        return dict.fromkeys(LOOP_COLUMNS)
    row = run.loop.row()
    return {key: row[key] for key in LOOP_COLUMNS}


def _track_columns(run: CaseRun | None) -> dict:
    if run is None or run.track is None:
        return dict.fromkeys(TRACK_COLUMNS)
    track = run.track
    at_40 = [e for e in track.error_at(40.0)] if 40.0 in track.distances_m else []
    columns = {
        "track_frames": len(track.records),
        "track_found_frames": sum(1 for r in track.records if r.found),
        "track_error_distances_m": list(track.distances_m),
        "track_error_m": [list(r.error_m) for r in track.records],
        "track_error_max_m_at_40": (None if not at_40 or any(e is None for e in at_40) else max(at_40)),
        "passed_detected_track": None,
        "verdict_changed_by_track": None,
    }
    if run.detected_track_verdicts is not None:
        applicable = [v for v in run.detected_track_verdicts.values() if v is not None]
        columns["passed_detected_track"] = all(applicable)
        columns["verdict_changed_by_track"] = run.detected_track_verdicts != run.verdicts
    return columns
