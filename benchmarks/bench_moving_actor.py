"""A person crossing the track against the same person standing: what a moving actor costs a LiDAR frame.

The branch-line rig (``scenarios/common/branch_line.yaml``: the HDL-64E S2 on the roof, the campaign's forward
sector, noise on, the train at 40 km/h) with one adult ``--distance-m`` (30) ahead, 2 m left of the centreline,
once standing and once crossing towards the track at ``--lateral-mps`` (1.5: a brisk walk).  Both frames go
through ``scan_case`` on the engine a campaign builds, at 0.1 s steps, alternated, ``--repeat`` of each after
two of each untimed.  A moving actor is posed once per simulation block, at the block's pose time
(:meth:`railcert.sensors.lidar.scan.ScanStart.object_times_s`, issue 15; until 2026-12-25 at every distinct
firing time), its poses a table in the fused kernels' inputs, so its frames replay the recorded kernels as a
standing person's do (:mod:`railcert.sensors.lidar.velodyne_fast`; until 2026-12-25 they were traced anew).

Printed: each frame's median and fastest time, ``ratio = crossing_s / standing_s``, the returns on the person
in the first frame of each; the last line is one JSON object ``{"engine", "standing_s", "crossing_s",
"ratio", "standing_min_s", "crossing_min_s", "person_points_standing", "person_points_crossing", "repeat"}``.
Run: ``python benchmarks/bench_moving_actor.py``.
"""

from __future__ import annotations

import portable  # noqa: F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)

import argparse
import json
import pathlib
import shutil
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from railcert import expand, load_scenario  # noqa: E402
from railcert.harness.scan import build_case_world, scan_case  # noqa: E402
from railcert.sensors.engines import make_engine  # noqa: E402

#: The rig with one person; ``{motion}`` is empty (standing) or the crossing's motion.
SCENARIO = """
railcert: 1
campaign: bench-moving-actor
extends: common/branch_line.yaml
world:
  train: {{speed_kmh: 40, start_s_m: 0}}
  objects:
    - {{name: person, kind: person, height_m: 1.7, posture: standing, facing_deg: 90,
       at: {{s_m: {distance_m!r}, lateral_m: -2.0}}{motion}}}
"""


def _frames(workdir: pathlib.Path, name: str, engine_name: str, distance_m: float, motion: str):
    path = workdir / "scenarios" / f"{name}.yaml"
    path.write_text(SCENARIO.format(distance_m=distance_m, motion=motion))
    spec = load_scenario(path)
    case = expand(spec)[0]
    world = build_case_world(spec, case)
    engine = make_engine(engine_name, world.to_mesh_instances())
    person = world.object_id("person")

    def frame(time_s: float):
        return scan_case(spec, case, "roof_lidar", world=world, engine=engine, time_s=time_s)

    return frame, int((frame(0.0).points["object_id"] == person).sum())


def measure(engine_name: str, repeat: int, distance_m: float, lateral_mps: float) -> dict:
    workdir = pathlib.Path(tempfile.mkdtemp(prefix="railcert-bench-"))
    try:
        # extends are confined to the scenario's folder: the benchmark's files sit in a copy of scenarios/
        shutil.copytree(ROOT / "scenarios", workdir / "scenarios")
        standing, standing_points = _frames(workdir, "standing", engine_name, distance_m, "")
        crossing, crossing_points = _frames(workdir, "crossing", engine_name, distance_m,
                                            f", motion: {{lateral_mps: {lateral_mps!r}}}")
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    times = {"standing": [], "crossing": []}
    for k in range(repeat + 2):
        for name, frame in (("standing", standing), ("crossing", crossing)):
            start = time.perf_counter()
            frame(0.1 * k)
            if k >= 2:  # the first two of each trace and record their kernels
                times[name].append(time.perf_counter() - start)
    result = {"engine": engine_name, "repeat": repeat, "person_points_standing": standing_points,
              "person_points_crossing": crossing_points}
    for name, values in times.items():
        result[f"{name}_s"], result[f"{name}_min_s"] = float(np.median(values)), float(np.min(values))
    result["ratio"] = result["crossing_s"] / result["standing_s"]
    return result


def _positive(parser: argparse.ArgumentParser, name: str, value: float) -> None:
    if not np.isfinite(value) or value <= 0:
        parser.error(f"--{name}={value!r}: must be a finite number above 0")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=21, help="timed frames of each (median)")
    parser.add_argument("--engine", default="mitsuba", choices=("mitsuba", "open3d"), help="ray engine")
    parser.add_argument("--distance-m", type=float, default=30.0, help="the person's distance ahead, m")
    parser.add_argument("--lateral-mps", type=float, default=1.5, help="the crossing's speed, m/s")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error(f"--repeat={args.repeat}: must be 1 or more")
    _positive(parser, "distance-m", args.distance_m)
    _positive(parser, "lateral-mps", args.lateral_mps)
    result = measure(args.engine, args.repeat, args.distance_m, args.lateral_mps)
    print(f"{args.engine}: standing {result['standing_s'] * 1e3:.2f} ms (fastest {result['standing_min_s'] * 1e3:.2f}),"
          f" crossing {result['crossing_s'] * 1e3:.2f} ms (fastest {result['crossing_min_s'] * 1e3:.2f}), ratio "
          f"{result['ratio']:.2f}; returns on the person {result['person_points_standing']} standing, "
          f"{result['person_points_crossing']} crossing (first frame)")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
