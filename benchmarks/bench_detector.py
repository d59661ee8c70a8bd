"""The reference detector's cost per LiDAR frame, before and after issue 15, in the same run.

The frames are those a campaign worker feeds the detector: the first case of
``scenarios/person_on_track.yaml`` (10 km/h, the rig's ±60° forward sector,
noise on), ``--frames`` rotations spread evenly over the case's approach to
the person.  ``--workers`` processes (default: every core, as ``railcert
run`` starts them) each simulate a frame and run the detector on it three
times, in alternating order:

* ``before``: ``detect(dbscan="open3d", cache=False)`` -- Open3D's
  ``cluster_dbscan`` (its OpenMP thread pool) and the coarse crop's
  centreline table evaluated per frame;
* ``after``: ``detect(dbscan="railcert", cache=True)`` -- railcert's DBSCAN
  (:mod:`railcert.detectors.dbscan`, the same labels) and the table on nodes
  fixed along the track, evaluated once per case;
* ``dbscan_only``: railcert's DBSCAN, the table per frame;

timing each call's wall time and its process CPU time (OpenMP threads
included).  All must give the same detections, bit for bit (``identical``).
Wall time is what a campaign pays: on a loaded machine Open3D's parallel
loop waits for its slowest thread, so its mean is far above its median.
Each worker also splits the ``after`` call into its stages (region of
interest, crop, clustering, the rest).

The last line is one JSON object: ``{"frames", "workers", "before": {...},
"dbscan_only": {...}, "after": {...}, "ratio_mean_wall", "ratio_mean_cpu",
"stages_ms", "identical", "load_average"}`` with ``median_wall_ms``,
``mean_wall_ms``, ``median_cpu_ms``, ``mean_cpu_ms`` per variant (ratios:
before over after).  Run: ``python benchmarks/bench_detector.py [--frames 30]
[--workers 2]``.

``--baseline REV`` instead compares this checkout's code with the code of git
revision ``REV`` (the per-frame work cut without changing a bit, issue 15):
one case (``--case``, default the first) runs as a campaign worker runs it
(``railcert.harness.caserun.compute_case``) with a detector that records
every :class:`~railcert.detectors.api.DetectorInput` it gets (consecutive
frames, so what the detector keeps across a case's frames counts as in a
campaign); then two processes, one importing this checkout and one ``git
archive REV`` (first on ``sys.path``), run ``detect()`` with its defaults on
those same inputs, ``--rounds`` times each, alternating, one process at a
time.  The last line is then ``{"case_id", "frames", "rounds", "revision",
"current": {...}, "baseline": {...}, "ratio_median_cpu", "ratio_mean_cpu",
"ratio_median_wall", "identical", "load_average"}`` (ratios: baseline over
current; ``identical``: every detection's every field, floats by their bits,
the same in both).  Run: ``python benchmarks/bench_detector.py --baseline
HEAD~3 [--case e205344be1c8] [--rounds 6]``.
"""

from __future__ import annotations

import portable  # noqa: F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)

import argparse
import json
import multiprocessing
import os
import pathlib
import pickle
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
#: The code a --baseline timing process imports (an exported revision); else this checkout.
_CODE = os.environ.get("BENCH_DETECTOR_CODE")
sys.path.insert(0, _CODE or str(ROOT))

VARIANTS = {"before": {"dbscan": "open3d", "cache": False}, "dbscan_only": {"dbscan": "railcert", "cache": False},
            "after": {"dbscan": "railcert", "cache": True}}


def _key(detections) -> list:
    return [(d.centre_m, d.size_m, d.yaw_rad, d.label, d.in_clearance,
             {name: index.tolist() for name, index in d.points.items()}) for d in detections]


def _stages(lo, inp) -> dict[str, float]:
    """CPU seconds of the ``after`` call's stages on one input."""
    options = VARIANTS["after"]
    times = {}
    start = time.process_time()
    roi = lo.region_of_interest(inp)
    times["roi"] = time.process_time() - start
    start = time.process_time()
    parts = [lo.crop_frame(frame, inp, roi, cache=options["cache"]) for frame in inp.frames.values()]
    times["crop"] = time.process_time() - start
    points = np.concatenate([np.column_stack([p.s_m, p.lateral_m, p.height_m]) for p in parts])
    start = time.process_time()
    lo.cluster_points(points, dbscan=options["dbscan"])
    times["cluster"] = time.process_time() - start
    return times


