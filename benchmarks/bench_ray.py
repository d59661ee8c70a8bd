"""Per-case cost and driver overhead of ``--executor ray`` beside the process pool, and a cluster projection.

Starts a local Ray head (``ray start --head``, loopback, ``--cpus`` CPUs, no
dashboard) and, in this one process, after one unmeasured warm-up case (so
imports are not counted):

* runs the first ``--limit`` cases of one scenario with ``--executor ray``
  and with ``--executor process``: ``case_s``, the mean time a case takes
  inside its worker (``timings.parquet`` ``total_s``: world, sensors,
  detector, evaluation; seconds on one core), and ``slot_s``, the time per
  case a worker slot is held without computing it, ``(wall_s * slots -
  sum(case_s)) / cases`` (start-up, scheduling, the run's own files);
* runs ``--tasks`` no-op cases (a task that returns a real case record, which
  the driver stores as in a run) through each executor: ``wall_ms`` and
  ``driver_cpu_ms`` per case, the executor's and the driver's own cost
  (``driver_thread_s_per_task`` in the JSON: of it the driver's main thread;
  Ray's own threads run in the driver's process too).

The cases run on the engine ``--engine`` names (default: railcert's default
engine, as ``railcert run``).

The projection for a night of ``--night`` cases on N nodes of ``--node-cores``
cores each, for Ray: ``wall(N) = startup_s + fixed_s + max(night * (case_s +
slots * wall_ms) / (N * node_cores), night * driver_cpu_ms)``: cases spread
over every core, each also holding its core for the executor's per-task cost;
the one driver handles every record in turn, which caps the throughput at
``1 / driver_cpu_ms``.  ``case_s`` is the mean of both executors' (the same
cases, the same function), ``fixed_s`` what the Ray run cost beyond its
cases.  It assumes nodes whose cores are like this machine's, cases like
these, and a driver with a core of its own.  The last line is one JSON
object.  Run: ``python benchmarks/bench_ray.py [--limit 8] [--cpus 2]``.

``--cases N`` is the identity check instead (issue 15's "Ray and
process-pool runs of the same 12 cases give identical results.parquet"): the
first N cases of the first repeat, once with ``--executor ray`` and once with
the process pool, then compares ``results.parquet`` and ``cases.parquet``
byte for byte and every case record but its timings (and its input key
where the checkout changed between the two runs: the driver hashes the
checkout into it as a run starts); it prints each run's
wall time and ``identical`` or what differs, and exits 1 where anything
does.  Run: ``python benchmarks/bench_ray.py --cases 12``.
"""

from __future__ import annotations

import portable  # noqa: F401  (before numpy, which pyarrow imports: the portable target the workers pin too)

import argparse
import json
import os
import pathlib
import resource
import shutil
import socket
import subprocess
import sys
import tempfile
import time

import pyarrow.parquet as pq

from railcert.harness.campaign import read_case_record, run_campaign
from railcert.harness.caserun import CaseResult, store_case
from railcert.harness.executor import Task
from railcert.harness.executors import open_executor
from railcert.harness.history.reuse import source_state
from railcert.sensors.engines import default_engine_name

NODES = (1, 4, 16, 64)
ROOT = pathlib.Path(__file__).resolve().parents[1]


def _driver_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _measure(scenario: str, out: pathlib.Path, slots: int, limit: int, engine: str, **options: object) -> dict:
    cpu, start = _driver_cpu_s(), time.perf_counter()
    summary = run_campaign(scenario, out_dir=out, engine=engine, write_report=False, progress=None,
                           workers=slots, repeats=1, limit=limit, **options)
    wall, driver = time.perf_counter() - start, _driver_cpu_s() - cpu
    case_sum = sum(row["total_s"] for row in pq.read_table(out / "timings.parquet").to_pylist())
    return {"cases": summary.total, "wall_s": wall, "case_sum_s": case_sum, "driver_cpu_s": driver}


def _per_case(run: dict, slots: int) -> dict:
    return {**run, "case_s": run["case_sum_s"] / run["cases"],
            "slot_s": (run["wall_s"] * slots - run["case_sum_s"]) / run["cases"]}


