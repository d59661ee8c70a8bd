"""Ray-engine throughput: cast_raw (engine baseline) vs cast (full contract), per engine.

Scene: a ~160k-triangle world (a displaced ground grid plus boxes standing on
it) and optionally moving actors.  Rays: a 64-laser rotating LiDAR at 3 m,
4000 azimuth steps (256k rays), cast in scan-line order (one laser's sweep
contiguous, the order docs/ARCHITECTURE.md's performance notes ask for) and shuffled.

Prints one line per measurement and, last, one JSON list of records::

    {"engine", "call", "order", "scene", "mrays_s", "ms", "rays", "triangles"}

``call`` is "raw" (``cast_raw``: static scene, t_hit only, the engine's
default ``coherent="auto"``), for mitsuba also "raw_coherent" /
"raw_incoherent" (``ray_intersect_preliminary(coherent=True / False)``
forced; raw_coherent on scan-line rays is docs/ARCHITECTURE.md's ~44 Mrays/s baseline),
or "cast" (the full contract: ids, primitives, normals, uv, per-ray times,
moving actors in the "moving" scene).  Best of ``--repeat`` runs after one
warm-up.  Run: ``python benchmarks/bench_engines.py [--repeat 5]``.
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

from railcert.harness.frames import rotation_rpy  # noqa: E402
from railcert.sensors.engines import MeshInstance, available_engines, make_engine  # noqa: E402
from railcert.sensors.engines.testing import box_mesh, constant_velocity, grid_mesh  # noqa: E402


def build_scene(rng, moving: bool) -> list[MeshInstance]:
    """Ground grid (2 x 260 x 260 = 135k triangles) + 2000 boxes (24k) [+ 4 moving boxes]."""
    v, f = grid_mesh(260, 260, 200.0, 200.0, height=lambda x, y: 0.05 * np.sin(0.3 * x) * np.cos(0.2 * y))
    meshes = [MeshInstance(0, v, f)]
    for k in range(2000):
        size = rng.uniform(0.3, 2.5, 3)
        bv, bf = box_mesh([-size[0] / 2, -size[1] / 2, 0.0], [size[0] / 2, size[1] / 2, size[2]])
        r = np.asarray(rotation_rpy(0.0, 0.0, rng.uniform(-np.pi, np.pi)))
        pos = rng.uniform(-95, 95, 2)
        while np.hypot(*pos) < 4.0:  # keep the sensor's own spot free
            pos = rng.uniform(-95, 95, 2)
        meshes.append(MeshInstance(k + 1, bv @ r.T + [pos[0], pos[1], 0.0], bf))
    if moving:
        for k in range(4):
            bv, bf = box_mesh([-2.0, -0.9, 0.0], [2.0, 0.9, 1.6])  # car-sized
            start = [rng.uniform(-30, 30), rng.uniform(-30, 30), 0.0]
            meshes.append(MeshInstance(10_000 + k, bv, bf, motion=constant_velocity(start, [10.0, -5.0, 0.0], 0.2)))
    return meshes


def lidar_rays(n_lasers: int = 64, n_azimuth: int = 4000, rotation_s: float = 0.1):
    """Rays of one rotation in scan-line order (laser-major) with per-ray firing times."""
    elevation = np.radians(np.linspace(-24.8, 2.0, n_lasers))
    azimuth = np.linspace(-np.pi, np.pi, n_azimuth, endpoint=False) + 1e-4  # off the grid lines
    el, az = np.meshgrid(elevation, azimuth, indexing="ij")
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)
    o = np.tile([0.0, 0.0, 3.0], (len(d), 1))
    times = np.tile(np.linspace(0.0, rotation_s, n_azimuth, endpoint=False), n_lasers)
    return o.astype(np.float32), d.astype(np.float32), times


def best_ms(fn, repeat: int) -> float:
    fn()  # warm-up: JIT kernels, lazy BVH builds, page faults
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--engines", nargs="*", default=None, help="default: every available engine")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    o, d, times = lidar_rays()
    perm = rng.permutation(len(o))
    orders = {"scanline": (o, d, times), "shuffled": (o[perm], d[perm], times[perm])}
    records = []
    for scene_name in ("static", "moving"):
        meshes = build_scene(np.random.default_rng(1), scene_name == "moving")
        triangles = sum(len(m.faces) for m in meshes)
        for name in args.engines or available_engines():
            t0 = time.perf_counter()
            engines = {"auto": make_engine(name, meshes)}
            build_s = time.perf_counter() - t0
            print(f"# {name}: {scene_name} scene, {triangles} triangles, built in {build_s:.2f} s", flush=True)
            if name == "mitsuba" and scene_name == "static":
                engines["raw_coherent"] = make_engine(name, meshes, coherent=True)
                engines["raw_incoherent"] = make_engine(name, meshes, coherent=False)
            for order, (oo, dd, tt) in orders.items():
                calls = {"cast": lambda: engines["auto"].cast(oo, dd, tt)}
                if scene_name == "static":
                    calls["raw"] = lambda: engines["auto"].cast_raw(oo, dd)
                    for key in ("raw_coherent", "raw_incoherent"):
                        if key in engines:
                            calls[key] = lambda e=engines[key]: e.cast_raw(oo, dd)
                for call, fn in calls.items():
                    ms = best_ms(fn, args.repeat)
                    rec = {
                        "engine": name, "call": call, "order": order, "scene": scene_name,
                        "mrays_s": round(len(oo) / ms / 1e3, 2), "ms": round(ms, 2),
                        "rays": len(oo), "triangles": triangles,
                    }
                    records.append(rec)
                    print(f"{name:8s} {scene_name:7s} {order:9s} {call:15s} {rec['mrays_s']:7.2f} Mrays/s "
                          f"({ms:7.2f} ms)", flush=True)
    print(json.dumps(records))
    return records


if __name__ == "__main__":
    main()
