"""Campaign runner: every case of a scenario file, in worker processes, resumable, with the evidence.

A run writes one directory::

    DIR/.lock               who is running it (pid, host, since, command), held with flock for the whole run
    DIR/run.json            what this directory is a run of (checked on resume)
    DIR/cases.parquet       the expanded cases (written first)
    DIR/cases/<id>.json     one finished case each, sealed with the SHA-256 of its content, written atomically
    DIR/results.parquet     one row per case, in expansion order (see railcert.harness.runner.result_row)
    DIR/timings.parquet     where the time went, per case (kept apart: results are reproducible, timings not)
    DIR/junit.xml           one testcase per case (railcert.harness.junit)
    DIR/artefacts/<id>/     bird's-eye data of failing cases, closed-loop recordings; artefacts/fmu/ the FMU
    DIR/report.html         the report (railcert.reports.html), report.pdf with --pdf
    DIR/manifest.json       identity, scenario hashes, seeds, command, SHA-256 of every other file;
                            ``complete: true`` only once everything is written

Rerunning the same command on the same DIR after a crash or a kill runs only
the cases without a valid record: nothing is lost or duplicated.  A record
whose seal does not match (truncated, edited) is reported, kept as
``<id>.json.rejected`` and its case run again.  Cases always run in worker
processes, of the local process pool (:mod:`railcert.harness.executor`, the
default) or of another executor such as a Ray cluster
(:mod:`railcert.harness.executors`); workers return each case's record and
artefacts and the driver alone writes the directory.  The driver survives any
plug-in: a case whose detector raises -- anything, ``SystemExit`` and
``KeyboardInterrupt`` included -- is crashed (``crash: case``) with its
traceback and replay command; a worker that dies is replaced and its case
tried once more in a fresh worker before it is crashed (``crash:
infrastructure``, as is a case past its timeout); resume re-runs
infrastructure crashes only.  A second run on the same DIR is refused
naming the holder of the lock; a stale lock of a dead process is taken over
with a notice.  A full disk ends the run with exit 3 ("no space left on
device writing FILE") and leaves no manifest that claims completeness.
``results.parquet`` holds the same values for any worker count and on a rerun.
"""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence, TextIO

from railcert.detectors.api import DEFAULT_DETECTOR, load_detector
from railcert.harness import outcomes
from railcert.harness.caserun import (CASE_TIMEOUT_BASE_S, CASE_TIMEOUT_PER_CAMERA_FRAME_S,
                                      CASE_TIMEOUT_PER_LIDAR_FRAME_S, CRASH_CASE, CRASH_INFRASTRUCTURE, compute_case,
                                      default_timeout_of, expected_case_cost, infrastructure_record, read_case_record,
                                      replay_command, run_one, store_case, write_case_record)
from railcert.harness.caserun import init_worker as _init_worker  # the name harness/tests/test_determinism uses
from railcert.harness.errors import RailcertError
from railcert.harness.executor import ExecutorSettingError, Resources, Task, cores_per_worker, describe_exit
from railcert.harness.executors import DEFAULT_EXECUTOR, EXECUTORS, open_executor
from railcert.harness.expand import Case, expand, find_case, json_safe
from railcert.harness.fileio import sha256_file
from railcert.harness.determinism import determinism_info
from railcert.harness.history.reuse import RunInputs, take_from_history
from railcert.harness.identity import distribution_of_module, document_id, installed_version, run_identity
from railcert.harness.junit import junit_xml
from railcert.harness.labels import case_label
from railcert.harness.rundir import (CaseRecordError, RunDirectoryError, RunLock, RunWriteError, make_run_dir,
                                     write_file, writing)
from railcert.harness.results_schema import cases_schema, result_schema, table_from_rows, timings_schema
from railcert.harness.runner import preflight
from railcert.harness.scenario import DEFAULT_MAX_CASES, ScenarioSpec, load_scenario
from railcert.sensors.engines import default_engine_name, make_engine
from railcert.sensors.engines.mitsuba_engine import mitsuba_status
from railcert.sensors.rig import calibration_files_of

# run_one, replay_command, read_case_record, write_case_record and the CRASH_ kinds live in
# railcert.harness.caserun; they stay importable from here, where the pytest plugin, the bundle and the tests
# import them
__all__ = ["EXIT_OK", "EXIT_FAILED", "EXIT_INVALID", "EXIT_CRASHED", "CampaignSummary", "run_campaign",
           "select_cases", "RunDirectoryError", "RunWriteError", "prepare_run", "finish_run", "run_one",
           "replay_command", "default_case_timeout_s", "check_case_timeout_s", "read_case_record", "CRASH_CASE",
           "CRASH_INFRASTRUCTURE", "write_case_record", "CASE_MEMORY_BYTES", "case_resources"]

EXIT_OK, EXIT_FAILED, EXIT_INVALID, EXIT_CRASHED = (outcomes.EXIT_OK, outcomes.EXIT_FAILED, outcomes.EXIT_INVALID,
                                                    outcomes.EXIT_CRASHED)