def _echo(record: dict) -> CaseResult:
    """A case that costs nothing: what is left of a task is the executor's and the driver's own work."""
    return CaseResult(record)


def _driver_overhead(out: pathlib.Path, record: dict, slots: int, tasks: int, **options: object) -> dict:
    """Wall and driver CPU per task of ``tasks`` no-op cases that return ``record``, each stored by the driver."""
    cpu, thread, start = _driver_cpu_s(), time.thread_time(), time.perf_counter()
    with open_executor(options.pop("executor", "process"), _echo, workers=slots, initializer=None, initargs=(),
                       on_retry=None, address=options.pop("address", None)) as pool:
        for outcome in pool.map([Task(f"t{n}", (record,)) for n in range(tasks)]):
            store_case(out, outcome.key, outcome.value)
    return {"tasks": tasks, "wall_s_per_task": (time.perf_counter() - start) / tasks,
            "driver_cpu_s_per_task": (_driver_cpu_s() - cpu) / tasks,
            "driver_thread_s_per_task": (time.thread_time() - thread) / tasks}


def _identity_check(scenario: str, work: pathlib.Path, address: str, cpus: int, cases: int, engine: str) -> dict:
    """Run the first ``cases`` cases both ways; what differs between the two run directories."""
    walls, sources = {}, {}
    # the process pool first: ray.init puts Ray's thirdparty_files on this process's sys.path, which changes
    # environment_lock() and so the input keys of any run started after it here (not in a `railcert run`)
    for name, options in (("process", {}), ("ray", {"executor": "ray", "address": address})):
        sources[name] = source_state()  # what each run's input keys hash: the checkout as the run starts
        start = time.perf_counter()
        run_campaign(scenario, out_dir=work / name, engine=engine, write_report=False, progress=None,
                     workers=cpus, repeats=1, limit=cases, **options)
        walls[name] = time.perf_counter() - start
    differ = [table for table in ("results.parquet", "cases.parquet")
              if (work / "ray" / table).read_bytes() != (work / "process" / table).read_bytes()]
    ids = sorted(path.name for path in (work / "process" / "cases").glob("*.json"))
    for case_file in ids:
        records = [read_case_record(work / run / "cases" / case_file) for run in ("ray", "process")]
        for record in records:
            del record["timings"]
            if sources["ray"] != sources["process"]:  # the tree changed between the runs (other work on it)
                record.pop("input_key", None)
        # as canonical JSON: a NaN in a record equals itself there (two parsed NaNs never compare equal)
        texts = [{key: json.dumps(value, sort_keys=True) for key, value in record.items()} for record in records]
        fields = sorted(key for key in set(texts[0]) | set(texts[1]) if texts[0].get(key) != texts[1].get(key))
        if fields:
            differ.append(f"cases/{case_file} ({', '.join(fields)})")
    return {"cases": len(ids), "wall_s": walls, "identical": not differ, "differ": differ,
            "input_keys_compared": sources["ray"] == sources["process"]}


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def main(argv: list[str] | None = None) -> int:
    """Measure both executors on the same cases and print the projection."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default=str(ROOT / "scenarios" / "person_on_track.yaml"))
    parser.add_argument("--limit", type=int, default=8, help="the first N cases of the first repeat (default 8)")
    parser.add_argument("--cpus", type=int, default=2, help="CPUs of the local Ray head, and process workers")
    parser.add_argument("--tasks", type=int, default=400, help="no-op cases of the driver-overhead runs")
    parser.add_argument("--engine", default=None,
                        help="the cases' ray engine (default: the campaign's own default, railcert's default engine)")
    parser.add_argument("--night", type=int, default=100_000, help="cases of the projected night")
    parser.add_argument("--node-cores", type=int, default=32, help="cores per node of the projected cluster")
    parser.add_argument("--cases", type=int, default=None, metavar="N",
                        help="instead: the identity check, the first N cases run both ways, files compared")
    args = parser.parse_args(argv)
    engine = args.engine or default_engine_name()

    work = pathlib.Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # short: Ray's AF_UNIX sockets live under it
    ray_cli = str(pathlib.Path(sys.executable).with_name("ray"))
    address = f"127.0.0.1:{_free_port()}"
    env = {**os.environ, "RAY_TMPDIR": str(work)}
    started = time.perf_counter()
    subprocess.run([ray_cli, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", address.split(":")[1],
                    "--num-cpus", str(args.cpus), "--include-dashboard=false", "--disable-usage-stats",
                    "--temp-dir", str(work)], check=True, capture_output=True, env=env)
    startup_s = time.perf_counter() - started
    if args.cases is not None:
        try:
            check = _identity_check(args.scenario, work, address, args.cpus, args.cases, engine)
        finally:
            subprocess.run([ray_cli, "stop"], capture_output=True, env=env)
            shutil.rmtree(work, ignore_errors=True)
        print(f"{check['cases']} cases: ray {check['wall_s']['ray']:.1f} s, process pool "
              f"{check['wall_s']['process']:.1f} s on {args.cpus} slots; "
              + ("identical (results.parquet, cases.parquet, case records"
                 + (")" if check["input_keys_compared"] else " but their input keys: the checkout changed)")
                 if check["identical"]
                 else "DIFFER: " + ", ".join(check["differ"])))
        print(json.dumps({**check, "startup_s": startup_s, "cpus": args.cpus, "engine": engine}))
        return 0 if check["identical"] else 1
    try:
        _measure(args.scenario, work / "warm-up", 1, 1, engine)
        figures = {"ray": _per_case(_measure(args.scenario, work / "ray", args.cpus, args.limit, engine,
                                             executor="ray", address=address), args.cpus),
                   "process": _per_case(_measure(args.scenario, work / "process", args.cpus, args.limit, engine),
                                        args.cpus)}
        record = read_case_record(next((work / "ray" / "cases").glob("*.json")))
        bare = {"process": _driver_overhead(work / "bare-process", record, args.cpus, args.tasks),
                "ray": _driver_overhead(work / "bare-ray", record, args.cpus, args.tasks, executor="ray",
                                        address=address)}
    finally:
        subprocess.run([ray_cli, "stop"], capture_output=True, env=env)
        shutil.rmtree(work, ignore_errors=True)
    case_s = (figures["ray"]["case_s"] + figures["process"]["case_s"]) / 2
    held_s = case_s + args.cpus * bare["ray"]["wall_s_per_task"]
    fixed_s = max(0.0, figures["ray"]["wall_s"] - args.limit * held_s / args.cpus)
    driver_s = bare["ray"]["driver_cpu_s_per_task"]
    projection = {nodes: startup_s + fixed_s + max(args.night * held_s / (nodes * args.node_cores),
                                                   args.night * driver_s) for nodes in NODES}
    for name, row in figures.items():
        print(f"{name:8s} {row['cases']} cases in {row['wall_s']:.1f} s on {args.cpus} slots: case "
              f"{row['case_s']:.2f} s, slot held {row['slot_s']:.2f} s beyond it per case")
    for name, row in bare.items():
        print(f"{name:8s} {row['tasks']} no-op cases: {row['wall_s_per_task'] * 1000:.1f} ms wall and "
              f"{row['driver_cpu_s_per_task'] * 1000:.1f} ms driver CPU per case (its main thread "
              f"{row['driver_thread_s_per_task'] * 1000:.1f} ms)")
    print(f"ray/process: case cost x{figures['ray']['case_s'] / figures['process']['case_s']:.2f}, no-op wall x"
          f"{bare['ray']['wall_s_per_task'] / bare['process']['wall_s_per_task']:.2f}, driver CPU x"
          f"{bare['ray']['driver_cpu_s_per_task'] / bare['process']['driver_cpu_s_per_task']:.2f}; cluster start "
          f"{startup_s:.1f} s, fixed {fixed_s:.1f} s")
    for nodes, wall in projection.items():
        print(f"projected {args.night} cases on {nodes} x {args.node_cores} cores: {wall / 3600:.2f} h")
    print(json.dumps({"engine": engine, "executors": figures, "bare": bare, "startup_s": startup_s, "fixed_s": fixed_s,
                      "node_cores": args.node_cores, "night": args.night, "projected_wall_s": projection}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
