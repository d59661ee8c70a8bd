"""Running the points of a search as normal cases of a run directory.

Each point the search tries is pinned as ``DIR/points/<case id>.yaml`` (it
``extends:`` the original, :func:`railcert.harness.search.space.pinned_scenario`),
loaded and validated like any scenario file, and run by the campaign's case
path: :func:`railcert.harness.caserun.compute_case` in a worker of the chosen
executor (crash isolation, time-out, one retry in a fresh worker), its sealed
record in ``DIR/cases/<case id>.json``.  A point whose intact record is
already there (a resumed search, or a point tried twice) is not run again.

The pinned files lie in the run directory, the original elsewhere: the
scenario root of the points is the folder that holds both (the original's
scenario root and the run directory), and every replay command names it.
"""

from __future__ import annotations

import os
import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from railcert.harness.campaign import CASE_MEMORY_BYTES, default_case_timeout_s
from railcert.harness.caserun import (CRASH_INFRASTRUCTURE, compute_case, infrastructure_record, init_worker,
                                      read_case_record, store_case, write_case_record)
from railcert.harness.executor import Resources, Task, cores_per_worker, describe_exit
from railcert.harness.executors import open_executor
from railcert.harness.expand import Case, expand
from railcert.harness.rundir import CaseRecordError, RunWriteError, write_file
from railcert.harness.scenario import ScenarioSpec, load_scenario
from railcert.harness.scenario.includes import display_path
from railcert.harness.search.space import pinned_scenario

__all__ = ["PointRunner", "replay_point", "pin_point"]


def pin_point(spec: ScenarioSpec, point_id: str, values: Mapping[str, Any], target: Path, *, repeats: int,
              scenario_root: str) -> tuple[ScenarioSpec, list[Case]]:
    """Write the pinned file of a point of ``spec`` at ``target`` (unless it holds that text) and load it.

    Returns its spec and cases (``repeats`` repeats; the first has the point's case id ``point_id``).
    ``scenario_root`` must hold ``target`` and the original.
    """
    text = pinned_scenario(spec, values, target, repeats=repeats, comment=(f"railcert search: a point of {spec.path}",))
    if not target.exists() or target.read_text() != text:
        write_file(target, text.encode())
    pinned = load_scenario(display_path(str(target)), max_cases=spec.max_cases, scenario_root=scenario_root,
                           max_texture_mpixel=spec.max_texture_mpixel)
    cases = expand(pinned)
    if cases[0].case_id != point_id:
        raise AssertionError(f"{target}: its first case is {cases[0].case_id}, the point is {point_id}")
    return pinned, cases


def replay_point(pinned: str, case_id: str, *, scenario_root: str, engine: str, detector: str) -> str:
    """The one command that replays a searched point (into its own directory)."""
    return (f"railcert run {shlex.quote(pinned)} --scenario-root {shlex.quote(display_path(scenario_root))} "
            f"--cases {case_id} --engine {engine} --detector {shlex.quote(detector)} --workers 1 "
            f"--out {shlex.quote(f'runs/replay-{case_id}')}")


