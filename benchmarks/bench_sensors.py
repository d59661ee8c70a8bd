"""Every sensor's frame time on a "complex scene", beside BlenSor's (thesis Table 4) and the raw engine cost.

The scene is the branch-line rig with trees, a platform, masts and a few
obstacles, about the size of the thesis's complex scene (~240k vertices).
Per sensor: ``simulate_s`` (the whole frame: rays, casts, physics, ground
truth), ``raw_cast_s`` (the engine's fastest cast, ``cast_raw``, of exactly
the rays the frame cast, captured from it) and their ratio; the depth map is
2000x2000 as in the issue.  BlenSor's times for comparison (Table 4):
Velodyne 8.462 s, Ibeo 4.943 s, ToF 5.290 s, depth map 11.721 s.

The last line is one JSON list of ``{"sensor", "model", "rays", "simulate_s",
"raw_cast_s", "ratio", "blensor_s", "runs"}`` (medians of ``runs`` runs, frame and raw cast
alternated: ``--repeat`` or more, until the sensor's frames have taken ``--min-time-s``, so that a frame of
a fraction of a millisecond, the Ibeo's, is not the median of a handful of samples), plus
``simulate_min_s``, ``raw_cast_min_s`` and ``ratio_min`` (the fastest runs:
on a shared machine other processes only ever add time, so the minima are the
steadier comparison between two versions of the code).
Run: ``python benchmarks/bench_sensors.py [--engine mitsuba|open3d]``.
"""

from __future__ import annotations

import portable  # noqa: F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SCENE = """
railcert: 1
campaign: bench-sensors
extends: {rig}
world:
  terrain: {{kind: heightfield, amplitude_m: 0.5, wavelength_m: 40}}
  trackside:
    masts: {{spacing_m: 50, lateral_m: 2.5, side: both}}
    platforms: [{{from_s_m: 30, to_s_m: 90, side: right, edge_lateral_m: 1.7}}]
    trees: {{per_100m: 20, min_lateral_m: 5, max_lateral_m: 20}}
  sensors:
    roof_lidar: {{model: velodyne-hdl64e-s2, mount: {{x_m: 0.5, z_m: 3.9}}, rate_hz: 10, sector_deg: null}}
    front_lux: {{model: ibeo-lux, mount: {{x_m: 1.0, z_m: 0.6, pitch_deg: 1.5}}, rate_hz: 12.5}}
    tof: {{model: tof-sr4000, mount: {{x_m: 1.0, z_m: 1.2, pitch_deg: 10}}, rate_hz: 30}}
    kinect: {{model: kinect-v1, mount: {{x_m: 1.0, z_m: 1.2, pitch_deg: 10}}, rate_hz: 30}}
  objects:
    - {{name: person, kind: person, height_m: 1.7, at: {{s_m: 4, lateral_m: 0.0}}}}
    - {{name: car, kind: car, at: {{s_m: 60, lateral_m: -6.0}}}}
    - {{name: deer, kind: animal, at: {{s_m: 35, lateral_m: 0.5}}}}
