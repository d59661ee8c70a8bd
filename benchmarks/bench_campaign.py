"""Cases per minute for a shipped campaign, and where the time goes; optionally against a baseline tree.

Runs ``scenarios/person_on_track.yaml`` (all 675 cases by default; ``--repeats 1``: the README's 135-case
job; ``--every K``: every K-th case of those, a subset whose speeds, heights, positions and postures are in
the campaign's proportions when K is prime to 5 and 3) through ``railcert run`` on all cores and reads
``timings.parquet``: world build (geometry and acceleration structures), sensor simulation, detection,
evaluation, and the rest (I/O, process start, result files).  Targets on the 2-core development machine
(issue 15): the full campaign in at most 5 minutes, the README's 135-case job in at most 1 minute.

``--tree DIR`` (repeatable) runs the same cases with the railcert sources at ``DIR`` instead (a ``git archive
COMMIT | tar -x -C DIR`` of a baseline, say), one tree after another in the order given, each in its own
``railcert run`` process whose workers import that tree (a folder of symlinks on ``PYTHONPATH`` mapping the
``railcert.*`` packages to the tree's folders, ahead of the editable install); ``--tree .`` is this checkout.
A subset's wall time is extrapolated to the whole campaign as ``wall * cases_total / cases_run`` (the
per-case cost is the same on average; the subset's own tail is part of its wall).

The last line is one JSON object: ``{"campaign", "runs": [{"tree", "cases", "cases_total", "workers",
"wall_s", "cases_per_min", "extrapolated_wall_s", "world_s", "simulate_s", "detect_s", "evaluate_s",
"other_s", "slowest_case_s", "frames", "simulate_ms_per_frame", "detect_ms_per_frame"}]}`` (the stage
figures are summed over cases, in seconds of the workers; per frame: over the LiDAR frames the cases
simulated).  Run: ``python benchmarks/bench_campaign.py [--repeats 1] [--every 7] [--workers 2] [--tree
DIR ...]``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: railcert's import packages and the tree folders they live in (pyproject.toml's package-dir).
PACKAGES = {"harness": "harness", "sensors": "sensors", "detectors": "detectors", "reports": "reports"}
STAGES = ("world_s", "simulate_s", "detect_s", "evaluate_s")


def site_for(tree: pathlib.Path, where: pathlib.Path) -> pathlib.Path:
    """A folder with a ``railcert`` package whose files and subpackages are symlinks into ``tree``."""
    package = where / "railcert"
    package.mkdir(parents=True)
    for entry in (tree / "railcert").iterdir():
        if entry.name != "__pycache__":
            (package / entry.name).symlink_to(entry.resolve())
    for name, folder in PACKAGES.items():
        (package / name).symlink_to((tree / folder).resolve(), target_is_directory=True)
    return where


def case_ids(scenario: str, repeats: int | None, every: int) -> tuple[list[str], int]:
    """The ids of the cases to run (every ``every``-th of the first ``repeats`` repeats) and how many those are."""
    from railcert import expand, load_scenario
    from railcert.harness.campaign import select_cases

    cases = select_cases(expand(load_scenario(scenario)), repeats=repeats)
    return [case.case_id for case in cases[::every]], len(cases)


def run_tree(tree: pathlib.Path | None, scenario: str, ids: list[str], workers: int, out: pathlib.Path) -> float:
    """Wall seconds of ``railcert run`` of ``ids`` with the sources of ``tree`` (None: this checkout)."""
    env = dict(os.environ)
    if tree is not None:
        site = site_for(tree, out.parent / f"{out.name}-site")
        env["PYTHONPATH"] = os.pathsep.join([str(site), *filter(None, [env.get("PYTHONPATH")])])
    command = [sys.executable, "-m", "railcert", "run", scenario, "--out", str(out), "--workers", str(workers),
               "--cases", *ids]
    start = time.perf_counter()
    result = subprocess.run(command, env=env, cwd=tempfile.gettempdir(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - start
    if result.returncode not in (0, 1):  # 1: a requirement failed, as the README's run does
        raise SystemExit(f"railcert run with tree {tree or ROOT} exited {result.returncode}:\n{result.stderr[-2000:]}")
    return wall


def summarise(out: pathlib.Path, wall: float, total: int, workers: int, tree: str) -> dict:
    import pyarrow.parquet as pq

    timings = pq.read_table(out / "timings.parquet").to_pylist()
    stages = {name: sum(row.get(name) or 0.0 for row in timings) for name in (*STAGES, "total_s")}
    frames = sum(row.get("frames") or 0 for row in pq.read_table(out / "results.parquet").to_pylist())
    cases = len(timings)
    return {"tree": tree, "cases": cases, "cases_total": total, "workers": workers, "wall_s": wall,
            "cases_per_min": 60.0 * cases / wall, "extrapolated_wall_s": wall * total / cases,
            **{name: stages[name] for name in STAGES},
            "other_s": stages["total_s"] - sum(stages[name] for name in STAGES),
            "slowest_case_s": max(row.get("total_s") or 0.0 for row in timings), "frames": frames,
            "simulate_ms_per_frame": 1e3 * stages["simulate_s"] / max(frames, 1),
            "detect_ms_per_frame": 1e3 * stages["detect_s"] / max(frames, 1)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default=str(ROOT / "scenarios" / "person_on_track.yaml"))
    parser.add_argument("--repeats", type=int, default=None, help="only the first K repeats (default: all)")
    parser.add_argument("--every", type=int, default=1, help="every K-th of those cases (default: all)")
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument("--tree", type=pathlib.Path, action="append", default=None, metavar="DIR",
                        help="railcert sources to run instead of this checkout (repeatable; '.' is this checkout)")
    args = parser.parse_args(argv)
    ids, total = case_ids(args.scenario, args.repeats, max(1, args.every))
    work = pathlib.Path(tempfile.mkdtemp(prefix="railcert-bench-campaign-"))
    runs = []
    for number, tree in enumerate(args.tree or [None]):
        own = None if tree is None or tree.resolve() == ROOT else tree.resolve()
        out = work / f"run-{number}"
        wall = run_tree(own, args.scenario, ids, args.workers, out)
        run = summarise(out, wall, total, args.workers, str(own or ROOT))
        runs.append(run)
        print(f"{run['tree']}: {run['cases']} of {total} cases in {wall:.0f} s ({run['cases_per_min']:.0f} "
              f"cases/min, {args.workers} workers; all {total}: ~{run['extrapolated_wall_s']:.0f} s); per-case "
              f"stages summed: world {run['world_s']:.0f} s, simulation {run['simulate_s']:.0f} s, detection "
              f"{run['detect_s']:.0f} s, evaluation {run['evaluate_s']:.0f} s, other {run['other_s']:.0f} s; "
              f"slowest case {run['slowest_case_s']:.1f} s; per LiDAR frame: simulation "
              f"{run['simulate_ms_per_frame']:.1f} ms, detection {run['detect_ms_per_frame']:.1f} ms; "
              f"run directory {out}")
    print(json.dumps({"campaign": pathlib.Path(args.scenario).stem, "runs": runs}))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    sys.exit(main())