#: Packages whose versions the manifest records.
_VERSIONED = ("railcert", "numpy", "scipy", "pyarrow", "pyyaml", "mitsuba", "drjit", "open3d", "jinja2", "matplotlib")


@dataclass(frozen=True)
class CampaignSummary:
    """What a run did; every count is a case outcome of :mod:`railcert.harness.outcomes`."""

    out_dir: Path
    total: int
    ran: int
    resumed: int
    passed: int
    failed: int
    crashed: int            #: crashed or not run: no outcome
    report: Path | None
    not_applicable: int = 0  #: cases to which no requirement applies (no evidence either way)
    reused: int = 0          #: cases taken from the history instead of simulated (``history=``)
    verdict: str = "INCOMPLETE"  #: railcert.harness.outcomes.run_verdict of the run
    exit_status: int = EXIT_CRASHED  #: railcert.harness.outcomes.exit_code of the run

    @property
    def exit_code(self) -> int:
        """0 every requirement met, 1 a requirement failed, 3 a case crashed (railcert.harness.outcomes)."""
        return self.exit_status


def select_cases(cases: Sequence[Case], *, case_ids: Sequence[str] | None = None, repeats: int | None = None,
                 limit: int | None = None) -> list:
    """The subset of ``cases`` a run asks for (ids or unique prefixes, first repeats, first N)."""
    cases = list(cases)
    if case_ids:
        wanted = {find_case(cases, selector).case_id for selector in case_ids}
        cases = [case for case in cases if case.case_id in wanted]
    if repeats is not None:
        cases = [case for case in cases if case.repeat < repeats]
    if limit is not None:
        cases = cases[:limit]
    return cases


def _versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in _VERSIONED:
        versions[name] = installed_version(name) or "not installed"
    return versions


def default_case_timeout_s(spec: ScenarioSpec, case: Case) -> float:
    """The default timeout of ``case``, in seconds (see :data:`railcert.harness.caserun.CASE_TIMEOUT_BASE_S`).

    ``BASE + PER_LIDAR_FRAME * sum(floor(T * rate_hz) + 1 over the LiDARs)
    + PER_CAMERA_FRAME * (floor(T / every_s) + 1 with world.track_detection)``,
    ``T`` = :func:`railcert.harness.caserun.longest_case_duration_s`.  A 0.3 s case with one 10 Hz LiDAR
    gets 300 + 10 * 4 = 340 s.
    """
    return default_timeout_of(spec.resolve(case.axis_indices).world)


class TimeoutSettingError(RailcertError):
    """``case_timeout_s`` is not a positive number of seconds."""


# --- the campaign ------------------------------------------------------------

class _Progress:
    def __init__(self, total: int, stream: TextIO | None):
        self.total, self.stream = total, stream
        self.done = self.failed = self.crashed = 0
        self.started = time.monotonic()
        self.last_line = 0.0
        self.tty = bool(stream is not None and hasattr(stream, "isatty") and stream.isatty())
        self.open_line = False  #: a tty bar line is drawn without its newline

    def note(self, text: str) -> None:
        """One line on the progress stream: a rejected record, a retried or timed-out case, a lock taken over."""
        if self.stream is None:
            return
        self.stream.write(("\n" if self.open_line else "") + f"railcert: {text}\n")
        self.open_line = False
        self.stream.flush()

    def update(self, row: dict) -> None:
        self.done += 1
        if row["error"] is not None:
            self.crashed += 1
        elif row["passed"] is False:
            self.failed += 1
        if self.stream is None:
            return
        now = time.monotonic()
        if not self.tty and self.done < self.total and now - self.last_line < 10.0:
            return
        self.last_line = now
        elapsed = now - self.started
        eta = elapsed / self.done * (self.total - self.done)
        width = 24
        filled = int(width * self.done / max(self.total, 1))
        line = (f"[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} cases, {self.failed} failed, "
                f"{self.crashed} crashed, ETA {int(eta // 60)}m{int(eta % 60):02d}s")
        self.stream.write(("\r" + line) if self.tty else line + "\n")
        self.open_line = self.tty
        if self.tty and self.done == self.total:
            self.stream.write("\n")
            self.open_line = False
        self.stream.flush()


def _finished_records(out: Path, cases, bar: _Progress) -> dict[str, dict]:
    """The records a resume keeps: sealed, intact, and not crashed through the infrastructure.

    A record that is empty, truncated or edited is reported (one line naming
    the file), kept beside as ``<id>.json.rejected`` for inspection, and its
    case runs again; so does a case whose worker died or timed out before.
    """
    done, again = {}, 0
    for case in cases:
        path = out / "cases" / f"{case.case_id}.json"
        if not path.exists():
            continue
        try:
            record = read_case_record(path)
        except CaseRecordError as error:
            rejected = path.with_name(path.name + ".rejected")
            with writing(rejected):
                os.replace(path, rejected)
            bar.note(f"{error}; kept as {rejected.name}, the case runs again")
            continue
        if record.get("crash") == CRASH_INFRASTRUCTURE:
            again += 1
            continue
        done[case.case_id] = record
    if again:
        bar.note(f"{again} case(s) that crashed through the infrastructure before (a lost worker, a timeout) "
                 "run again")
    return done