"""
#: Frames of each sensor before the timed ones: a fused frame's kernels are traced and recorded on an engine's
#: first two frames (``velodyne_fast``, "Replayed, not traced"), a one-off per case that its later frames, the
#: ones a campaign has most of, do not pay.
_WARM_UP_FRAMES = 2
#: The most timed runs of one sensor (``--min-time-s`` on a very fast frame).
_MAX_RUNS = 5000
BLENSOR_S = {"velodyne-hdl64e-s2": 8.462, "ibeo-lux": 4.943, "tof-sr4000": 5.290, "depthmap": 11.721}


class _Recorder:
    """Passes casts through and keeps every ray cast (for the raw cost of exactly those rays)."""

    def __init__(self, engine):
        self.engine, self.name, self.rays = engine, engine.name, []

    def cast(self, origins, directions, time=0.0, **options):
        # rays from one point stay one point (a broadcast: the engines trace them without N copies, and the raw
        # cast of the same rays may too)
        from railcert.sensors.engines.base import shared_origin

        one = shared_origin(origins)
        kept = np.array(origins, dtype=np.float32) if one is None else np.broadcast_to(one, np.shape(origins))
        self.rays.append((kept, np.array(directions, dtype=np.float32)))
        return self.engine.cast(origins, directions, time, **options)

    def cast_raw(self, origins, directions):
        return self.engine.cast_raw(origins, directions)


def _median(values):
    return float(np.median(values))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--engine", choices=("mitsuba", "open3d"), default=None)
    parser.add_argument("--repeat", type=int, default=5, help="timed runs per sensor, at least")
    parser.add_argument("--min-time-s", type=float, default=0.5,
                        help="and runs until the sensor's timed frames add up to this many seconds")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error(f"--repeat={args.repeat}: must be 1 or more")
    if not 0 <= args.min_time_s < float("inf"):
        parser.error(f"--min-time-s={args.min_time_s}: must be a finite number of seconds, 0 or more")

    from railcert import expand, load_scenario
    from railcert.harness.scan import build_case_world, scan_case
    from railcert.harness.testing import RIG, copy_rig
    from railcert.sensors.depth.depthmap import render_depth_map
    from railcert.sensors.engines import default_engine_name, make_engine

    path = pathlib.Path(tempfile.mkdtemp(prefix="railcert-bench-sensors-")) / "scene.yaml"
    copy_rig(path.parent)  # extends are confined to the scenario's folder: the rig is copied beside it
    path.write_text(SCENE.format(rig=RIG))
    spec = load_scenario(path)
    case = expand(spec)[0]
    world = build_case_world(spec, case)
    vertices = sum(len(o.vertices) for o in world.objects)
    engine = make_engine(args.engine or default_engine_name(), world.to_mesh_instances())
    print(f"scene: {vertices} vertices, {world.triangle_count} triangles, engine {engine.name}")
    results = []
    jobs = [(s.name, s.model) for s in world.spec.sensors] + [("depthmap", "depthmap")]
    for name, model in jobs:
        recorder = _Recorder(engine)
        if name == "depthmap":
            def frame(e):
                pose = world.sensor_pose_at("tof", [0.0])[0]
                return render_depth_map(e, pose, width_px=2000, height_px=2000, fov_h_deg=60.0)
        else:
            def frame(e, name=name):
                return scan_case(spec, case, name, world=world, engine=e)
        frame(recorder)  # the rays to time the raw cast on (the recorder has no fused trace: the general path)
        rays = recorder.rays
        for _ in range(_WARM_UP_FRAMES):
            frame(engine)
        simulate, raw, simulated_s = [], [], 0.0
        while len(simulate) < args.repeat or (simulated_s < args.min_time_s and len(simulate) < _MAX_RUNS):
            start = time.perf_counter()
            frame(engine)
            simulate.append(time.perf_counter() - start)
            simulated_s += simulate[-1]
            start = time.perf_counter()
            for origins, directions in rays:
                engine.cast_raw(origins, directions)
            raw.append(time.perf_counter() - start)
        n_rays = sum(len(o) for o, _ in rays)
        result = {"sensor": name, "model": model, "rays": n_rays, "simulate_s": _median(simulate),
                  "raw_cast_s": _median(raw), "ratio": _median(simulate) / _median(raw),
                  "simulate_min_s": min(simulate), "raw_cast_min_s": min(raw), "ratio_min": min(simulate) / min(raw),
                  "blensor_s": BLENSOR_S.get(model), "runs": len(simulate)}
        results.append(result)
        blensor = f", BlenSor {result['blensor_s']} s" if result["blensor_s"] else ""
        print(f"{name} ({model}): {n_rays} rays, frame {result['simulate_s'] * 1e3:.1f} ms, raw cast "
              f"{result['raw_cast_s'] * 1e3:.1f} ms, ratio {result['ratio']:.2f} (fastest runs: "
              f"{result['simulate_min_s'] * 1e3:.1f} / {result['raw_cast_min_s'] * 1e3:.1f} ms, "
              f"{result['ratio_min']:.2f}; {len(simulate)} runs){blensor}")
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    sys.exit(main())