def worker(args: tuple) -> dict:
    """Simulate the frames of the case and time both variants of the detector on each (one process)."""
    scenario, frames, seed_offset = args
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    from railcert import expand, load_scenario
    from railcert.detectors import lidar_obstacle as lo
    from railcert.detectors.api import DetectorInput, TrackKnowledge
    from railcert.harness.scan import build_case_world, scan_case
    from railcert.sensors.engines import default_engine_name, make_engine

    spec = load_scenario(scenario)
    case = expand(spec)[0]
    world = build_case_world(spec, case)
    knowledge = TrackKnowledge.from_world(world)
    engine = make_engine(default_engine_name(), world.to_mesh_instances())
    person = next(obj for obj in spec.resolve(case.axis_indices).world.objects)
    speed = world.spec.train.speed_mps
    duration = (person.placement.s_m - world.spec.train.start_s_m) / speed
    wall = {name: [] for name in VARIANTS}
    cpu = {name: [] for name in VARIANTS}
    stages: dict[str, list[float]] = {}
    identical = True
    for k in range(frames):
        start_s = round((k + 0.5 * seed_offset / max(frames, 1)) * duration / frames, 1)
        frame = scan_case(spec, case, "roof_lidar", time_s=start_s, world=world, engine=engine)
        t = start_s + 0.1
        inp = DetectorInput(time_s=t, frames={"roof_lidar": frame}, train_pose=world.train_pose_at([t])[0],
                            train_s_m=float(world.train.s_at([t])[0]), speed_mps=speed, track=knowledge)
        found = {}
        for name in (list(VARIANTS) if k % 2 == 0 else list(VARIANTS)[::-1]):
            w0, c0 = time.perf_counter(), time.process_time()
            found[name] = lo.detect(inp, **VARIANTS[name])
            wall[name].append(time.perf_counter() - w0)
            cpu[name].append(time.process_time() - c0)
        identical &= _key(found["before"]) == _key(found["after"]) == _key(found["dbscan_only"])
        for stage, seconds in _stages(lo, inp).items():
            stages.setdefault(stage, []).append(seconds)
    return {"wall": wall, "cpu": cpu, "stages": stages, "identical": identical}


def _bits(value):
    """A detection field in a form that compares bit for bit (floats by their hex).

    ``railcert.harness.testing.bit_key``'s rule, kept here because :func:`time_inputs` runs with a baseline
    revision's railcert on the path, which may not have that function.
    """
    if isinstance(value, float):
        return value.hex()
    if isinstance(value, (tuple, list)):
        return [_bits(v) for v in value]
    if isinstance(value, dict):
        return {k: _bits(v) for k, v in sorted(value.items())}
    if isinstance(value, np.ndarray):
        return [value.dtype.str, list(value.shape), value.tobytes().hex()]
    return value


def record_inputs(scenario: str, case_id: str | None, path: pathlib.Path) -> tuple[str, int]:
    """Run one case as a campaign worker does and pickle every DetectorInput its detector gets to ``path``."""
    from railcert import expand, load_scenario
    from railcert.detectors import lidar_obstacle as lo
    from railcert.detectors.api import register_detector
    from railcert.harness import caserun

    case_id = case_id or expand(load_scenario(scenario))[0].case_id
    inputs = []

    def recorder(inp):
        inputs.append(inp)
        return lo.detect(inp)

    register_detector("bench-detector-recorder", recorder)
    caserun.init_worker(1)
    result = caserun.compute_case(scenario, 1_000_000, case_id, "mitsuba", "bench-detector-recorder")
    if result.record.get("crash"):
        raise SystemExit(f"case {case_id} crashed: {result.record.get('error')}")
    with open(path, "wb") as f:
        pickle.dump(inputs, f, protocol=pickle.HIGHEST_PROTOCOL)
    return case_id, len(inputs)


