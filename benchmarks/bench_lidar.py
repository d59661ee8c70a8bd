"""One full HDL-64E S2 rotation on the standard branch-line world, per engine.

The world is the first case of ``scenarios/person_on_track.yaml`` (the shared
branch-line rig: metre gauge, 49E1 rails, sleepers, ballast, ground and masts;
≥ 150k triangles) with the train moving and noise on, and the full 360°
rotation (the campaign's forward sector option switched off).  For each engine:

* ``raw_cast_s``: the engine's fastest cast of exactly the rays the simulation
  casts (captured from it), against the static scene, t only; for Mitsuba the
  better of ``coherent=True`` and the engine's automatic choice, rays in
  scan-line order;
* ``simulate_s``: the whole frame: ray generation, per-block sensor poses,
  the full cast with ids and normals, eq. 6.1 detection, eq. 6.2 noise and
  the point records;
* ``ratio = simulate_s / raw_cast_s`` and ``rays_per_s = rays / simulate_s``.

Each figure is the median of ``--repeat`` runs after a warm-up.  The last
line is one JSON list of ``{"engine", "rays", "raw_cast_s", "simulate_s",
"ratio", "rays_per_s"}``.  Run: ``python benchmarks/bench_lidar.py``.
For scale, BlenSor needed 6.158 s per rotation (thesis Table 3).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from railcert import expand, load_scenario  # noqa: E402
from railcert.harness.scan import build_case_world, scan_case  # noqa: E402
from railcert.sensors.engines import available_engines, make_engine  # noqa: E402

BLENSOR_S = 6.158


class _Recorder:
    """Passes casts through to an engine and keeps the last rays (to time the raw cast on exactly them)."""

    def __init__(self, engine):
        self.engine = engine
        self.name = engine.name
        self.rays = None

    def cast(self, origins, directions, time=0.0, **options):
        self.rays = (np.array(origins), np.array(directions))
        return self.engine.cast(origins, directions, time, **options)


#: The shipped campaign with the full 360° rotation (the rig fires a forward sector only).
FULL_ROTATION = """
railcert: 1
campaign: bench-lidar
extends: {campaign}
world:
  sensors:
    roof_lidar: {{sector_deg: null}}
"""


def measure(engine_name: str, repeat: int, workdir: pathlib.Path) -> dict:
    # extends are confined to the scenario's folder: the benchmark's file sits in a copy of scenarios/
    shutil.copytree(ROOT / "scenarios", workdir / "scenarios", dirs_exist_ok=True)
    path = workdir / "scenarios" / "bench_lidar.yaml"
    path.write_text(FULL_ROTATION.format(campaign="person_on_track.yaml"))
    spec = load_scenario(path)
    case = expand(spec)[0]
    world = build_case_world(spec, case)
    meshes = world.to_mesh_instances()
    engine = make_engine(engine_name, meshes)
    recorder = _Recorder(engine)
    frame = scan_case(spec, case, "roof_lidar", world=world, engine=recorder)
    origins, directions = recorder.rays
    raw_engines = [engine]
    if engine_name == "mitsuba":
        raw_engines.append(make_engine(engine_name, meshes, coherent=True))
    raw_times, simulate_times = [], []
    for _ in range(repeat + 1):
        best = np.inf
        for raw_engine in raw_engines:
            start = time.perf_counter()
            raw_engine.cast_raw(origins, directions)
            best = min(best, time.perf_counter() - start)
        raw_times.append(best)
        start = time.perf_counter()
        scan_case(spec, case, "roof_lidar", world=world, engine=engine)
        simulate_times.append(time.perf_counter() - start)
    raw = float(np.median(raw_times[1:]))
    simulate = float(np.median(simulate_times[1:]))
    return {"engine": engine_name, "rays": int(len(origins)), "raw_cast_s": raw, "simulate_s": simulate,
            "ratio": simulate / raw, "rays_per_s": len(origins) / simulate, "points": int(len(frame.points)),
            "triangles": int(world.triangle_count)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=9, help="timed runs per figure (median)")
    parser.add_argument("--engine", action="append", choices=("mitsuba", "open3d"),
                        help="engine to measure (repeatable; default all available)")
    args = parser.parse_args(argv)
    import tempfile

    results = []
    workdir = pathlib.Path(tempfile.mkdtemp(prefix="railcert-bench-"))
    for name in args.engine or available_engines():
        result = measure(name, args.repeat, workdir)
        results.append(result)
        print(f"{name}: {result['rays']} rays, {result['triangles']} triangles, {result['points']} points: "
              f"raw cast {result['raw_cast_s'] * 1e3:.2f} ms, simulate {result['simulate_s'] * 1e3:.2f} ms, "
              f"ratio {result['ratio']:.2f}, {result['rays_per_s'] / 1e6:.1f} Mrays/s, "
              f"{BLENSOR_S / result['simulate_s']:.0f}x BlenSor's {BLENSOR_S} s")
    keys = ("engine", "rays", "raw_cast_s", "simulate_s", "ratio", "rays_per_s")
    print(json.dumps([{key: result[key] for key in keys} for result in results]))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    sys.exit(main())