def _check_run_dir(out_dir: Path, identity: dict) -> None:
    make_run_dir(out_dir)  # a read-only or full directory is refused here, before any case runs
    path = out_dir / "run.json"
    if path.exists():
        try:
            existing = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RunDirectoryError(f"--out={out_dir}: its run.json cannot be read ({exc}), so it is not known what "
                                    "run this directory holds; use another --out directory, or delete this one to "
                                    "start again") from None
        if not isinstance(existing, dict):
            existing = {"run.json": existing}
        if existing != identity:
            changed = sorted(key for key in set(existing) | set(identity) if existing.get(key) != identity.get(key))
            raise RunDirectoryError(f"--out={out_dir}: holds a run with other settings ({', '.join(changed)} differ); "
                                    "use another --out directory, or delete this one to start again")
    else:
        write_file(path, (json.dumps(identity, indent=1, sort_keys=True) + "\n").encode())


def check_case_timeout_s(case_timeout_s: float | None) -> None:
    """Refuse a ``case_timeout_s`` that is not a finite number of seconds above 0 (``None``: the default)."""
    if case_timeout_s is not None and not (isinstance(case_timeout_s, (int, float)) and math.isfinite(case_timeout_s)
                                           and case_timeout_s > 0):
        raise TimeoutSettingError(f"case_timeout_s={case_timeout_s!r}: must be a number of seconds above 0 "
                                  "(--case-timeout-s S); leave it out for each case's default_case_timeout_s")


@dataclass(frozen=True)
class ExecutorChoice:
    """Where the cases run: an executor of :data:`railcert.harness.executors.EXECUTORS`, its worker count
    (None: all it has) and its ``address`` (a cluster; None: the executor's default)."""

    name: str = DEFAULT_EXECUTOR
    workers: int | None = None
    address: str | None = None
    cpus_per_case: int | None = None  #: CPUs (Dr.Jit threads) one case asks for; None: cores over cases at once
    memory_gb_per_case: float | None = None  #: GiB one case asks for; None: CASE_MEMORY_BYTES
    #: a process pool of :func:`compute_case` already started (``railcert run`` starts one before it imports
    #: this module): used when its workers' thread count fits the cases, stopped otherwise; None: none
    started: Any = None


def check_case_request(executor: str, cpus_per_case: int | None, memory_gb_per_case: float | None) -> None:
    """Refuse a per-case resource request that is not a count of CPUs (at least 1) or GiB above 0, or one given
    to an executor other than ``ray`` (the only one that schedules by them)."""
    given = {"ray_cpus_per_case": cpus_per_case, "ray_memory_gb_per_case": memory_gb_per_case}
    for name, value in given.items():
        if value is not None and executor != "ray":
            raise ExecutorSettingError(f"{name}={value!r}: only for --executor ray (executor={executor!r} does "
                                       "not schedule cases by resources); drop the option, or add --executor ray")
    if cpus_per_case is not None and not (isinstance(cpus_per_case, int) and cpus_per_case >= 1):
        raise ExecutorSettingError(f"ray_cpus_per_case={cpus_per_case!r}: must be a whole number of CPUs, at "
                                   "least 1 (--ray-cpus-per-case N)")
    if memory_gb_per_case is not None and not (isinstance(memory_gb_per_case, (int, float))
                                               and math.isfinite(memory_gb_per_case) and memory_gb_per_case > 0):
        raise ExecutorSettingError(f"ray_memory_gb_per_case={memory_gb_per_case!r}: must be a number of GiB above "
                                   "0 (--ray-memory-gb-per-case G)")


#: The memory hint of one case for executors that schedule by memory (Ray): a worker running a case of
#: person_on_track.yaml peaks at 0.38 GiB resident with open3d, 0.39 GiB with Mitsuba (interpreter, engine,
#: world, frames; measured 2026-12-23), 0.53 GiB since its LiDAR frames are simulated 16 at a time (0.29 GiB
#: one at a time; with the full rotation instead of the rig's sector 0.83 GiB, 2026-12-24;
#: railcert.sensors.lidar.velodyne_fast.MAX_BATCH_RAYS); 1 GiB leaves room for camera frames and rigs of several
#: sensors.
CASE_MEMORY_BYTES = 1024 ** 3


def case_resources(engine: str, threads: int, memory_gb: float | None = None) -> Resources:
    """The resources one case of ``engine`` takes (and one slice of a scan, :mod:`railcert.harness.scan_slices`):
    its Dr.Jit threads, ``memory_gb`` GiB (None: :data:`CASE_MEMORY_BYTES`), and a GPU where Mitsuba runs on one
    here (the driver's choice of variant is the workers' too)."""
    gpus = 0.0
    if engine == "mitsuba":
        gpus = 1.0 if (mitsuba_status()[0] or "").startswith("cuda") else 0.0
    memory = CASE_MEMORY_BYTES if memory_gb is None else int(memory_gb * 1024 ** 3)
    return Resources(cpus=threads, memory_bytes=memory, gpus=gpus)


