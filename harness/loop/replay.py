"""Replay a recorded closed-loop case with another detector and report how the decisions would differ.

``railcert replay RECORDING.mcap --detector NAME`` (:func:`replay`):

1. reads the recording (:mod:`railcert.harness.loop.record`) with the ``mcap`` reader;
2. rebuilds every frame's :class:`~railcert.detectors.api.DetectorInput` with the
   original timestamps: the LiDAR frames bit for bit
   (:func:`~railcert.harness.loop.record.lidar_frame_from_record`), the time, the
   train's pose, P_zero ``s`` and speed as recorded, and the track knowledge
   of the case (rebuilt from the scenario file the recording names, checked
   against its SHA-256);
3. runs the named detector (:func:`railcert.detectors.api.load_detector`; a
   registered class is instantiated once, as in a case) on the frames in
   order, and compares its detections with the recorded ones per frame:
   the detections themselves, the alarms (in the clearance and not a known
   object) and the nearest alarm's distance ahead of the train's front;
4. runs the case's policy (by default the recorded one, e.g. ``reference``)
   on the new detections with the recorded train state: the same steps,
   positions and reported speeds, the detections reaching it after the
   recorded latency, and compares its decisions with the recorded ones.

What replay cannot do: re-run the physics.  The train state is the
recorded one, which followed from the *recorded* decisions; once the new
decisions differ (e.g. no emergency brake), the real train would have
moved differently (kept running, reached the obstacle), and every later
frame, state and decision of the replay is "what the new detector would
have reported had the train moved as recorded" -- a comparison, not a new
run.  To see the new detector's own outcome, run the case with it
(``railcert run FILE --detector NAME --cases ID``).  Replay also ends
where the recording ends (at the recorded standstill or collision).

Verdict: the replay *differs* when, in some frame, the alarms (count or
nearest distance, to 1 µm) differ, or when the policy's decisions on the
new detections differ from the recorded decisions (time, target speed,
emergency brake, horn, obstacle position to 1 nm).  Detections that differ
without changing an alarm (e.g. an object outside the clearance found a
little differently) are reported but do not make the replay differ.
``railcert replay`` exits 0 when it does not differ and 1 when it does.

As a self-check, the policy is also run on the *recorded* detections; it
must reproduce the recorded decisions (``policy_reproduces_recording``), or
the replay of the policy is not meaningful (e.g. a user policy with hidden
inputs).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from railcert.detectors.api import DetectorInput, TrackKnowledge, load_detector
from railcert.harness.evaluate import checked_detections
from railcert.harness.expand import expand, find_case
from railcert.harness.fileio import sha256_file
from railcert.harness.scan import build_case_world
from railcert.harness.scenario import load_scenario

from .case import loop_policy_context, range_detections
from .master import DecisionLog
from .policy import Decision, DetectionEvent, PolicyError, PolicyInput, RangeDetection, load_policy
from .recording_format import (FORMAT, FORMAT_VERSION, RECORDING_METADATA, TOPIC_DECISIONS, TOPIC_DETECTIONS,
                               TOPIC_DETECTOR_INPUT, TOPIC_RESULT, TOPIC_TRAIN_STATE, RecordingError, detection_json,
                               frame_topic, load_json, points_topic)
from .recording_points import lidar_frame_from_record

__all__ = ["ReplayError", "RecordedFrame", "Recording", "FrameComparison", "ReplayReport", "open_recording",
           "iter_recorded_frames", "replay_policy", "replay", "ALARM_TOLERANCE_M", "DECISION_TOLERANCE"]

#: Nearest-alarm distances closer than this count as the same alarm (m).
ALARM_TOLERANCE_M = 1e-6
#: Target speeds and obstacle positions of decisions closer than this count as the same (m/s, m).
DECISION_TOLERANCE = 1e-9


class ReplayError(RecordingError):
    """A recording cannot be replayed (not a railcert recording, scenario missing or changed)."""


@dataclass(frozen=True, eq=False)
class RecordedFrame:
    """One recorded detector step.

    Attributes
    ----------
    index : int
    time_s : float
        Simulation time of the frame (the detector's ``time_s``).
    frames : dict of str to railcert.sensors.lidar.LidarFrame
        In the order the detector got them.
    train_pose : ndarray of shape (4, 4)
    train_s_m, front_s_m, speed_mps : float
    detections : list of dict
        As recorded (:func:`railcert.harness.loop.record.detection_json`).
    range_detections : list of dict
        What the policy was handed.
    """

    index: int
    time_s: float
    frames: dict
    train_pose: np.ndarray
    train_s_m: float
    front_s_m: float
    speed_mps: float
    detections: list
    range_detections: list


@dataclass(frozen=True, eq=False)
class Recording:
    """The small parts of a recording (the frames are read by :func:`iter_recorded_frames`).

    Attributes
    ----------
    path : Path
    info : dict
        The ``railcert.recording`` metadata, values decoded.
    result : dict
        The ``/loop/result`` message.
    states : list of dict
        ``/train/state``, one per loop step and the final row.
    decisions : list of dict
        ``/policy/decisions``.
    message_counts : dict of str to int
        Messages per topic (from the summary).
    library : str
        The MCAP header's library.
    """

    path: Path
    info: dict
    result: dict
    states: list
    decisions: list
    message_counts: dict
    library: str

    @property
    def frame_count(self) -> int:
        return int(self.message_counts.get(TOPIC_DETECTOR_INPUT, 0))


def _reader(stream):
    try:
        from mcap.reader import make_reader  # optional: only replay needs mcap
    except ImportError as exc:
        raise ReplayError("replay needs the package mcap (pip install mcap==1.6.0)") from exc
    return make_reader(stream)


def open_recording(path: str | Path) -> Recording:
    """Read a recording's metadata, train state, decisions and result.

    Raises
    ------
    ReplayError
        Not an MCAP file, or not one written by :mod:`railcert.harness.loop.record`.
    """
    from mcap.exceptions import McapError  # optional: only replay needs mcap

    path = Path(path)
    if not path.is_file():
        raise ReplayError(f"{path}: no such recording")
    with open(path, "rb") as stream:
        try:
            reader = _reader(stream)
            header = reader.get_header()
            summary = reader.get_summary()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except (McapError, ValueError, EOFError) as exc:
            raise ReplayError(f"{path}: not a readable MCAP file ({type(exc).__name__}: {exc})") from None
        raw = metadata.get(RECORDING_METADATA)
        if raw is None or raw.get("format") != FORMAT or summary is None:
            raise ReplayError(f"{path}: not a railcert closed-loop recording (no {RECORDING_METADATA!r} metadata "
                              f"with format {FORMAT!r})")
        if raw.get("format_version") != str(FORMAT_VERSION):
            raise ReplayError(f"{path}: recording format version {raw.get('format_version')}, this railcert reads "
                              f"version {FORMAT_VERSION}; replay it with the railcert that wrote it")
        info = {key: load_json(value) for key, value in raw.items() if key not in ("format", "format_version", "time")}
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        states, decisions, results = [], [], []
        for _, channel, message in reader.iter_messages(topics=[TOPIC_TRAIN_STATE, TOPIC_DECISIONS, TOPIC_RESULT]):
            {TOPIC_TRAIN_STATE: states, TOPIC_DECISIONS: decisions, TOPIC_RESULT: results}[channel.topic].append(
                load_json(message.data))
    if not results or not states:
        raise ReplayError(f"{path}: the recording has no {TOPIC_RESULT} or {TOPIC_TRAIN_STATE}: it is incomplete")
    return Recording(path, info, results[-1], states, decisions, counts, header.library)


def iter_recorded_frames(recording: Recording) -> Iterator[RecordedFrame]:
    """The recorded detector steps in time order, each with its LiDAR frames rebuilt.

    Reads the file frame by frame (a recording may hold gigabytes of points).
    """
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud  # optional: only replay needs the schemas

    sensors = list(recording.info["lidars"])
    topics = [TOPIC_DETECTOR_INPUT, TOPIC_DETECTIONS] + [t for s in sensors for t in (points_topic(s), frame_topic(s))]

    def assemble(group: dict) -> RecordedFrame:
        inp = group.get(TOPIC_DETECTOR_INPUT)
        found = group.get(TOPIC_DETECTIONS)
        if inp is None or found is None:
            raise ReplayError(f"{recording.path}: frame at log time {log_time} ns lacks "
                              f"{TOPIC_DETECTOR_INPUT if inp is None else TOPIC_DETECTIONS}")
        frames = {}
        for sensor in inp["sensors"]:
            cloud, info = group.get(points_topic(sensor)), group.get(frame_topic(sensor))
            if cloud is None or info is None:
                raise ReplayError(f"{recording.path}: frame {inp['frame_index']} (t = {inp['time_s']} s) lacks the "
                                  f"point cloud or frame record of {sensor!r}")
            frames[sensor] = lidar_frame_from_record(cloud.data, cloud.point_stride,
                                                     [(f.name, f.offset) for f in cloud.fields], info)
        return RecordedFrame(index=int(inp["frame_index"]), time_s=float(inp["time_s"]), frames=frames,
                             train_pose=np.asarray(inp["train_pose"], dtype=np.float64).reshape(4, 4),
                             train_s_m=float(inp["train_s_m"]), front_s_m=float(inp["front_s_m"]),
                             speed_mps=float(inp["speed_mps"]), detections=found["detections"],
                             range_detections=found["range_detections"])

    with open(recording.path, "rb") as stream:
        reader = _reader(stream)
        group: dict[str, Any] = {}
        log_time = None
        for _, channel, message in reader.iter_messages(topics=topics):
            if log_time is not None and message.log_time != log_time:
                yield assemble(group)
                group = {}
            log_time = message.log_time
            if channel.topic.endswith("/points"):
                group[channel.topic] = PointCloud.FromString(message.data)
            else:
                group[channel.topic] = load_json(message.data)
        if group:
            yield assemble(group)


# --- the policy on other detections ----------------------------------------------

def _decision_json(time_s: float, decision, false_alarm: bool) -> dict:
    obstacle = decision.obstacle_s_m
    return {"time_s": float(time_s), "target_speed_mps": float(decision.target_speed_mps),
            "emergency_brake": bool(decision.emergency_brake), "horn": bool(decision.horn),
            "reason": decision.reason, "obstacle_s_m": None if obstacle is None else float(obstacle),
            "false_alarm": bool(false_alarm)}


def replay_policy(policy: Callable[..., Any], states: Sequence[Mapping], frames: Sequence[tuple], *, step_s: float,
                  detector_latency_s: float, obstacle_s_m: float | None, match_tolerance_m: float = 5.0) -> list:
    """Run a policy over recorded loop steps with the given detections (what the master does, without physics).

    Parameters
    ----------
    policy : callable
        ``f(PolicyInput) -> Decision``, fresh (a policy keeps state).
    states : sequence of mapping
        The ``/train/state`` rows; the rows with a ``policy_speed_mps`` are the
        steps the policy ran at (time, front position, reported speed).
    frames : sequence of (float, float, list of RangeDetection)
        Per frame: capture time, the front's position then, the detections.
    step_s, detector_latency_s : float, keyword-only
        The loop's step and latency (detections reach the policy at the first
        step at or after capture + latency, as in :func:`railcert.harness.loop.master.run_loop`).
    obstacle_s_m : float or None, keyword-only
        The case's obstacle (to tell false alarms).
    match_tolerance_m : float, keyword-only
        As :func:`~railcert.harness.loop.master.run_loop`.

    Returns
    -------
    list of dict
        Every change of decision, as in ``/policy/decisions``.
    """
    steps = [row for row in states if row.get("policy_speed_mps") is not None]
    if not steps:
        return []
    t0 = float(states[0]["time_s"])
    latency_steps = int(math.ceil(detector_latency_s / step_s - 1e-9))
    pending: dict[int, list] = {}
    for time_s, front_s, detections in frames:
        k = int(round((time_s - t0) / step_s))
        for detection in detections:
            pending.setdefault(k + latency_steps, []).append(
                DetectionEvent(detection, time_s, front_s, t0 + (k + latency_steps) * step_s))
    context = getattr(policy, "context", None)
    log = DecisionLog(obstacle_s_m=obstacle_s_m, match_tolerance_m=match_tolerance_m)
    for row in steps:
        t = float(row["time_s"])
        k = int(row["step"])
        decision = policy(PolicyInput(t, float(row["position_m"]), float(row["policy_speed_mps"]),
                                      tuple(pending.pop(k, ())), context))
        if not isinstance(decision, Decision):
            raise PolicyError(f"policy returned {decision!r} at t={t!r}: expected a Decision")
        log.note(t, decision)
    return [_decision_json(record.time_s, record.decision, record.false_alarm) for record in log.decisions]


def _same_decision(a: Mapping, b: Mapping) -> bool:
    def close(x, y):
        if x is None or y is None:
            return x is None and y is None
        return abs(float(x) - float(y)) <= DECISION_TOLERANCE

    return (round(float(a["time_s"]) * 1e9) == round(float(b["time_s"]) * 1e9)
            and close(a["target_speed_mps"], b["target_speed_mps"])
            and bool(a["emergency_brake"]) == bool(b["emergency_brake"]) and bool(a["horn"]) == bool(b["horn"])
            and close(a["obstacle_s_m"], b["obstacle_s_m"]))


def _first_decision_difference(recorded: Sequence[Mapping], replayed: Sequence[Mapping]) -> dict | None:
    for i in range(max(len(recorded), len(replayed))):
        a = recorded[i] if i < len(recorded) else None
        b = replayed[i] if i < len(replayed) else None
        if a is None or b is None or not _same_decision(a, b):
            return {"index": i, "recorded": a, "replayed": b}
    return None


# --- the report -------------------------------------------------------------------

@dataclass(frozen=True)
class FrameComparison:
    """Recorded and replayed detections of one frame.

    Attributes
    ----------
    index : int
    time_s : float
    recorded_detections, replayed_detections : int
    recorded_alarms, replayed_alarms : int
        Detections in the clearance that are not known objects.
    recorded_nearest_alarm_m, replayed_nearest_alarm_m : float or None
        Distance from the train's front to the nearest alarm.
    same_detections : bool
        Every detection the same (box, label, verdict, points).
    same_alarms : bool
        Same alarm count and nearest alarm (to :data:`ALARM_TOLERANCE_M`).
    """

    index: int
    time_s: float
    recorded_detections: int
    replayed_detections: int
    recorded_alarms: int
    replayed_alarms: int
    recorded_nearest_alarm_m: float | None
    replayed_nearest_alarm_m: float | None
    same_detections: bool
    same_alarms: bool

    def to_json(self) -> dict:
        return dict(self.__dict__)


def _alarms(range_items) -> tuple[int, float | None]:
    distances = [float(r["distance_m"]) for r in range_items if r["in_clearance"]]
    return len(distances), (min(distances) if distances else None)


def _first_stop(decisions: Sequence[Mapping]) -> Mapping | None:
    return next((d for d in decisions if d["emergency_brake"] or d["target_speed_mps"] == 0.0), None)


def _describe_stop(decisions: Sequence[Mapping]) -> str:
    stop = _first_stop(decisions)
    if stop is None:
        return "no stop"
    kind = "emergency brake" if stop["emergency_brake"] else "stop (target 0)"
    return f"{kind} at t = {stop['time_s']:.3f} s"


def _fmt_alarms(count: int, nearest: float | None) -> str:
    if not count:
        return "no alarm"
    return f"{count} alarm{'s' if count != 1 else ''}, nearest {nearest:.2f} m ahead"


@dataclass(frozen=True)
class ReplayReport:
    """What :func:`replay` found (:meth:`to_json` is the ``--out`` file).

    Attributes
    ----------
    recording : str
    case_id : str
    recorded_detector, detector, policy : str
    frames : tuple of FrameComparison
    recorded_decisions, replayed_decisions : tuple of dict
        The recorded policy decisions, and the policy's decisions on the new detections.
    policy_reproduces_recording : bool
        The policy on the *recorded* detections gives the recorded decisions (self-check).
    first_decision_difference : dict or None
        ``{"index", "recorded", "replayed"}`` of the first decision that differs.
    notes : tuple of str
    """

    recording: str
    case_id: str
    recorded_detector: str
    detector: str
    policy: str
    frames: tuple
    recorded_decisions: tuple
    replayed_decisions: tuple
    policy_reproduces_recording: bool
    first_decision_difference: dict | None
    notes: tuple = field(default=())

    @property
    def first_alarm_difference(self) -> FrameComparison | None:
        """The first frame whose alarms differ."""
        return next((f for f in self.frames if not f.same_alarms), None)

    @property
    def first_detection_difference(self) -> FrameComparison | None:
        """The first frame whose detections differ in any way."""
        return next((f for f in self.frames if not f.same_detections), None)

    @property
    def alarms_differ(self) -> bool:
        return self.first_alarm_difference is not None

    @property
    def detections_differ(self) -> bool:
        return self.first_detection_difference is not None

    @property
    def decisions_differ(self) -> bool:
        return self.first_decision_difference is not None

    @property
    def differs(self) -> bool:
        """Alarms or policy decisions differ (the exit status of ``railcert replay``)."""
        return self.alarms_differ or self.decisions_differ

    @property
    def exit_code(self) -> int:
        return 1 if self.differs else 0

    def summary(self) -> str:
        """One line: what was replayed and where it first differs."""
        head = (f"{Path(self.recording).name}: case {self.case_id}, {len(self.frames)} frames, detector "
                f"{self.detector!r} (recorded {self.recorded_detector!r}), policy {self.policy!r}")
        if not self.differs:
            extra = "" if not self.detections_differ else (
                f"; detections differ without changing an alarm from frame {self.first_detection_difference.index}")
            return f"{head}: same alarms and decisions{extra}"
        parts = []
        first = self.first_alarm_difference
        if first is not None:
            parts.append(f"alarms differ from frame {first.index} (t = {first.time_s:.3f} s): recorded "
                         f"{_fmt_alarms(first.recorded_alarms, first.recorded_nearest_alarm_m)}, replayed "
                         f"{_fmt_alarms(first.replayed_alarms, first.replayed_nearest_alarm_m)}")
        if self.decisions_differ:
            parts.append(f"decisions differ: recorded {_describe_stop(self.recorded_decisions)}, with the new "
                         f"detections {_describe_stop(self.replayed_decisions)} (on the recorded train state)")
        else:
            parts.append("the policy's decisions are the same")
        return f"{head}: " + "; ".join(parts)

    def to_json(self) -> dict:
        first_alarm = self.first_alarm_difference
        first_detection = self.first_detection_difference
        return {
            "recording": self.recording, "case_id": self.case_id, "recorded_detector": self.recorded_detector,
            "detector": self.detector, "policy": self.policy, "differs": self.differs,
            "alarms_differ": self.alarms_differ, "detections_differ": self.detections_differ,
            "decisions_differ": self.decisions_differ,
            "first_alarm_difference": None if first_alarm is None else first_alarm.to_json(),
            "first_detection_difference": None if first_detection is None else first_detection.to_json(),
            "first_decision_difference": self.first_decision_difference,
            "policy_reproduces_recording": self.policy_reproduces_recording,
            "recorded_decisions": list(self.recorded_decisions), "replayed_decisions": list(self.replayed_decisions),
            "frames": [f.to_json() for f in self.frames], "summary": self.summary(), "notes": list(self.notes),
        }


_PHYSICS_NOTE = ("The train state is the recorded one: it followed from the recorded decisions. Replay cannot "
                 "re-run the physics with another history, so after the first different decision the replayed "
                 "frames and decisions are what the new detector would report had the train moved as recorded; "
                 "replay ends where the recording ends. Run the case with the detector for its own outcome.")


def _case_knowledge(recording: Recording, scenario):
    """World knowledge and policy context of the recorded case, rebuilt from its scenario file."""
    info = recording.info
    path = scenario if scenario is not None else info.get("scenario")
    if path is None or not Path(path).is_file():
        raise ReplayError(f"{recording.path}: replay rebuilds the track from the case's scenario file, "
                          f"{info.get('scenario')!r}, which is not there; pass it with --scenario FILE")
    spec = load_scenario(str(path))
    recorded = [f["sha256"] for f in info.get("scenario_files", [])]
    current = [sha256_file(f) for f in spec.files]
    if recorded and recorded != current:
        raise ReplayError(f"{path}: the scenario files differ from those the recording was made from "
                          f"(SHA-256 {current} != recorded {recorded}); the track and clearance may differ, so "
                          "replay with the scenario as it was")
    case = find_case(expand(spec), info["case_id"])
    world = build_case_world(spec, case)
    knowledge = TrackKnowledge.from_world(world)
    return world, knowledge, loop_policy_context(world, knowledge)


def replay(path: str | Path, detector: str, *, scenario: str | Path | None = None,
           policy: str | None = None) -> ReplayReport:
    """Feed a recording's frames to ``detector`` and compare its alarms and the policy's decisions.

    Parameters
    ----------
    path : path-like
        A recording of :mod:`railcert.harness.loop.record`.
    detector : str
        A registered detector name (:func:`railcert.detectors.api.load_detector`).
    scenario : path-like or None, keyword-only
        The case's scenario file (default: the path the recording names).
    policy : str or None, keyword-only
        The policy to decide on the new detections (default: the recorded one).

    Returns
    -------
    ReplayReport

    Raises
    ------
    ReplayError
        Not a recording, or the scenario is missing or changed.
    railcert.detectors.api.DetectorError
        Unknown detector, or it returns something that is not a Detection.
    """
    recording = open_recording(path)
    info = recording.info
    run_detector = load_detector(detector)
    _, knowledge, context = _case_knowledge(recording, scenario)
    policy_name = policy or info["policy"]
    comparisons, recorded_frames, replayed_frames = [], [], []
    for frame in iter_recorded_frames(recording):
        inp = DetectorInput(time_s=frame.time_s, frames=frame.frames, train_pose=frame.train_pose,
                            train_s_m=frame.train_s_m, speed_mps=frame.speed_mps, track=knowledge)
        found = checked_detections(run_detector, inp, detector_name=detector)
        new = [detection_json(d) for d in found]
        new_ranges = range_detections(found, knowledge, frame.front_s_m)
        new_range_json = [{"distance_m": r.distance_m, "in_clearance": r.in_clearance} for r in new_ranges]
        rec_count, rec_nearest = _alarms(frame.range_detections)
        new_count, new_nearest = _alarms(new_range_json)
        same_alarms = rec_count == new_count and (
            (rec_nearest is None and new_nearest is None)
            or (rec_nearest is not None and new_nearest is not None
                and abs(rec_nearest - new_nearest) <= ALARM_TOLERANCE_M))
        comparisons.append(FrameComparison(frame.index, frame.time_s, len(frame.detections), len(new), rec_count,
                                           new_count, rec_nearest, new_nearest,
                                           json.dumps(new, sort_keys=True) == json.dumps(frame.detections,
                                                                                         sort_keys=True),
                                           same_alarms))
        recorded_frames.append((frame.time_s, frame.front_s_m,
                                [RangeDetection(r["distance_m"], in_clearance=r["in_clearance"], label=r["label"],
                                                confidence=r["confidence"]) for r in frame.range_detections]))
        replayed_frames.append((frame.time_s, frame.front_s_m, new_ranges))
    options = dict(step_s=float(info["step_s"]), detector_latency_s=float(info["detector_latency_s"]),
                   obstacle_s_m=info.get("obstacle_s_m"))
    check = replay_policy(load_policy(info["policy"], context), recording.states, recorded_frames, **options)
    replayed = replay_policy(load_policy(policy_name, context), recording.states, replayed_frames, **options)
    recorded_decisions = [{k: d[k] for k in ("time_s", "target_speed_mps", "emergency_brake", "horn", "reason",
                                             "obstacle_s_m", "false_alarm")} for d in recording.decisions]
    reproduces = _first_decision_difference(recorded_decisions, check) is None
    notes = [_PHYSICS_NOTE]
    if not reproduces:
        notes.append(f"The policy {info['policy']!r} on the recorded detections does not reproduce the recorded "
                     "decisions: its replay is not reliable (does it use inputs other than PolicyInput?).")
    if len(comparisons) != recording.frame_count:
        notes.append(f"{len(comparisons)} frames read of {recording.frame_count} in the summary")
    return ReplayReport(recording=str(recording.path), case_id=str(info["case_id"]),
                        recorded_detector=str(info["detector"]), detector=detector, policy=policy_name,
                        frames=tuple(comparisons), recorded_decisions=tuple(recorded_decisions),
                        replayed_decisions=tuple(replayed), policy_reproduces_recording=reproduces,
                        first_decision_difference=_first_decision_difference(recorded_decisions, replayed),
                        notes=tuple(notes))
