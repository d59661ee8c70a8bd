"""``railcert run``: run a campaign and write its results and report."""

from __future__ import annotations

import argparse
import os
import shlex
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from railcert.harness.cli.case import UsageError, scenario, scenario_options
from railcert.harness.cli.search import search_and_print
from railcert.harness.defaults import DEFAULT_EXECUTOR, DEFAULT_MAX_CASES, ENGINE_NAMES
from railcert.harness.errors import ExpansionError

if TYPE_CHECKING:  # annotations only (the spec is loaded, the pool started when the command runs)
    from railcert.harness.executor import Executor
    from railcert.harness.scenario import ScenarioSpec


_RUN_EPILOG = """\
Runs the cases of a campaign in a process pool (default: one worker per
core): world, sensors at their rates along the train's run, the detector under
test on every frame, scoring against the expect rules. Writes DIR/cases.parquet,
DIR/results.parquet, DIR/timings.parquet, DIR/report.html and DIR/manifest.json
(default DIR: runs/<campaign>). Rerun the same command to resume after a crash
or a kill: finished cases are kept, the rest run.

exit status: 0 every requirement met, 1 some case failed a requirement,
2 invalid input, 3 some case crashed (its traceback and replay command are in
results.parquet).

With --record, every closed-loop case (world.loop.enabled) is also recorded:
DIR/artefacts/<case_id>/loop.mcap (point clouds, ground truth, detections,
decisions, train state and CAN frames at simulation time; opens in Foxglove
Studio; see railcert replay) and loop.asc (the CAN traffic, Vector ASC).
Results are the same with and without it.

With --executor ray the cases run as Ray tasks (pip install 'railcert[ray]'):
--address auto joins the running cluster (ray start --head ...), ray://HOST:PORT
goes through Ray Client; without --address Ray joins the cluster RAY_ADDRESS
names or the one `ray start` last started on this machine, else it starts an
instance of its own for the run. The driver writes DIR as cases finish; resume, retries,
timeouts, exit status and results are those of the process pool.
A cluster where no node can hold a case (--ray-cpus-per-case N,
--ray-memory-gb-per-case G) or whose workers run another railcert version,
commit, Python or determinism key than the driver is refused (exit 2)
before any case runs.

With --history H (a SQLite file or postgresql:// URL, see railcert history) a case
whose inputs did not change -- the case and its resolved world, the detector's
name, version and source, railcert's version and commit, the engine, the
environment -- is taken from the newest run of H that holds it instead of
simulated again; results.parquet's reused_from names that run. --rerun-all
simulates every case (and still writes each case's input key for later runs).

A file with expand: {search: {requirement: REQ, budget: N, seed: S}} is
searched, not enumerated: railcert run does what railcert search FILE does
with those settings (the same run directory, default
runs/search-<campaign>-<REQ>, and found file); the options that select or
re-use cases do not apply to it.

examples:
  railcert run scenarios/person_on_track.yaml --repeats 1
  railcert run scenarios/person_on_track.yaml --all --workers 2 --out runs/nightly
  railcert run scenarios/person_on_track.yaml --cases 1054e3f8e1e5 --workers 1
  railcert run scenarios/stop_before_person.yaml --record --out runs/loop
  railcert run scenarios/person_on_track.yaml --repeats 1 --history runs/history.sqlite --out runs/pot-2
  railcert run scenarios/person_on_track.yaml --all --executor ray --address auto
"""