def time_inputs(inputs_path: str, rounds: int, out_path: str) -> None:
    """In this process's code: ``detect()`` (defaults) on the recorded inputs, ``rounds`` times; JSON to ``out_path``."""
    from railcert.detectors import lidar_obstacle as lo

    with open(inputs_path, "rb") as f:
        inputs = pickle.load(f)
    wall, cpu, keys = [], [], []
    for _ in range(rounds):
        keys = []
        for inp in inputs:  # in the case's order, as a campaign worker meets them
            w0, c0 = time.perf_counter(), time.process_time()
            found = lo.detect(inp)
            wall.append(time.perf_counter() - w0)
            cpu.append(time.process_time() - c0)
            keys.append([_bits((d.centre_m, d.size_m, d.yaw_rad, d.label, d.confidence, d.in_clearance,
                                dict(d.points))) for d in found])
    pathlib.Path(out_path).write_text(json.dumps({"wall": wall, "cpu": cpu, "keys": keys,
                                                  "module": lo.__file__}))


def _export(revision: str, into: pathlib.Path) -> pathlib.Path:
    """``git archive revision`` under ``into``, laid out as the installed ``railcert`` package; the sys.path entry."""
    tree = into / "tree"
    tree.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", revision], check=True, capture_output=True).stdout
    with tempfile.TemporaryFile() as f:
        f.write(archive)
        f.seek(0)
        with tarfile.open(fileobj=f) as tar:
            tar.extractall(tree, filter="data")
    package = into / "path" / "railcert"
    package.mkdir(parents=True)
    for item in (tree / "railcert").iterdir():  # railcert's own modules, then the package-dir folders
        (package / item.name).symlink_to(item)
    for name in ("harness", "sensors", "detectors", "reports"):  # pyproject.toml's package-dir
        (package / name).symlink_to(tree / name)
    return into / "path"


