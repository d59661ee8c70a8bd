"""railcert search: continuous ranges, Hypothesis falsification, shrinking to the boundary, pinned found files."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from hypothesis import given, strategies as st

from railcert.detectors.api import DETECTORS, Detection, register_detector
from railcert.harness import outcomes
from railcert.harness.caserun import run_one
from railcert.harness.cli import main
from railcert.harness.errors import ExpansionError, ParameterError
from railcert.harness.expand import expand
from railcert.harness.scenario import load_scenario
from railcert.harness.scenario.spec import Axis, ContinuousRange
from railcert.harness.search import SearchInputError, search
from railcert.harness.search.space import Dimension
from railcert.harness.testing import toy_distribution, write_scenario

#: The synthetic detector raises an alarm on nothing exactly above this speed: REQ-1 (no false alarm) fails there.
LIMIT_KMH = 30.0


def alarm_above_limit(inp):
    if inp.speed_mps * 3.6 > LIMIT_KMH + 1e-9:
        return [Detection(centre_m=(1.0, 0.0, 0.5), size_m=(0.5, 0.5, 0.5), in_clearance=True)]
    return []


if "test-alarm-above-30" not in DETECTORS.names():
    register_detector("test-alarm-above-30", alarm_above_limit)

TOY = """
    railcert: 1
    campaign: toy-search
    extends: common/branch_line.yaml
    requirements:
      REQ-1: Nothing outside the clearance raises an alarm.
    parameters: {{speed_kmh: 18, posture: standing}}
    vary:
      speed_kmh: {speed}
      posture: [standing, lying]
    {extra}
    world:
      train: {{speed_kmh: "${{speed_kmh}}"}}
      sensors:
        roof_lidar: {{sector_deg: [-20, 20]}}
      duration_s: 0.2
      objects:
        - {{name: person, kind: person, height_m: 1.7, posture: "${{posture}}", at: {{s_m: 60, lateral_m: 4.0}}}}
    expect:
      - {{requirement: REQ-1, rule: no_false_alarm}}
