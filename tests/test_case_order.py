"""Campaigns submit their cases the most expensive first (issue 15), and the order changes no result byte.

The cost is the frames a case is expected to simulate (railcert.harness.caserun.expected_case_cost: the
expected duration over each sensor's period), known from the resolved world spec without building it.
"""

from __future__ import annotations

import dataclasses
import pathlib

import pytest

import railcert
from railcert.harness import campaign
from railcert.harness.caserun import default_timeout_of, expected_case_cost, expected_case_duration_s
from railcert.harness.executor import Resources
from railcert.harness.testing import FOUR_CASES_SCENARIO, write_scenario

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _tasks(spec, cases):
    return campaign._case_tasks(spec, list(cases), max_cases=10_000, engine="open3d", detector="reference",
                                record=False, case_timeout_s=None, resources=Resources(cpus=1))


def test_the_person_campaign_starts_with_its_slowest_trains():
    spec = railcert.load_scenario(ROOT / "scenarios" / "person_on_track.yaml")
    cases = [case for case in railcert.expand(spec) if case.repeat == 0]  # the README's 135-case job
    worlds = {case.case_id: spec.resolve(case.axis_indices).world for case in cases}
    # the person 60 m ahead of the train's start, one 10 Hz HDL-64E: 60 m / (10 km/h) = 21.6 s, 217 frames
    by_speed = {round(w.train.speed_mps * 3.6): w for w in worlds.values()}
    assert expected_case_duration_s(by_speed[10]) == pytest.approx(60.0 / (10 / 3.6))
    assert expected_case_cost(by_speed[10]) == 10.0 * 217 and expected_case_cost(by_speed[50]) == 10.0 * 44
    tasks = _tasks(spec, cases)
    speeds = [round(worlds[task.key].train.speed_mps * 3.6) for task in tasks]
    assert speeds == sorted(speeds) and speeds[0] == 10 and speeds[-1] == 50
    # equal costs keep the case order; the timeouts are the default ones, whatever the order
    position = {case.case_id: i for i, case in enumerate(cases)}
    for a, b in zip(tasks, tasks[1:]):
        if speeds[tasks.index(a)] == speeds[tasks.index(b)]:
            assert position[a.key] < position[b.key]
    assert all(task.timeout_s == default_timeout_of(worlds[task.key]) for task in tasks)


def test_expected_durations_follow_the_runner_without_building_the_world():
    spec = railcert.load_scenario(ROOT / "scenarios" / "person_on_track.yaml")
    world = spec.resolve(railcert.expand(spec)[0].axis_indices).world
    assert expected_case_duration_s(dataclasses.replace(world, duration_s=0.3)) == 0.3
    standing = dataclasses.replace(world, train=dataclasses.replace(world.train, speed_mps=0.0))
    assert expected_case_duration_s(standing) == 1.0  # the runner's STANDSTILL_DURATION_S
    empty = dataclasses.replace(world, objects=())
    assert expected_case_duration_s(empty) == pytest.approx(100.0 / world.train.speed_mps)
    looped = dataclasses.replace(world, loop=dataclasses.replace(world.loop, enabled=True))
    assert expected_case_duration_s(looped) == pytest.approx(2.0 * 60.0 / world.train.speed_mps + 10.0)


def test_results_are_the_same_bytes_in_the_old_order_and_longest_first(tmp_path, monkeypatch):
    path = tmp_path / "ordered.yaml"
    write_scenario(path, FOUR_CASES_SCENARIO)
    submitted = {}
    case_tasks = campaign._case_tasks

    def recording(spec, todo, **options):
        tasks = case_tasks(spec, todo, **options)
        speed = {case.case_id: spec.resolve(case.axis_indices).world.train.speed_mps * 3.6 for case in todo}
        submitted[run] = [speed[task.key] for task in tasks]
        return tasks

    monkeypatch.setattr(campaign, "_case_tasks", recording)
    for run in ("longest-first", "case-order"):
        if run == "case-order":  # before issue 15 every case of a moving train had the same bound: case order
            monkeypatch.setattr(campaign, "expected_case_cost", lambda world: 0.0)
        campaign.run_campaign(str(path), out_dir=tmp_path / run, workers=1, engine="open3d", progress=None,
                              write_report=False)
    assert submitted["case-order"] == pytest.approx([72, 72, 36, 36])
    assert submitted["longest-first"] == pytest.approx([36, 36, 72, 72])
    for name in ("results.parquet", "cases.parquet"):
        assert (tmp_path / "longest-first" / name).read_bytes() == (tmp_path / "case-order" / name).read_bytes()
    records = sorted(p.name for p in (tmp_path / "case-order" / "cases").glob("*.json"))
    assert records == sorted(p.name for p in (tmp_path / "longest-first" / "cases").glob("*.json"))
    assert len(records) == 4