def register(commands: argparse._SubParsersAction) -> None:
    """Add ``railcert run`` to the command parser."""
    run = commands.add_parser("run", help="run a campaign and write its results and report", epilog=_RUN_EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter,
                              description="Run the cases of a campaign.")
    run.add_argument("file", metavar="FILE", help="scenario file (YAML)")
    run.add_argument("--out", default=None, metavar="DIR", help="run directory (default runs/<campaign>)")
    run.add_argument("--workers", type=int, default=None, metavar="N",
                     help="worker processes (default: all cores; with --executor ray: cases at once, default the "
                          "cluster's CPUs)")
    run.add_argument("--executor", default=DEFAULT_EXECUTOR, metavar="NAME",
                     help="where the cases run: process (the local process pool, the default), ray (Ray tasks; "
                          "see --address), or a registered executor (entry-point group railcert.executors)")
    run.add_argument("--address", default=None, metavar="ADDR",
                     help="with --executor ray: the cluster, auto (the running one), HOST:PORT of its head or "
                          "ray://HOST:PORT (Ray Client); default: RAY_ADDRESS, a cluster `ray start` started "
                          "on this machine, else a Ray instance of its own for the run")
    run.add_argument("--ray-cpus-per-case", type=int, default=None, metavar="N",
                     help="with --executor ray: CPUs each case asks for (its Dr.Jit threads; default: this "
                          "machine's cores over the cases at once)")
    run.add_argument("--ray-memory-gb-per-case", type=float, default=None, metavar="G",
                     help="with --executor ray: GiB of memory each case asks for (default 1)")
    run.add_argument("--engine", choices=ENGINE_NAMES, default=None,
                     help="ray engine (default: mitsuba, or open3d where libLLVM 19 is missing)")
    run.add_argument("--detector", default=None, metavar="NAME",
                     help="detector under test (registered name or entry point; default: reference)")
    run.add_argument("--cases", nargs="+", default=None, metavar="ID", help="only these case ids (or unique prefixes)")
    run.add_argument("--repeats", type=int, default=None, metavar="K",
                     help="only the first K repeats of every combination (a quick, complete subset)")
    run.add_argument("--limit", type=int, default=None, metavar="N", help="only the first N selected cases")
    run.add_argument("--all", action="store_true", help="every case of the campaign (ignores --repeats and --limit)")
    run.add_argument("--record", action="store_true",
                     help="record closed-loop cases to DIR/artefacts/<case_id>/loop.mcap and loop.asc")
    run.add_argument("--history", default=None, metavar="PATH|URL",
                     help="take the cases whose inputs did not change from this run history (SQLite file or "
                          "postgresql:// URL) instead of simulating them again")
    run.add_argument("--rerun-all", action="store_true",
                     help="with --history: simulate every case, take none from the history")
    run.add_argument("--junit", default=None, metavar="FILE",
                     help="also write the JUnit XML (one testcase per case; always written to DIR/junit.xml) to FILE")
    run.add_argument("--pdf", action="store_true", help="also write DIR/report.pdf (print layout)")
    run.add_argument("--case-timeout-s", type=float, default=None, metavar="S",
                     help="crash a case still running after S seconds and replace its worker (default per case: "
                          "300 s + 10 s per LiDAR frame + 60 s per camera frame it can simulate)")
    run.add_argument("--max-cases", type=int, default=DEFAULT_MAX_CASES, metavar="N", help=argparse.SUPPRESS)
    scenario_options(run)
    run.set_defaults(handler=_run)


#: ``railcert run`` options that choose, re-use or record enumerated cases: none applies to a searched file.
_NOT_FOR_SEARCH = ("workers", "ray_cpus_per_case", "ray_memory_gb_per_case", "cases", "repeats", "limit", "all",
                   "record", "history", "rerun_all", "junit", "pdf")


def _blender_cache_in_run_dir(args: argparse.Namespace) -> Callable[[], None]:
    """With ``--engine blender``: the case processes' Blender workers (which inherit this environment) keep
    their work directories in ``RUN_DIR/.cache/blender/worker-<pid>``, not in temporary folders (a dot folder: scratch,
    not evidence, so neither the manifest nor a bundle lists it); returns the function that puts the environment
    back."""
    from railcert.harness.blender.client import WORKDIR_ENV  # lazy: only a Blender run needs it

    if args.engine != "blender" or os.environ.get(WORKDIR_ENV):
        return lambda: None
    out = Path(args.out) if args.out is not None else Path("runs") / scenario(args.file, args).campaign
    os.environ[WORKDIR_ENV] = str((out / ".cache" / "blender").absolute())
    return lambda: os.environ.pop(WORKDIR_ENV, None)


