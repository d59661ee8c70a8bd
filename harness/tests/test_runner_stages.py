"""The runner's typed stages: a case resolved once, the open loop's schedule as ordered events."""

import heapq
import pathlib

from railcert.harness.expand import ResolvedCase, expand, resolve_case
from railcert.harness.runner import Event, EventKind, schedule
from railcert.harness.scenario import load_scenario

ROOT = pathlib.Path(__file__).resolve().parents[2]
GOLDEN_FAILURES = ROOT / "tests" / "golden" / "scenarios" / "failures.yaml"


def test_a_resolved_case_is_the_scenario_resolved_for_its_axis_values():
    spec = load_scenario(str(GOLDEN_FAILURES))
    case = expand(spec)[0]
    resolved = resolve_case(spec, case)
    again = spec.resolve(case.axis_indices)
    assert isinstance(resolved, ResolvedCase)
    assert resolved.world == again.world and resolved.expect == tuple(again.expect)
    assert (resolved.case_id, resolved.seed, resolved.requirements) == (case.case_id, case.seed, case.requirements)


def test_the_schedule_runs_lidar_frames_at_their_ends_and_camera_exposures_first_at_equal_times():
    events = schedule({"b": 10.0, "a": 20.0}, 0.2, camera_times_s=[0.1], camera="cam")
    assert [(round(e.time_s, 9), e.kind, e.sensor) for e in events] == [
        (0.05, EventKind.LIDAR_COMPLETE, "a"),
        (0.1, EventKind.CAMERA_EXPOSURE, "cam"),
        (0.1, EventKind.LIDAR_COMPLETE, "a"),
        (0.1, EventKind.LIDAR_COMPLETE, "b"),
        (0.15, EventKind.LIDAR_COMPLETE, "a"),
        (0.2, EventKind.LIDAR_COMPLETE, "a"),
        (0.2, EventKind.LIDAR_COMPLETE, "b"),
    ]
    assert [e.start_s for e in events if e.sensor == "b"] == [0.0, 0.1]


def test_deliveries_of_equal_time_keep_their_order_of_completion_and_never_compare_frames():
    class Unorderable:
        def __lt__(self, other):
            raise AssertionError("frames are never compared")

    queue = [Event(0.3, EventKind.LIDAR_DELIVERY, "a", 0.2, sequence=2, frame=Unorderable()),
             Event(0.3, EventKind.LIDAR_DELIVERY, "a", 0.2, sequence=1, frame=Unorderable()),
             Event(0.3, EventKind.CAMERA_DELIVERY, "cam", 0.25, sequence=3, frame=Unorderable()),
             Event(0.3, EventKind.LIDAR_COMPLETE, "a", 0.2)]
    heapq.heapify(queue)
    order = [heapq.heappop(queue) for _ in range(len(queue))]
    assert [(e.kind, e.sequence) for e in order] == [(EventKind.LIDAR_COMPLETE, 0), (EventKind.CAMERA_DELIVERY, 3),
                                                     (EventKind.LIDAR_DELIVERY, 1), (EventKind.LIDAR_DELIVERY, 2)]