@dataclass
class PointRunner:
    """Runs points of ``spec`` into the run directory ``out`` (locked by the caller) and keeps their cases."""

    spec: ScenarioSpec
    out: Path
    engine: str
    detector: str
    executor: str = "process"
    address: str | None = None
    case_timeout_s: float | None = None
    in_process: bool = False   #: run each case in this process (no worker start; no crash isolation either)
    repeats: int = 1           #: repeats every pinned file holds (the most any point is run with)
    note: Callable[[str], None] = lambda text: print(f"railcert: {text}", file=sys.stderr)
    cases: dict[str, Case] = field(default_factory=dict)   #: every case run or reused, by id, in order
    pinned: dict[str, str] = field(default_factory=dict)   #: case id -> its pinned file (display path)
    specs: dict[str, ScenarioSpec] = field(default_factory=dict)  #: case id -> the spec of its pinned file
    ran: int = 0                                            #: cases run by this process (not reused)

    @property
    def scenario_root(self) -> str:
        """The folder that holds the original's scenario root and the run directory."""
        return os.path.commonpath([self.spec.scenario_root, os.path.realpath(self.out)])

    def pin(self, point_id: str, values: Mapping[str, Any], *, repeats: int) -> tuple[ScenarioSpec, list[Case]]:
        """Write ``points/<point_id>.yaml`` for ``values`` and load it; returns its spec and cases (repeats)."""
        return pin_point(self.spec, point_id, values, self.out / "points" / f"{point_id}.yaml", repeats=repeats,
                         scenario_root=self.scenario_root)

    def record(self, case_id: str) -> dict | None:
        """The intact record of ``case_id`` in the run directory (None: none, damaged, or an infrastructure crash)."""
        path = self.out / "cases" / f"{case_id}.json"
        if not path.exists():
            return None
        try:
            record = read_case_record(path)
        except CaseRecordError as error:
            os.replace(path, path.with_name(path.name + ".rejected"))
            self.note(f"{error}; kept as {path.name}.rejected, the case runs again")
            return None
        return None if record.get("crash") == CRASH_INFRASTRUCTURE else record

    def run(self, point_id: str, values: Mapping[str, Any], *, repeats: int = 1) -> list[dict]:
        """The records of the first ``repeats`` repeats of a point, running those without one."""
        if repeats > self.repeats:
            raise ValueError(f"repeats={repeats}: the pinned files hold {self.repeats}")
        spec, cases = self.pin(point_id, values, repeats=self.repeats)
        chosen = cases[:repeats]
        records: dict[str, dict] = {}
        todo = []
        for case in chosen:
            self.cases[case.case_id] = case
            self.pinned[case.case_id] = spec.path
            self.specs[case.case_id] = spec
            found = self.record(case.case_id)
            if found is None:
                todo.append(case)
            else:
                records[case.case_id] = found
        if todo:
            records.update(self._compute(spec, todo))
        return [records[case.case_id] for case in chosen]

    def _compute(self, spec: ScenarioSpec, todo: list[Case]) -> dict[str, dict]:
        """Run ``todo`` (cases of the pinned ``spec``) in workers; each sealed record written as it finishes."""
        if self.in_process:
            records = {}
            for case in todo:
                result = compute_case(spec.path, spec.max_cases, case.case_id, self.engine, self.detector, False,
                                      self.scenario_root)
                store_case(self.out, case.case_id, result)
                records[case.case_id] = result.record
                self.ran += 1
            return records
        threads = cores_per_worker(len(todo))
        tasks = [Task(case.case_id, (spec.path, spec.max_cases, case.case_id, self.engine, self.detector, False,
                                     self.scenario_root),
                      float(self.case_timeout_s) if self.case_timeout_s is not None else default_case_timeout_s(spec, case),
                      Resources(cpus=threads, memory_bytes=CASE_MEMORY_BYTES))
                 for case in todo]
        by_id = {case.case_id: case for case in todo}

        def retrying(case_id: str, exitcode: int | None) -> None:
            died = describe_exit(exitcode) if exitcode is not None else "lost"
            self.note(f"case {case_id}: its worker died ({died}); running it again in a fresh worker")

        records = {}
        with open_executor(self.executor, compute_case, workers=len(todo), initializer=init_worker,
                           initargs=(threads,), on_retry=retrying, address=self.address) as pool:
            for outcome in pool.map(tasks):
                case = by_id[outcome.key]
                if outcome.status == "done":
                    result = outcome.value.record
                    store_case(self.out, case.case_id, outcome.value)
                elif outcome.status == "raised" and isinstance(outcome.error, RunWriteError):
                    raise outcome.error
                else:
                    result = infrastructure_record(spec, case, outcome, engine=self.engine, detector=self.detector)
                    write_case_record(self.out, case.case_id, result)
                records[case.case_id] = result
                self.ran += 1
        return records