def _case_tasks(spec: ScenarioSpec, todo: list, *, max_cases: int, engine: str, detector: str, record: bool,
                case_timeout_s: float | None, resources: Resources) -> list[Task]:
    """One task per case, the most expensive first (:func:`expected_case_cost`: the frames it is expected to
    simulate; ties in case order), so that no long case starts last and leaves the other workers idle; results
    do not depend on the order (records by case id, tables in case order)."""
    worlds = {case.case_id: spec.resolve(case.axis_indices).world for case in todo}
    cost = {case_id: expected_case_cost(world) for case_id, world in worlds.items()}
    ordered = sorted(todo, key=lambda case: -cost[case.case_id])
    return [Task(case.case_id, (spec.path, max_cases, case.case_id, engine, detector, record, spec.scenario_root),
                 float(case_timeout_s) if case_timeout_s is not None else default_timeout_of(worlds[case.case_id]),
                 resources)
            for case in ordered]


@dataclass(frozen=True)
class Reuse:
    """The input key of every case of a run (railcert.harness.history.reuse; written into each record), and the
    history to take unchanged cases from (None: every case is simulated)."""

    keys: dict          #: case id -> input key
    history: Any = None  #: a History, SQLite path or postgresql:// URL


def _take_reused(spec, out: Path, todo: list, reuse: Reuse, *, engine: str, detector: str, record: bool,
                 bar: _Progress) -> dict[str, dict]:
    """The cases of ``todo`` taken from ``reuse.history`` (their records written into ``out``)."""
    if reuse.history is None or not todo:
        return {}

    def is_loop(case: Case) -> bool:
        return spec.resolve(case.axis_indices).world.loop.enabled

    taken = take_from_history(reuse.history, out, todo, reuse.keys, note=bar.note, record=record, is_loop=is_loop,
                              replay_of=lambda case: replay_command(case.scenario, case.case_id, engine, detector,
                                                                     spec.scenario_root))
    for record_of_case in taken.values():
        bar.update(record_of_case["row"])
    return taken


def _run_cases(spec, out: Path, cases, *, max_cases: int, engine: str, detector: str, executor: ExecutorChoice,
               record: bool, case_timeout_s: float | None, bar: _Progress,
               reuse: Reuse | None = None) -> tuple[dict[str, dict], list, int]:
    """Run the cases of ``cases`` without an intact record; returns (record by case id, the cases run, the
    number taken from the history).

    Call with the run directory locked (:class:`railcert.harness.rundir.RunLock`).  Cases always run in
    worker processes, also with one worker: a plug-in that ends its process (``os._exit``, a native crash)
    or never returns costs its own case, never the run.  Each record is written here, in the driver, the
    moment its case finishes.

    Raises
    ------
    RunWriteError
        The disk filled up (the workers are stopped; the cases recorded so far stay).
    """
    # the directory is about to change: a manifest of an earlier finish would describe something else
    with writing(out / "manifest.json"):
        (out / "manifest.json").unlink(missing_ok=True)
    done = _finished_records(out, cases, bar)
    todo = [case for case in cases if case.case_id not in done]
    for kept in done.values():
        bar.done += 1
        bar.failed += kept["row"]["passed"] is False and kept["row"]["error"] is None
        bar.crashed += kept["row"]["error"] is not None
    reuse = reuse or Reuse(keys={})
    taken = _take_reused(spec, out, todo, reuse, engine=engine, detector=detector, record=record, bar=bar)
    done.update(taken)
    todo = [case for case in todo if case.case_id not in taken]
    if not todo:
        return done, todo, len(taken)
    # Dr.Jit threads per case: this machine's cores over the cases that run at once (a cluster's nodes are
    # taken to be alike)
    at_once = max(1, min(executor.workers or os.cpu_count() or 1, len(todo)))
    threads = executor.cpus_per_case or cores_per_worker(at_once)
    by_id = {case.case_id: case for case in todo}
    tasks = _case_tasks(spec, todo, max_cases=max_cases, engine=engine, detector=detector, record=record,
                        case_timeout_s=case_timeout_s,
                        resources=case_resources(engine, threads, executor.memory_gb_per_case))

    def retrying(case_id: str, exitcode: int | None) -> None:
        died = describe_exit(exitcode) if exitcode is not None else "lost"
        bar.note(f"case {case_id}: its worker died ({died}); running it again in a fresh worker")

    pool = _started_pool(executor, threads)
    if pool is not None:
        pool.on_retry = retrying
    else:
        pool = open_executor(executor.name, compute_case, workers=executor.workers, initializer=_init_worker,
                             initargs=(threads,), on_retry=retrying, address=executor.address)
    with pool:
        for outcome in pool.map(tasks):
            case = by_id[outcome.key]
            if outcome.status == "done":
                result = outcome.value.record
                if case.case_id in reuse.keys:
                    result["input_key"] = reuse.keys[case.case_id]
                store_case(out, case.case_id, outcome.value)
            elif outcome.status == "raised" and isinstance(outcome.error, RunWriteError):
                raise outcome.error  # a full worker disk stops the run: no further case could be recorded
            else:
                result = infrastructure_record(spec, case, outcome, engine=engine, detector=detector)
                if case.case_id in reuse.keys:
                    result["input_key"] = reuse.keys[case.case_id]
                write_case_record(out, case.case_id, result)
                if outcome.status == "timeout":
                    bar.note(f"case {case.case_id}: timed out after {outcome.timeout_s:g} s; its worker was killed "
                             "and replaced")
            done[case.case_id] = result
            bar.update(result["row"])
    return done, todo, len(taken)