def compare_with_revision(args) -> int:
    """``--baseline``: this checkout's detector against revision ``args.baseline``'s on the same recorded inputs."""
    with tempfile.TemporaryDirectory(prefix="bench-detector-") as scratch:
        scratch = pathlib.Path(scratch)
        inputs = scratch / "inputs.pkl"
        case_id, frames = record_inputs(args.scenario, args.case, inputs)
        baseline_path = _export(args.baseline, scratch / "baseline")
        results = {"current": {"wall": [], "cpu": []}, "baseline": {"wall": [], "cpu": []}}
        keys, modules = {}, {}
        for round_ in range(args.rounds):
            for name in (("current", "baseline") if round_ % 2 == 0 else ("baseline", "current")):
                env = {k: v for k, v in os.environ.items() if k != "BENCH_DETECTOR_CODE"}
                if name == "baseline":  # first on sys.path, ahead of the installed (editable) railcert
                    env["BENCH_DETECTOR_CODE"] = str(baseline_path)
                out = scratch / f"{name}-{round_}.json"
                subprocess.run([sys.executable, __file__, "--time-inputs", str(inputs), "--rounds", "1", "--out",
                                str(out)], check=True, env=env, cwd=scratch)
                got = json.loads(out.read_text())
                results[name]["wall"] += got["wall"]
                results[name]["cpu"] += got["cpu"]
                keys[name], modules[name] = got["keys"], got["module"]
    if not modules["baseline"].startswith(str(baseline_path.parent)):
        raise SystemExit(f"the baseline process imported {modules['baseline']}, not revision {args.baseline}")
    report: dict = {"case_id": case_id, "frames": frames, "rounds": args.rounds, "revision": args.baseline}
    for name, times in results.items():
        report[name] = {"median_wall_ms": 1e3 * statistics.median(times["wall"]),
                        "mean_wall_ms": 1e3 * statistics.mean(times["wall"]),
                        "median_cpu_ms": 1e3 * statistics.median(times["cpu"]),
                        "mean_cpu_ms": 1e3 * statistics.mean(times["cpu"])}
    base, cur = report["baseline"], report["current"]
    report["ratio_median_cpu"] = base["median_cpu_ms"] / cur["median_cpu_ms"]
    report["ratio_mean_cpu"] = base["mean_cpu_ms"] / cur["mean_cpu_ms"]
    report["ratio_median_wall"] = base["median_wall_ms"] / cur["median_wall_ms"]
    report["identical"] = keys["baseline"] == keys["current"]
    report["load_average"] = os.getloadavg()[0]
    for name in ("baseline", "current"):
        v = report[name]
        print(f"{name:8s}: CPU median {v['median_cpu_ms']:.2f} ms, mean {v['mean_cpu_ms']:.2f} ms; wall median "
              f"{v['median_wall_ms']:.2f} ms per frame")
    print(f"case {case_id}, {frames} frames x {args.rounds} rounds; ratio {args.baseline}/current: CPU median "
          f"{report['ratio_median_cpu']:.2f}, mean {report['ratio_mean_cpu']:.2f}; identical detections: "
          f"{report['identical']}; load average {report['load_average']:.1f}")
    print(json.dumps(report))
    return 0 if report["identical"] else 1


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default=str(ROOT / "scenarios" / "person_on_track.yaml"))
    parser.add_argument("--frames", type=int, default=30, help="frames per worker")
    parser.add_argument("--workers", type=int, default=os.cpu_count(), help="concurrent worker processes")
    parser.add_argument("--baseline", metavar="REV", help="compare this checkout's detector with revision REV's")
    parser.add_argument("--case", help="--baseline: the case id (default: the scenario's first case)")
    parser.add_argument("--rounds", type=int, default=6, help="--baseline: passes over the frames per version")
    parser.add_argument("--time-inputs", help=argparse.SUPPRESS)  # the timing process of --baseline
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.time_inputs:
        time_inputs(args.time_inputs, args.rounds, args.out)
        return 0
    if args.baseline:
        return compare_with_revision(args)
    context = multiprocessing.get_context("spawn")
    with context.Pool(args.workers) as pool:
        results = pool.map(worker, [(args.scenario, args.frames, i) for i in range(args.workers)])
    report: dict = {"frames": args.frames * args.workers, "workers": args.workers}
    for name in VARIANTS:
        wall = [x for r in results for x in r["wall"][name]]
        cpu = [x for r in results for x in r["cpu"][name]]
        report[name] = {**VARIANTS[name], "median_wall_ms": 1e3 * statistics.median(wall),
                        "mean_wall_ms": 1e3 * statistics.mean(wall), "median_cpu_ms": 1e3 * statistics.median(cpu),
                        "mean_cpu_ms": 1e3 * statistics.mean(cpu)}
    before, after = report["before"], report["after"]
    report["ratio_mean_wall"] = before["mean_wall_ms"] / after["mean_wall_ms"]
    report["ratio_mean_cpu"] = before["mean_cpu_ms"] / after["mean_cpu_ms"]
    after_cpu = [x for r in results for x in r["cpu"]["after"]]
    stages = {stage: 1e3 * statistics.mean(x for r in results for x in r["stages"][stage])
              for stage in results[0]["stages"]}
    stages["rest"] = 1e3 * statistics.mean(after_cpu) - sum(stages.values())
    report["stages_ms"] = stages
    report["identical"] = all(r["identical"] for r in results)
    report["load_average"] = os.getloadavg()[0]
    for name in VARIANTS:
        v = report[name]
        print(f"{name:11s} ({v['dbscan']}, cache={v['cache']}): wall median {v['median_wall_ms']:.2f} ms, "
              f"mean {v['mean_wall_ms']:.2f} ms; CPU median {v['median_cpu_ms']:.2f} ms, "
              f"mean {v['mean_cpu_ms']:.2f} ms per frame")
    print(f"ratio before/after: mean wall {report['ratio_mean_wall']:.2f}, mean CPU {report['ratio_mean_cpu']:.2f}; "
          f"after, CPU ms per stage: " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items())
          + f"; identical detections: {report['identical']}; load average {report['load_average']:.1f}")
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    sys.exit(main())
