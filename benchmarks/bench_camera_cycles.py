"""Camera frames rendered by Mitsuba (railcert's kernel, the default) and by Blender Cycles, same resolution.

The world: a straight track with sleepers, ballast, rails and a standing person 25 m ahead (the camera
tests' ``rail_world``), noon sun, a Basler scout cropped to ``--resolution`` with a 4 mm lens at 2.5 m,
``--spp`` samples per pixel, auto exposure, noise on; the ground truth computed in both (it is the same).
Each renderer renders ``--frames`` frames (seeds 0, 1, ...); the first is reported apart (Mitsuba compiles
its kernel, Cycles' worker starts and imports bpy), then the median of the others.

Prints one line per renderer, then one JSON object ``{"records": [...]}``.
Run: ``python benchmarks/bench_camera_cycles.py [--resolution 160x120] [--spp 16] [--frames 4]``.
"""

from __future__ import annotations

import portable  # noqa: F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)

import argparse
import json
import time

import numpy as np

from railcert.harness.frames import pose_matrix
from railcert.sensors.camera.model import camera_spec
from railcert.sensors.camera.render import CameraRequest, render
from railcert.sensors.camera.sky import sun_sky
from railcert.sensors.camera.tests.golden_cases import rail_world
from railcert.sensors.engines import make_engine


def bench(renderer: str, *, width: int, height: int, spp: int, frames: int) -> dict:
    """Seconds per frame of one renderer: the first frame and the median of the others."""
    world = rail_world()
    engine = make_engine(None, world.to_mesh_instances())
    pose = pose_matrix(np.eye(3), [0.0, 0.0, 2.5])
    spec = camera_spec("basler-sca1300", width_px=width, height_px=height, focal_length_mm=4.0,
                       samples_per_pixel=spp, renderer=renderer)
    sun = sun_sky(time_of_day_h=12.0)
    seconds, mean_dn = [], []
    for seed in range(frames):
        started = time.perf_counter()
        frame = render(spec, engine, lambda t: np.repeat(pose[None], len(np.atleast_1d(t)), axis=0), scene=world,
                       request=CameraRequest(start_time_s=0.0, rng=np.random.default_rng(seed), sun=sun))
        seconds.append(time.perf_counter() - started)
        mean_dn.append(float(frame.image.mean()))
    return {"renderer": renderer, "resolution": f"{width}x{height}", "spp": spp, "first_s": seconds[0],
            "median_s": float(np.median(seconds[1:])) if frames > 1 else seconds[0],
            "mean_dn": float(np.mean(mean_dn))}


def main() -> None:
    """Parse the options, run both renderers, print the results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", default="160x120")
    parser.add_argument("--spp", type=int, default=16)
    parser.add_argument("--frames", type=int, default=4)
    args = parser.parse_args()
    width, height = (int(v) for v in args.resolution.lower().split("x"))
    records = []
    for renderer in ("mitsuba", "cycles"):
        record = bench(renderer, width=width, height=height, spp=args.spp, frames=args.frames)
        records.append(record)
        print(f"{renderer:8s} {record['resolution']} spp {record['spp']}: first {record['first_s']:.2f} s, then "
              f"{record['median_s']:.2f} s/frame (median), mean DN {record['mean_dn']:.0f}")
    print(json.dumps({"records": records}))


if __name__ == "__main__":
    main()
