"""One full HDL-64E S2 rotation on the standard branch-line world in clear air, fog, rain and snow.

The world and rig are those of ``benchmarks/bench_lidar.py`` (the first case
of ``scenarios/person_on_track.yaml``, full 360° rotation, train moving,
noise on).  The rotation's ``simulate`` call is built once as
``railcert.harness.scan.scan_case`` makes it and then repeated with ``request.weather``
(railcert.sensors.weather):

* ``none``: ``weather=None`` (today's model, the baseline);
* ``clear``: ``{kind: clear}`` through the weather path (the same frame);
* ``fog-80``, ``fog-500``: visibility 80 m and 500 m;
* ``rain-20``, ``rain-100``: 20 and 100 mm/h;
* ``snow-1``, ``snow-5``: 1 and 5 mm/h water equivalent.

Per weather: the median ``simulate_s`` of ``--repeat`` runs after a warm-up
(the first call also builds the weather's cached tables: ``first_s``), the
overhead against ``none``, the points and the weather returns.  The last
line is one JSON object ``{"engine", "rays", "results": [{"weather",
"simulate_s", "first_s", "overhead", "points", "weather_points",
"hard_points"}, ...]}``.  Run: ``python benchmarks/bench_weather.py``.
"""

from __future__ import annotations

import portable  # noqa: F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)

import argparse
import dataclasses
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
from railcert.harness.scan import build_case_world, scan_case, scene_optics  # noqa: E402
from railcert.sensors.engines import available_engines, make_engine  # noqa: E402
from railcert.sensors.lidar import draw_laser_bias  # noqa: E402
from railcert.sensors.range import FrameRequest  # noqa: E402
from railcert.sensors.rig import sensor_model_of  # noqa: E402

WEATHERS = {
    "none": None,
    "clear": {"kind": "clear"},
    "fog-80": {"kind": "fog", "visibility_m": 80.0},
    "fog-500": {"kind": "fog", "visibility_m": 500.0},
    "rain-20": {"kind": "rain", "rate_mm_h": 20.0},
    "rain-100": {"kind": "rain", "rate_mm_h": 100.0},
    "snow-1": {"kind": "snow", "rate_mm_h": 1.0},
    "snow-5": {"kind": "snow", "rate_mm_h": 5.0},
}

#: The shipped campaign with the full 360° rotation (the rig fires a forward sector only).
FULL_ROTATION = """
railcert: 1
campaign: bench-weather
extends: {campaign}
world:
  sensors:
    roof_lidar: {{sector_deg: null}}
"""


def capture_rotation(engine_name: str, workdir: pathlib.Path):
    """The roof LiDAR's rotation as ``scan_case`` simulates it: (simulate, args, scene, request, rays, triangles).

    The call is rebuilt from the sensor-model registry and the scan's per-world scene (the same descriptor,
    spec, scene and instance bias ``scan_case`` uses), so it is timed without scan_case's own work.
    """
    # extends are confined to the scenario's folder: the benchmark's file sits in a copy of scenarios/
    shutil.copytree(ROOT / "scenarios", workdir / "scenarios", dirs_exist_ok=True)
    path = workdir / "scenarios" / "bench_weather.yaml"
    path.write_text(FULL_ROTATION.format(campaign="person_on_track.yaml"))
    spec = load_scenario(path)
    case = expand(spec)[0]
    world = build_case_world(spec, case)
    engine = make_engine(engine_name, world.to_mesh_instances())
    frame = scan_case(spec, case, "roof_lidar", world=world, engine=engine)
    sensor = world.spec.sensor("roof_lidar")
    descriptor = sensor_model_of(sensor)
    model = descriptor.spec_for(sensor)
    bias = draw_laser_bias(model, case.rng("sensor/roof_lidar/bias")) if model.noise else None
    request = FrameRequest(start_time_s=0.0, laser_bias_m=bias)

    def pose(times: np.ndarray) -> np.ndarray:
        return world.sensor_pose_at("roof_lidar", times)

    return (descriptor.simulate, (model, engine, pose), scene_optics(world), request, frame.n_rays,
            int(world.triangle_count))


def measure(engine_name: str, repeat: int, workdir: pathlib.Path) -> dict:
    simulate, args, scene, request, rays, triangles = capture_rotation(engine_name, workdir)
    results = []
    for name, weather in WEATHERS.items():
        times = []
        for i in range(repeat + 1):
            start = time.perf_counter()
            frame = simulate(*args, scene=scene,
                             request=dataclasses.replace(request, rng=np.random.default_rng(1234), weather=weather))
            times.append(time.perf_counter() - start)
        kinds = np.bincount(frame.points["return_kind"], minlength=4)
        results.append({"weather": name, "simulate_s": float(np.median(times[1:])), "first_s": float(times[0]),
                        "points": int(len(frame)), "hard_points": int(kinds[0]),
                        "weather_points": int(kinds[1:].sum())})
    base = results[0]["simulate_s"]
    for r in results:
        r["overhead"] = r["simulate_s"] / base
    return {"engine": engine_name, "rays": int(rays), "triangles": triangles, "results": results}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="timed runs per weather (median)")
    parser.add_argument("--engine", choices=("mitsuba", "open3d"), default=None,
                        help="engine (default: the first available)")
    args = parser.parse_args(argv)
    import tempfile

    engine = args.engine or available_engines()[0]
    out = measure(engine, args.repeat, pathlib.Path(tempfile.mkdtemp(prefix="railcert-bench-weather-")))
    print(f"{engine}: {out['rays']} rays, {out['triangles']} triangles")
    for r in out["results"]:
        print(f"  {r['weather']:>9}: simulate {r['simulate_s'] * 1e3:8.1f} ms (first {r['first_s'] * 1e3:7.1f} ms), "
              f"x{r['overhead']:.2f}, {r['points']} points ({r['weather_points']} weather, {r['hard_points']} hard)")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    sys.exit(main())
