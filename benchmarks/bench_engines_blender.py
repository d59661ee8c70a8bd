"""Blender's BVH engine beside Mitsuba and Open3D on the same rays, ratios in the same run.

Scene and rays as ``bench_engines.py`` (a 159k-triangle ground with 2000 boxes, optionally 4 moving
actors; a 64-laser rotation at 3 m), with fewer azimuth steps (``--azimuth``, default 1000: 64,000 rays)
because Blender's ``BVHTree.ray_cast`` answers one ray per Python call in the worker.  Also measured: the
worker's start (spawn + ``import bpy``, the first request) and each engine's build.

Prints one line per measurement, then the ratios ``blender ms / other ms`` per call, then one JSON
object ``{"records": [...], "ratios": [...], "worker_start_s": ...}``.
Run: ``python benchmarks/bench_engines_blender.py [--repeat 3] [--azimuth 1000]``.
"""

from __future__ import annotations

import portable  # noqa: F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_engines import best_ms, build_scene, lidar_rays  # noqa: E402

from railcert.harness.blender import BlenderWorker  # noqa: E402
from railcert.sensors.engines import make_engine  # noqa: E402

ENGINES = ("mitsuba", "open3d", "blender")


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--azimuth", type=int, default=1000, help="azimuth steps of the rotation (64 lasers each)")
    args = parser.parse_args(argv)
    o, d, times = lidar_rays(n_azimuth=args.azimuth)
    perm = np.random.default_rng(0).permutation(len(o))
    worker = BlenderWorker()
    t0 = time.perf_counter()
    worker.request("ping")
    worker_start_s = time.perf_counter() - t0
    print(f"# blender worker started in {worker_start_s:.2f} s", flush=True)
    records = []
    for scene in ("static", "moving"):
        meshes = build_scene(np.random.default_rng(1), scene == "moving")
        triangles = sum(len(m.faces) for m in meshes)
        for name in ENGINES:
            t0 = time.perf_counter()
            engine = make_engine(name, meshes, **({"worker": worker} if name == "blender" else {}))
            build_s = time.perf_counter() - t0
            calls = {"cast scanline": lambda: engine.cast(o, d, times),
                     "cast shuffled": lambda: engine.cast(o[perm], d[perm], times[perm])}
            if scene == "static":
                calls["raw scanline"] = lambda: engine.cast_raw(o, d)
            for call, fn in calls.items():
                ms = best_ms(fn, args.repeat)
                records.append({"engine": name, "scene": scene, "call": call, "ms": round(ms, 2),
                                "mrays_s": round(len(o) / ms / 1e3, 3), "rays": len(o), "triangles": triangles,
                                "build_s": round(build_s, 3)})
                print(f"{name:8s} {scene:7s} {call:14s} {len(o) / ms / 1e3:8.3f} Mrays/s ({ms:9.2f} ms); "
                      f"built in {build_s:.2f} s", flush=True)
    worker.close()
    ratios = []
    for rec in records:
        if rec["engine"] == "blender":
            continue
        blender = next(r for r in records if r["engine"] == "blender" and r["scene"] == rec["scene"]
                       and r["call"] == rec["call"])
        ratios.append({"scene": rec["scene"], "call": rec["call"], "vs": rec["engine"],
                       "blender_slower_x": round(blender["ms"] / rec["ms"], 1)})
        print(f"blender / {rec['engine']:8s} {rec['scene']:7s} {rec['call']:14s} {blender['ms'] / rec['ms']:6.1f}x")
    result = {"records": records, "ratios": ratios, "worker_start_s": round(worker_start_s, 2)}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