def _started_pool(executor: ExecutorChoice, threads: int) -> Any:
    """The process pool the caller started ahead (``executor.started``) when its workers are what these cases
    need (Dr.Jit ``threads`` each); otherwise it is stopped and None returned."""
    started = executor.started
    if started is None:
        return None
    if executor.name == "process" and started.initargs == (threads,):
        return started
    started.close()  # its workers were started for a larger run (fewer cases than workers need more threads)
    return None


def _write_table(path: Path, table) -> None:
    """Write a table built by :func:`railcert.harness.results_schema.table_from_rows` (typed columns, field
    metadata) atomically."""
    import pyarrow.parquet as pq  # pyarrow's Parquet writer: only when a run writes its tables

    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with writing(path):  # a full disk: RunWriteError naming the file (exit 3), never a half-written table
        pq.write_table(table, tmp, compression="zstd")
        os.replace(tmp, path)


def run_campaign(path: str, *, out_dir: str | os.PathLike | None = None, workers: int | None = None,
                 engine: str | None = None, detector: str | None = None, case_ids: Sequence[str] | None = None,
                 repeats: int | None = None, limit: int | None = None, max_cases: int | None = None,
                 command: str | None = None, progress: TextIO | None = sys.stderr,
                 write_report: bool = True, record: bool = False, junit_path: str | os.PathLike | None = None,
                 pdf: bool = False, case_timeout_s: float | None = None,
                 scenario_root: str | os.PathLike | None = None, max_texture_mpixel: float | None = None,
                 executor: str = DEFAULT_EXECUTOR, address: str | None = None, history: Any = None,
                 rerun_all: bool = False, ray_cpus_per_case: int | None = None,
                 ray_memory_gb_per_case: float | None = None, started_pool: Any = None) -> CampaignSummary:
    """Run (or resume) a campaign and write its directory.

    ``executor``: where the cases run, a name of :data:`railcert.harness.executors.EXECUTORS`
    (``"process"``: the local process pool, ``workers`` processes; ``"ray"``: Ray tasks on the cluster at
    ``address``, ``"auto"`` or ``ray://host:port``, at most ``workers`` at once; without an address
    ``RAY_ADDRESS``, the cluster ``ray start`` started on this machine, else a Ray instance of its own for
    the run).  Results are the same whatever runs the cases.  ``ray_cpus_per_case`` (Dr.Jit threads) and
    ``ray_memory_gb_per_case``: what each Ray task asks for (a cluster none of whose nodes has it is refused
    before any case runs).

    ``case_timeout_s``: a case still running after this many seconds is
    crashed ("timed out after N s") and its worker killed; None: each case's
    :func:`default_case_timeout_s`.

    ``history``: a run history (:mod:`railcert.harness.history`: SQLite path, ``postgresql://`` URL or an open
    ``History``); a case whose input key it holds is taken from it instead of simulated
    (:mod:`railcert.harness.history.reuse`; its row's ``reused_from`` names the run that simulated it), unless
    ``rerun_all``.  Every case record carries its input key either way.

    ``started_pool``: a :class:`railcert.harness.executor.Executor` of
    :func:`railcert.harness.caserun.compute_case` and :func:`~railcert.harness.caserun.init_worker` (or
    ``"module:qualname"`` references to them) whose workers the caller started
    (:meth:`~railcert.harness.executor.Executor.start`) so that they come up while this validates and
    prepares; with ``executor="process"`` the cases run on it when its workers' Dr.Jit thread count
    (``initargs``) is what the cases need, else it is stopped and a pool started here.  The caller closes it
    on every path (closing twice is harmless).

    ``record``: record every closed-loop case that runs to
    ``artefacts/<case_id>/loop.mcap`` and ``loop.asc``
    (:mod:`railcert.harness.loop.record`); results are the same either way.

    Raises
    ------
    ScenarioError
        The scenario file is invalid (nothing runs).
    RailcertError
        A setting cannot run (unknown engine, detector or executor, unsimulated
        sensor, a directory of another run, a cluster that cannot be reached).
    """
    recording = bool(record)
    max_cases = max_cases or DEFAULT_MAX_CASES
    spec = load_scenario(path, max_cases=max_cases, scenario_root=scenario_root,
                         max_texture_mpixel=max_texture_mpixel)
    all_cases = expand(spec)
    cases = select_cases(all_cases, case_ids=case_ids, repeats=repeats, limit=limit)
    engine = engine or default_engine_name()
    make_engine(engine, [])  # fails now, not in every case, when the engine cannot run here
    detector = detector or DEFAULT_DETECTOR
    load_detector(detector)
    EXECUTORS.get(executor)  # an unknown executor fails now, before the run directory is touched
    check_case_request(executor, ray_cpus_per_case, ray_memory_gb_per_case)
    preflight(spec.resolve({}).world)
    out = Path(out_dir if out_dir is not None else Path("runs") / spec.campaign)
    make_run_dir(out)  # a file, a read-only or full folder: refused (exit 2) before any case runs
    check_case_timeout_s(case_timeout_s)
    bar = _Progress(len(cases), progress)
    # the lock covers the whole run: a second `railcert run` on the same --out is refused, naming this one
    inputs = RunInputs.of(spec, engine=engine, detector=_detector_identity(detector))
    reuse = Reuse(keys={case.case_id: inputs.case_key(spec, case) for case in cases},
                  history=None if rerun_all else history)
    with RunLock(out, notice=bar.note):
        prepare_run(spec, out, engine=engine, detector=detector, all_cases=cases)
        done, todo, reused = _run_cases(spec, out, cases, max_cases=max_cases, engine=engine, detector=detector,
                                        executor=ExecutorChoice(executor, workers, address, ray_cpus_per_case,
                                                                ray_memory_gb_per_case, started_pool),
                                        record=recording,
                                        case_timeout_s=case_timeout_s, bar=bar, reuse=reuse)
        finished = finish_run(spec, out, cases, engine=engine, detector=detector, command=command,
                              write_report=write_report, junit_path=junit_path, pdf=pdf,
                              case_timeout_s=case_timeout_s)
    by_outcome = {outcome: 0 for outcome in outcomes.OUTCOMES}
    for case in cases:
        record = done.get(case.case_id)
        by_outcome[outcomes.case_outcome(record["row"] if record else None, case.requirements)] += 1
    return CampaignSummary(out_dir=out, total=len(cases), ran=len(todo), resumed=len(cases) - len(todo) - reused,
                           reused=reused,
                           passed=by_outcome[outcomes.PASSED], failed=by_outcome[outcomes.FAILED],
                           crashed=by_outcome[outcomes.CRASHED] + by_outcome[outcomes.NOT_RUN],
                           not_applicable=by_outcome[outcomes.NOT_APPLICABLE], report=finished.report,
                           verdict=finished.verdict, exit_status=finished.exit_code)


