"""An open-loop case's LiDAR frames simulated ahead, in batches (issue 15), give the case's results unchanged.

``railcert.harness.runner._OpenLoop`` simulates up to ``FRAME_BATCH`` of a
sensor's next frames in one :func:`railcert.harness.scan.scan_case_batch`;
the frames it skips (a dead or frozen sensor) are never simulated, and every
result column is what the case gives frame by frame (``FRAME_BATCH = 1``).
"""

import pathlib
import shutil
import textwrap

import pytest

from railcert.harness import runner
from railcert.harness.expand import expand
from railcert.harness.scenario import load_scenario

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCENARIO = """
railcert: 1
campaign: frames-ahead
extends: BRANCH_LINE
requirements:
  REQ-1: The person is detected before the braking point.
world:
  train: {speed_kmh: 36}
  duration_s: 4.0
  failures:
    - {sensor: roof_lidar, mode: dead, start_s: 0.75, duration_s: 0.5}
    - {sensor: roof_lidar, mode: frozen, start_s: 2.05, duration_s: 0.4}
    - {sensor: roof_lidar, mode: dropped_frames, probability: 0.3, start_s: 2.8}
  objects:
    - {name: person, kind: person, height_m: 1.7, posture: standing, at: {s_m: 60, lateral_m: 0.0}MOTION}
expect:
  - {requirement: REQ-1, rule: detected_before_braking_point}
"""


@pytest.mark.parametrize("motion", ["", ", motion: {lateral_mps: 0.4}"], ids=["standing", "crossing"])
def test_frames_simulated_ahead_give_the_frame_by_frame_results(tmp_path, monkeypatch, motion):
    # a crossing person's poses enter each batch's kernels at every frame's blocks (velodyne_fast)
    path = tmp_path / "ahead.yaml"
    shutil.copy(ROOT / "scenarios" / "common" / "branch_line.yaml", tmp_path / "branch_line.yaml")
    path.write_text(textwrap.dedent(SCENARIO.replace("BRANCH_LINE", "branch_line.yaml").replace("MOTION", motion)
                                    ).lstrip("\n"), encoding="utf-8")
    spec = load_scenario(path)
    case = expand(spec)[0]
    scanned: list[list[float]] = []
    batch_size = runner.FRAME_BATCH
    original = runner.scan_case_batch

    def counting(*args, **kwargs):
        scanned.append(list(kwargs["times_s"]))
        return original(*args, **kwargs)

    monkeypatch.setattr(runner, "scan_case_batch", counting)
    ahead = runner.run_case(spec, case, engine_name="mitsuba", want_artefact=False)
    batched = scanned[:]
    monkeypatch.setattr(runner, "FRAME_BATCH", 1)
    one_by_one = runner.run_case(spec, case, engine_name="mitsuba", want_artefact=False)
    assert runner.result_row(spec, case, ahead, None, replay="-") == runner.result_row(spec, case, one_by_one,
                                                                                     None, replay="-")
    assert ahead.frames == one_by_one.frames < 40  # 40 frames end within 4 s; the dead and dropped ones never arrive
    assert max(len(times) for times in batched) == batch_size > 1
    assert [len(times) for times in batched] == [16, 15]
    # dead from 0.75 s for 0.5 s (frames completing at 0.8 .. 1.2 s), frozen from 2.05 s for 0.4 s (2.1 .. 2.4 s):
    # those frames are never simulated, every other frame once
    skipped = [0.7, 0.8, 0.9, 1.0, 1.1, 2.0, 2.1, 2.2, 2.3]
    starts = [round(0.1 * k, 1) for k in range(40)]
    assert sorted(round(t, 1) for times in batched for t in times) == [t for t in starts if t not in skipped]
    assert ahead.score.first_detection_s is not None
