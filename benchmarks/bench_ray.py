"""Per-case cost and driver overhead of ``--executor ray`` beside the process pool, and a cluster projection.

Starts a local Ray head (``ray start --head``, loopback, ``--cpus`` CPUs, no
dashboard), runs the same cases of one scenario with ``--executor process``
and with ``--executor ray`` in this one process, and reports for each:

* ``case_s``: the mean time a case takes inside its worker (``timings.parquet``
  ``total_s``: world, sensors, detector, evaluation), seconds on one core;
* ``overhead_s``: the mean time per case that a worker slot is held without
  computing its case, ``(wall_s * slots - sum(case_s)) / cases``: worker
  start-up, scheduling, moving the record, the driver writing it;
* ``driver_cpu_s``: the driver's own CPU time per case (this process, not its
  workers): the serial part, which no number of nodes divides.

The projection for a night of ``--night`` cases on N nodes of ``--node-cores``
cores: ``wall(N) = startup_s + max(night * (case_s + overhead_s) / (N *
node_cores), night * driver_cpu_s)``: the cases spread over every core, but
the one driver handles every record in turn, so it caps the throughput at
``1 / driver_cpu_s`` cases per second.  The last line is one JSON object.
Run: ``python benchmarks/bench_ray.py [--limit 8] [--cpus 2]``.
"""

from __future__ import annotations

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

from railcert.harness.campaign import run_campaign

NODES = (1, 4, 16, 64)
ROOT = pathlib.Path(__file__).resolve().parents[1]


def _driver_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _measure(scenario: str, out: pathlib.Path, slots: int, **options: object) -> dict:
    cpu, start = _driver_cpu_s(), time.perf_counter()
    summary = run_campaign(scenario, out_dir=out, engine="open3d", write_report=False, progress=None,
                           workers=slots, **options)
    wall, driver = time.perf_counter() - start, _driver_cpu_s() - cpu
    case_s = [row["total_s"] for row in pq.read_table(out / "timings.parquet").to_pylist()]
    cases = summary.total
    return {"cases": cases, "wall_s": wall, "case_s": sum(case_s) / cases,
            "overhead_s": (wall * slots - sum(case_s)) / cases, "driver_cpu_s": driver / cases}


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
    parser.add_argument("--night", type=int, default=100_000, help="cases of the projected night")
    parser.add_argument("--node-cores", type=int, default=32, help="cores per node of the projected cluster")
    args = parser.parse_args(argv)

    work = pathlib.Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # short: Ray's AF_UNIX sockets live under it
    ray_cli = str(pathlib.Path(sys.executable).with_name("ray"))
    address = f"127.0.0.1:{_free_port()}"
    env = {**os.environ, "RAY_TMPDIR": str(work)}
    started = time.perf_counter()
    subprocess.run([ray_cli, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", address.split(":")[1],
                    "--num-cpus", str(args.cpus), "--include-dashboard=false", "--disable-usage-stats",
                    "--temp-dir", str(work)], check=True, capture_output=True, env=env)
    startup_s = time.perf_counter() - started
    try:
        process = _measure(args.scenario, work / "process", args.cpus, repeats=1, limit=args.limit)
        on_ray = _measure(args.scenario, work / "ray", args.cpus, repeats=1, limit=args.limit, executor="ray",
                          address=address)
    finally:
        subprocess.run([ray_cli, "stop"], capture_output=True, env=env)
        shutil.rmtree(work, ignore_errors=True)
    per_case = on_ray["case_s"] + max(on_ray["overhead_s"], 0.0)
    projection = {nodes: startup_s + max(args.night * per_case / (nodes * args.node_cores),
                                         args.night * on_ray["driver_cpu_s"]) for nodes in NODES}
    for name, row in (("process", process), ("ray", on_ray)):
        print(f"{name:8s} {row['cases']} cases in {row['wall_s']:.1f} s on {args.cpus} slots: "
              f"case {row['case_s']:.2f} s, overhead {row['overhead_s']:.2f} s, "
              f"driver CPU {row['driver_cpu_s'] * 1000:.0f} ms per case")
    print(f"ray/process: case cost x{on_ray['case_s'] / process['case_s']:.2f}, wall x"
          f"{on_ray['wall_s'] / process['wall_s']:.2f}; cluster start {startup_s:.1f} s")
    for nodes, wall in projection.items():
        print(f"projected {args.night} cases on {nodes} x {args.node_cores} cores: {wall / 3600:.2f} h")
    print(json.dumps({"process": process, "ray": on_ray, "startup_s": startup_s, "node_cores": args.node_cores,
                      "night": args.night, "projected_wall_s": projection}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