def prepare_run(spec: ScenarioSpec, out: Path, *, engine: str, detector: str, all_cases: Sequence[Case]) -> None:
    """Check or claim the run directory and write the expanded cases."""
    make_run_dir(out)
    identity = {"campaign": spec.campaign, "scenario": spec.path, "scenario_root": spec.scenario_root,
                "engine": engine, "detector": detector,
                "scenario_sha256": {os.path.relpath(f): sha256_file(Path(f)) for f in spec.files},
                "railcert": _versions()["railcert"]}
    _check_run_dir(out, identity)
    _write_cases(out, all_cases, spec)


def _write_cases(out: Path, cases, spec=None) -> None:
    """cases.parquet; the parameter columns are typed from ``spec`` (every level of every axis) when given,
    else from the values of ``cases``."""
    rows = [{"case_id": c.case_id, "repeat": c.repeat, "seed": c.seed, "requirements": list(c.requirements),
             # JSON-safe values (lists for tuples), but numbers stay numbers: ".inf" would mix strings into a
             # float column
             **{k: c.params[k] if isinstance(c.params[k], float) else v for k, v in c.to_json()["params"].items()}}
            for c in cases]
    _write_table(out / "cases.parquet", table_from_rows(rows, cases_schema(spec, cases=cases)))


@dataclass(frozen=True)
class RunFinish:
    """What :func:`finish_run` wrote and judged."""

    report: Path | None
    tallies: tuple          #: railcert.harness.outcomes.RequirementTally per requirement
    verdict: str            #: the run's verdict (railcert.harness.outcomes.run_verdict)
    exit_code: int          #: railcert.harness.outcomes.exit_code
    manifest: dict




def _by_spec(spec: ScenarioSpec, cases: Sequence[Case],
             case_specs: Mapping[str, ScenarioSpec] | None) -> list[tuple[ScenarioSpec, list[Case]]]:
    """``cases`` grouped by the spec each was expanded from (``case_specs``, else ``spec``), in first-seen order."""
    groups: dict[int, tuple[ScenarioSpec, list[Case]]] = {}
    for case in cases:
        own = (case_specs or {}).get(case.case_id, spec)
        groups.setdefault(id(own), (own, []))[1].append(case)
    return list(groups.values())


def _rows_by_case(out: Path, cases) -> dict:
    rows = {}
    for case in cases:
        path = out / "cases" / f"{case.case_id}.json"
        rows[case.case_id] = read_case_record(path) if path.exists() else None
    return rows


def run_tallies(spec: ScenarioSpec, cases: Sequence[Case], rows_by_case: dict) -> tuple:
    """The outcome tallies of a run (:mod:`railcert.harness.outcomes`): every verdict railcert states comes
    from these."""
    return outcomes.tally_run(list(spec.requirements), rows_by_case,
                              {case.case_id: case.requirements for case in cases})