#: The local process pool's case function and worker initializer, by reference (``"module:qualname"``): the
#: workers start before this process imports them (railcert.harness.campaign.run_campaign, ``started_pool``).
CASE_FUNCTION = "railcert.harness.caserun:compute_case"
CASE_WORKER_INIT = "railcert.harness.caserun:init_worker"


def _start_case_workers(args: argparse.Namespace) -> Executor | None:
    """With ``--executor process``: the pool's workers, started now, or None for another executor.

    Why: a worker's interpreter and imports take about a second, and so does this process's own import and
    validation of the run; started first, the workers come up meanwhile instead of afterwards.  Nothing else
    is done before the run is validated (a worker runs a case only once the run directory is prepared), and
    every path out of :func:`_run` stops them.  As many workers as cases can run at once, as far as the
    options tell (``--cases``, ``--limit``); a run with fewer cases to simulate than that stops them and
    starts its own pool (its cases get more Dr.Jit threads each).
    """
    if args.executor != "process":
        return None
    from railcert.harness.executor import Executor, cores_per_worker  # lazy: multiprocessing, for this command only

    workers = args.workers or os.cpu_count() or 1
    at_most = len(args.cases) if args.cases else None if args.all else args.limit
    if at_most is not None:
        workers = max(1, min(workers, at_most))
    return Executor(CASE_FUNCTION, workers=workers, initializer=CASE_WORKER_INIT,
                    initargs=(cores_per_worker(workers),)).start()


def _run(args: argparse.Namespace) -> int:
    for name in ("workers", "repeats", "limit"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise UsageError(f"--{name}={value}: must be at least 1")
    command = shlex.join(["railcert", *args.argv])
    restore = _blender_cache_in_run_dir(args)
    pool = _start_case_workers(args)
    try:
        from railcert.harness.campaign import run_campaign  # lazy: only this command loads it (~1 s)

        summary = run_campaign(args.file, out_dir=args.out, workers=args.workers, engine=args.engine,
                               detector=args.detector, case_ids=args.cases,
                               repeats=None if args.all else args.repeats, limit=None if args.all else args.limit,
                               max_cases=args.max_cases, command=command, record=args.record, junit_path=args.junit,
                               pdf=args.pdf, case_timeout_s=args.case_timeout_s, scenario_root=args.scenario_root,
                               max_texture_mpixel=args.max_texture_mpixel, executor=args.executor,
                               address=args.address, history=args.history, rerun_all=args.rerun_all,
                               ray_cpus_per_case=args.ray_cpus_per_case,
                               ray_memory_gb_per_case=args.ray_memory_gb_per_case, started_pool=pool)
    except ExpansionError:
        # the expansion refuses a searched file before anything is written: only then is the file loaded again
        if pool is not None:
            pool.close()  # a search starts its own workers
        spec = scenario(args.file, args)
        if spec.expand.kind != "search":
            raise
        return _run_search(args, spec)
    finally:
        if pool is not None:
            pool.close()
        restore()
    resumed = f", {summary.resumed} from an earlier run" if summary.resumed else ""
    resumed += f", {summary.reused} from the history" if summary.reused else ""
    print(f"{summary.total} cases{resumed}: {summary.passed} passed, {summary.failed} failed, "
          f"{summary.not_applicable} not applicable, {summary.crashed} crashed; verdict {summary.verdict}")
    print(f"results: {summary.out_dir / 'results.parquet'}")
    if summary.report is not None:
        print(f"report: {summary.report}")
    if args.junit is not None:
        print(f"junit: {args.junit}")
    return summary.exit_code


def _run_search(args: argparse.Namespace, spec: ScenarioSpec) -> int:
    """``railcert run`` of a file with ``expand: {search: ...}``: the search its block describes."""
    from railcert.harness.search.session import check_file_settings  # lazy: only this command loads it

    given = [f"--{name.replace('_', '-')}" for name in _NOT_FOR_SEARCH if getattr(args, name) not in (None, False)]
    if given:
        raise UsageError(f"{args.file}: {', '.join(given)}: not for a searched file (expand: {{search: ...}}): "
                         "its cases are the points the search tries, one at a time; drop the option, or run an "
                         "enumerated file")
    check_file_settings(spec)
    return search_and_print(args)