"""


def toy(tmp_path, speed="{from: 10, to: 50, resolution: 0.5}", extra="", name="toy.yaml"):
    extra = extra.replace("\n", "\n    ")  # the template's own indentation, removed by dedent
    return write_scenario(tmp_path / "scenarios" / name, textwrap.dedent(TOY.format(speed=speed, extra=extra)))


# --- the scenario language ------------------------------------------------------

def test_continuous_range_grid():
    linear = ContinuousRange(10.0, 50.0)
    assert linear.step == 0.01 and linear.steps == 4000
    assert linear.value(0) == 10.0 and linear.value(2050) == 30.5 and linear.value(4000) == 50.0
    assert linear.index(30.5) == 2050
    log = ContinuousRange(1.0, 1000.0, log=True)
    assert log.value(0) == 1.0 and log.value(500) == pytest.approx(31.6228) and log.value(log.steps) == 1000.0
    integral = ContinuousRange(0, 7, resolution=2, integral=True)
    assert [integral.value(i) for i in range(integral.steps + 1)] == [0, 2, 4, 6, 7]


@pytest.mark.parametrize("speed, message", [
    ("{from: 50, to: 10}", "vary.speed_kmh.to=10: must be > from=50 (a continuous range needs from < to; "
                           "a single value is a list, [50])"),
    ("{from: 0, to: 50, log: true}", "vary.speed_kmh.from=0: must be > 0 with log: true (a log range steps by "
                                     "factors; use a linear range {from, to} to include 0 or negative values)"),
    ("{from: 10, to: 50, log: yes}", "vary.speed_kmh.log='yes': expected true or false"),
    ("{from: 10, to: 50, resolution: 60}", "vary.speed_kmh.resolution=60: must be > 0 and ≤ to - from = 40"),
    ("{from: 10, too: 50}", "vary.speed_kmh.too: unknown key 'too'; did you mean 'to'? A range is {from, to, step} "
                            "(enumerated) or {from, to} / {from, to, log: true} (searched)"),
])
def test_bad_continuous_ranges_are_located_errors(tmp_path, speed, message):
    path = toy(tmp_path, speed)
    with pytest.raises(ParameterError) as caught:
        load_scenario(path)
    assert any(str(issue).endswith(message) and str(issue).startswith(f"{path}:9:") for issue in caught.value.issues), \
        str(caught.value)


def test_ordinary_expansion_refuses_a_continuous_axis(tmp_path):
    spec = load_scenario(toy(tmp_path))
    with pytest.raises(ExpansionError) as caught:
        expand(spec)
    assert str(caught.value) == (
        f"{spec.path}:9:3: vary.speed_kmh: is a continuous range {{from: 10, to: 50, resolution 0.5}}: it is "
        f"searched, not enumerated; run 'railcert search {spec.path} --requirement REQ --budget N', or give it a "
        "step ({from, to, step}) to expand it")


@given(size=st.integers(1, 40), towards=st.integers(0, 39))
def test_simplicity_ranks_are_a_bijection_starting_at_shrink_towards(size, towards):
    dim = Dimension(Axis("x", tuple(range(size)), (), ()), size, min(towards, size - 1))
    order = [dim.index_of_rank(rank) for rank in range(size)]
    assert sorted(order) == list(range(size)) and order[0] == dim.towards
    assert [dim.rank_of_index(index) for index in order] == list(range(size))
    distances = [abs(index - dim.towards) for index in order]
    assert distances == sorted(distances)  # nearer to shrink_towards is simpler


# --- the search -------------------------------------------------------------------

def _search(path, out, **options):
    return search(str(path), requirement="REQ-1", budget=options.pop("budget", 40), engine="open3d",
                  detector="test-alarm-above-30", out_dir=out, in_process=True, progress=None, write_report=False,
                  scenario_root=path.parent, **options)


def test_search_finds_the_speed_boundary_within_one_step_and_the_pinned_file_reproduces_it(tmp_path):
    path = toy(tmp_path)
    result = _search(path, tmp_path / "run", boundary="speed_kmh", boundary_repeats=2)
    assert result.exit_code == outcomes.EXIT_FAILED
    # shrunk to the simplest failing point: the lowest failing speed on the 0.5 km/h grid, the first posture
    assert result.minimal.values == {"speed_kmh": 30.5, "posture": "standing"}
    assert result.minimal.cause == "false_alarm"
    assert result.evaluations <= 40 and result.first_failure is not None
    assert (result.boundary.passing, result.boundary.failing) == (30.0, 30.5)
    assert (result.boundary.passing_failures, result.boundary.failing_failures, result.boundary.repeats) == (0, 2, 2)
    assert "failure probability ≤ 77.6 % at 95 % confidence (Clopper-Pearson)" in result.boundary.statement()
    found = result.found_file
    assert found == tmp_path / "scenarios" / "found" / f"REQ-1-{result.minimal.case_id}.yaml"
    text = found.read_text()
    assert "extends: ../toy.yaml" in text and "speed_kmh: [30.5]" in text
    assert f"--scenario-root scenarios --cases {result.minimal.case_id}" in result.replay or "--scenario-root" in result.replay
    # every tried point is a case of the run directory, replayable from its pinned file
    trace = [json.loads(line) for line in (tmp_path / "run" / "trace.jsonl").read_text().splitlines()]
    assert len({entry["case_id"] for entry in trace}) == len(trace)
    assert all((tmp_path / "run" / "cases" / f"{entry['case_id']}.json").exists() for entry in trace)
    assert all(entry["values"]["speed_kmh"] > LIMIT_KMH for entry in trace if entry["outcome"] == "failed")
    # the pinned file is a scenario like any other: its first case fails REQ-1 again
    spec = load_scenario(found, scenario_root=tmp_path / "scenarios")
    case = expand(spec)[0]
    assert case.case_id == result.minimal.case_id and case.params["speed_kmh"] == 30.5
    record = run_one(spec.path, spec.max_cases, case.case_id, "open3d", "test-alarm-above-30", str(tmp_path / "rep"),
                     scenario_root=str(tmp_path / "scenarios"))
    assert outcomes.row_outcome(record["row"], "REQ-1") == outcomes.FAILED


def test_a_second_search_on_the_same_directory_starts_from_its_database_and_cases(tmp_path):
    path = toy(tmp_path, "{from: 10, to: 50, resolution: 2}")
    first = _search(path, tmp_path / "run", budget=20)
    assert first.ran == first.evaluations and any((tmp_path / "run" / "hypothesis").iterdir())
    again = _search(path, tmp_path / "run", budget=20)
    assert again.ran == 0 and again.minimal.case_id == first.minimal.case_id  # every case read, none run again
    trace = [json.loads(line) for line in (tmp_path / "run" / "trace.jsonl").read_text().splitlines()]
    second = [entry for entry in trace if entry["session"] == 2]
    assert second[0]["case_id"] == first.minimal.case_id  # the database replays the failure first
    assert not any(entry["run"] for entry in second)


def test_constraints_are_never_tried(tmp_path):
    path = toy(tmp_path, "{from: 10, to: 50, resolution: 2}", extra="exclude:\n  - {posture: standing}")
    result = _search(path, tmp_path / "run", budget=20)
    trace = [json.loads(line) for line in (tmp_path / "run" / "trace.jsonl").read_text().splitlines()]
    assert trace and all(entry["values"]["posture"] == "lying" for entry in trace)
    assert result.minimal.values == {"speed_kmh": 32.0, "posture": "lying"}


def test_shrink_towards_prefers_the_named_value(tmp_path):
    path = toy(tmp_path, extra="expand: {search: {shrink_towards: {speed_kmh: 50, posture: lying}}}")
    result = _search(path, tmp_path / "run")
    assert result.minimal.values == {"speed_kmh": 50.0, "posture": "lying"}


# --- bad input: one located message, exit 2 -----------------------------------------

def _cli(capsys, *argv):
    status = main(["search", *map(str, argv), "--engine", "open3d", "--in-process", "--no-report",
                   "--detector", "test-alarm-above-30"])
    return status, capsys.readouterr().err.strip()


def test_bad_input_exits_2_with_one_located_message(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = toy(tmp_path).relative_to(tmp_path)
    assert _cli(capsys, path, "--requirement", "REQ-2", "--budget", "5") == (2, (
        f"{path}:1:1: --requirement=REQ-2: is not declared under requirements; did you mean 'REQ-1'? "
        "Requirements with expect rules: REQ-1"))
    assert _cli(capsys, path, "--requirement", "REQ-1", "--budget", "0") == (2, (
        f"{path}:1:1: --budget=0: must be ≥ 1: the most cases the search may run"))
    fixed = write_scenario(tmp_path / "scenarios" / "fixed.yaml", textwrap.dedent(TOY.format(
        speed="[18]", extra="")).replace("vary:\n  speed_kmh: [18]\n  posture: [standing, lying]\n", "")
    ).relative_to(tmp_path)
    assert _cli(capsys, fixed, "--requirement", "REQ-1", "--budget", "5") == (2, (
        f"{fixed}:1:1: vary: the file varies no parameter, so there is nothing to search (parameters: speed_kmh, "
        "posture); add an axis under vary:, e.g. speed_kmh: {from: 10, to: 50}"))
    nothing = toy(tmp_path, extra="exclude:\n  - {posture: [standing, lying]}", name="nothing.yaml").relative_to(tmp_path)
    assert _cli(capsys, nothing, "--requirement", "REQ-1", "--budget", "5") == (2, (
        f"{nothing}:1:1: the constraints exclude every case; nothing would run"))
    in_file = toy(tmp_path, extra="expand: {search: {requirement: REQ-9}}", name="in_file.yaml").relative_to(tmp_path)
    assert _cli(capsys, in_file, "--budget", "5") == (2, (
        f"{in_file}:11:32: expand.search.requirement='REQ-9': is not declared under requirements; did you mean "
        "'REQ-1'? Requirements with expect rules: REQ-1"))
    assert not (tmp_path / "runs").exists()  # nothing ran


# --- kill -9 and resume ---------------------------------------------------------------

def test_a_search_killed_with_sigkill_resumes_from_its_database_and_finished_cases(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    toy_distribution(site, "toy_speed", f"""
        from railcert.detectors.api import Detection

        def alarm_above(inp):
            if inp.speed_mps * 3.6 > {LIMIT_KMH} + 1e-9:
                return [Detection(centre_m=(1.0, 0.0, 0.5), size_m=(0.5, 0.5, 0.5), in_clearance=True)]
            return []
    """, "[railcert.detectors]\ntoy-alarm-above = toy_speed:alarm_above\n")
    path = toy(tmp_path)
    out = tmp_path / "run"
    command = [sys.executable, "-m", "railcert", "search", str(path), "--requirement", "REQ-1", "--budget", "40",
               "--engine", "open3d", "--detector", "toy-alarm-above", "--out", str(out), "--in-process",
               "--no-report"]
    env = {**os.environ, "PYTHONPATH": str(site)}
    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    trace = out / "trace.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not trace.exists() or len(trace.read_text().splitlines()) < 6):
        time.sleep(0.2)
    process.send_signal(signal.SIGKILL)
    process.wait()
    finished = len(list((out / "cases").glob("*.json")))
    assert finished >= 6
    resumed = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 1, resumed.stderr
    assert "minimal failing case" in resumed.stdout and "speed_kmh=30.5, posture='standing'" in resumed.stdout
    summary = json.loads((out / "search.json").read_text())
    assert summary["minimal"]["values"] == {"speed_kmh": 30.5, "posture": "standing"}
    # the cases finished before the kill were read, not run again
    assert "from the run directory" in resumed.stderr