def finish_run(spec: ScenarioSpec, out: Path, cases: Sequence[Case], *, engine: str, detector: str, command: str | None,
               write_report: bool = True, junit_path: str | os.PathLike | None = None, pdf: bool = False,
               case_timeout_s: float | None = None, case_specs: Mapping[str, ScenarioSpec] | None = None) -> RunFinish:
    """Gather the case files of ``cases`` into results, timings, JUnit, manifest and report.

    ``case_specs``: the spec each case was expanded from, by case id, where that is not ``spec`` (a search's
    cases are the first cases of their pinned point files): the run's calibration files and FMU identity are
    those of the worlds the cases ran, resolved from their own specs.

    Order matters for the evidence: the data files and ``junit.xml`` first,
    then the manifest listing each of them with its SHA-256 (and the document
    id derived from it), then the report rendered from that manifest, then
    the manifest again with the report's own hash and ``complete: true``.  A
    manifest without ``complete: true`` is a run that did not finish writing.
    """
    records = _rows_by_case(out, cases)
    rows_by_case = {case_id: (record["row"] if record is not None else None) for case_id, record in records.items()}
    ordered = [record for record in records.values() if record is not None]
    # the cases of this run: a subset (--repeats, --cases, pytest -k) is judged on what it selected
    _write_cases(out, cases, spec)
    rows = [record["row"] for record in ordered]
    # only the columns some case wrote: results.parquet is verified against the case records column by column
    # (railcert verify), and the report tells a closed-loop or track run by its columns; railcert.results.load
    # adds the others, typed and all null
    _write_table(out / "results.parquet", table_from_rows(rows, result_schema(spec, rows=rows), all_columns=False))
    timings = [record["timings"] for record in ordered]
    _write_table(out / "timings.parquet", table_from_rows(timings, timings_schema(timings)))
    tallies = run_tallies(spec, cases, rows_by_case)
    crashed_without_requirements = sum(
        1 for case in cases if not case.requirements and rows_by_case[case.case_id] is not None
        and outcomes.is_crashed_row(rows_by_case[case.case_id]))
    labels = {case.case_id: case_label(spec, case) for case in cases}
    times = {record["timings"]["case_id"]: record["timings"].get("total_s", 0.0) for record in ordered
             if "case_id" in record["timings"]}
    junit = junit_xml(spec.campaign, dict(spec.requirements), cases, rows_by_case, labels=labels, times_s=times)
    write_file(out / JUNIT_NAME, junit)
    if junit_path is not None and Path(junit_path).resolve() != (out / JUNIT_NAME).resolve():
        write_file(Path(junit_path), junit)

    identity = run_identity(command=command, detector=_detector_identity(detector),
                            calibration_files=sorted({path for own, group in _by_spec(spec, cases, case_specs)
                                                      for path in _calibration_files(own, group)}),
                            fmu=next((fmu for own, group in _by_spec(spec, cases, case_specs)
                                      if (fmu := _fmu_identity(own, out, group)) is not None), None),
                            determinism=determinism_info())
    manifest = _manifest(spec, out, engine, detector, command, ordered, files=_artefact_hashes(out))
    manifest["case_timeout_s"] = case_timeout_s if case_timeout_s is not None else (
        f"per case: {CASE_TIMEOUT_BASE_S:g} s + {CASE_TIMEOUT_PER_LIDAR_FRAME_S:g} s per LiDAR frame + "
        f"{CASE_TIMEOUT_PER_CAMERA_FRAME_S:g} s per camera frame it can simulate")
    manifest["max_cases"] = spec.max_cases
    # the folder the run started in: the manifest's relative paths (scenario, calibration files) are relative
    # to it, so a bundle made from elsewhere finds them
    manifest["working_directory"] = os.getcwd()
    manifest["verdict"] = outcomes.run_verdict(tallies)
    manifest["identity"] = identity
    manifest["complete"] = False
    manifest["document_id"] = document_id(manifest)
    _write_manifest(out, manifest)
    report = None
    if write_report:
        report = _render_report(out, manifest, pdf=pdf)
    manifest["complete"] = True
    _write_manifest(out, manifest)
    return RunFinish(report=report, tallies=tallies, verdict=manifest["verdict"],
                     exit_code=outcomes.exit_code(tallies, crashed_cases=crashed_without_requirements),
                     manifest=manifest)


#: The JUnit file every run writes (``railcert run --junit FILE`` copies it to FILE as well).
JUNIT_NAME = "junit.xml"
#: Files of a run directory that the manifest does not list: the manifest itself, the lock, and whatever lies
#: under a dot name (temporary files of atomic writes, the Blender workers' scratch in ``.cache/``), as the
#: bundle leaves them out (:mod:`railcert.harness.bundle.write`).
_UNLISTED = ("manifest.json", ".lock")


def _artefact_hashes(out: Path) -> dict:
    """SHA-256 of every file of the run directory except the manifest, the lock and the report (added later)."""
    files = {}
    for path in sorted(p for p in out.rglob("*") if p.is_file()):
        name = path.relative_to(out).as_posix()
        if name in _UNLISTED or any(part.startswith(".") for part in name.split("/")) or name.startswith("report."):
            continue
        files[name] = sha256_file(path)
    return files


def _write_manifest(out: Path, manifest: dict) -> None:
    write_file(out / "manifest.json", (json.dumps(manifest, indent=1) + "\n").encode())


def _render_report(out: Path, manifest: dict, *, pdf: bool = False, allow_modified: bool = False) -> Path:
    """Render report.html (and report.pdf) from the manifest on disk and record their hashes in ``manifest``."""
    from railcert.reports.html import write_report  # matplotlib and jinja2: only when a report is written

    with writing(out / "report.html"):
        report = write_report(out, allow_modified=allow_modified)
    manifest["files"]["report.html"] = sha256_file(report)
    if pdf:
        from railcert.reports.pdf import write_pdf  # WeasyPrint: only when a PDF is asked for

        with writing(out / "report.pdf"):
            manifest["files"]["report.pdf"] = sha256_file(write_pdf(out, allow_modified=allow_modified))
    return report


def rewrite_report(out: Path, *, pdf: bool = False, allow_modified: bool = False) -> Path:
    """``railcert report RUN``: render the report of a finished run again and update the manifest's report
    hashes (the evidence it describes is unchanged, so the document id stays).

    Raises
    ------
    RunDirectoryError
        ``out`` holds no readable ``manifest.json`` (not a finished run).
    """
    try:
        manifest = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError) as exc:
        raise RunDirectoryError(f"{out}: no readable manifest.json ({type(exc).__name__}: {exc}); railcert report "
                                "renders the report of a finished `railcert run` directory") from None
    report = _render_report(out, manifest, pdf=pdf, allow_modified=allow_modified)
    _write_manifest(out, manifest)
    return report


def _detector_identity(name: str) -> dict | None:
    """Name, module, distribution, version and source hash of the detector under test."""
    try:
        obj = load_detector(name)
    except RailcertError:
        return None
    target = obj if isinstance(obj, type) or callable(obj) and hasattr(obj, "__module__") else type(obj)
    module = getattr(target, "__module__", None) or type(obj).__module__
    entry: dict[str, Any] = {"name": name, "module": module, "distribution": None, "version": None, "sha256": None}
    dist = distribution_of_module(module)
    if dist is not None:
        entry["distribution"], entry["version"] = dist["name"], dist["version"]
    source = getattr(sys.modules.get(module), "__file__", None)
    if source and Path(source).is_file():
        entry["sha256"] = sha256_file(Path(source))
    return entry


def _fmu_identity(spec, out: Path, cases) -> dict | None:
    """Source and binary hashes of the train-dynamics FMU when a case of the run is closed-loop."""
    for case in cases:
        try:
            loop = spec.resolve(case.axis_indices).world.loop
        except Exception:  # a case whose world does not resolve crashed; it ran no loop
            continue
        if loop.enabled:
            from railcert.harness.loop.fmu_build import fmu_identity  # heavy: the loop stack (fmpy), only for loop runs

            identity = dict(fmu_identity())
            # the run keeps the very binary it simulated with (the audit bundle carries it); the cache path
            # differs per machine and is left out of the manifest
            binary = Path(identity.pop("binary_path"))
            copy = out / "artefacts" / "fmu" / binary.name
            if not copy.exists():
                write_file(copy, binary.read_bytes())
            identity["run_path"] = copy.relative_to(out).as_posix()
            return identity
    return None


def _calibration_files(spec, cases) -> list:
    """The calibration files the rig's sensors read (their models' and their mounts'), over every case of the run."""
    files = set()
    seen_worlds = set()
    for case in cases:
        try:
            world = spec.resolve(case.axis_indices).world
        except Exception:  # a case whose world does not resolve crashed; it read no calibration
            continue
        key = tuple((s.name, s.model, json.dumps(json_safe(dict(s.options)), sort_keys=True)) for s in world.sensors)
        if key in seen_worlds:
            continue
        seen_worlds.add(key)
        for sensor in world.sensors:
            files.update(str(path) for path in calibration_files_of(sensor))
    return sorted(files)


def _manifest(spec, out: Path, engine: str, detector: str, command: str | None, cases, *, files: dict) -> dict:
    resolved = spec.resolve({})
    return {
        "campaign": spec.campaign,
        "description": spec.description,
        "scenario": spec.path,
        "scenario_files": [{"path": os.path.relpath(f), "sha256": sha256_file(Path(f))} for f in spec.files],
        "requirements": dict(spec.requirements),
        "expect": [{"requirement": r.requirement, "rule": r.rule, "options": dict(r.options)}
                   for r in resolved.expect],
        "axes": {axis.name: json_safe(list(axis.values)) for axis in spec.axes},
        "expand": str(spec.expand),
        "repeats": spec.repeats,
        "seeds": {"campaign": spec.seed, "cases": "cases.parquet column seed (SeedSequence of campaign seed and case id)"},
        "cases_run": len(cases),
        "command": command,
        "engine": engine,
        "detector": detector,
        "sensors": [{"name": s.name, "model": s.model, "options": json_safe(dict(s.options))}
                    for s in resolved.world.sensors],
        "software": _versions(),
        "platform": {"system": platform.system(), "machine": platform.machine()},
        "files": files,
    }
