"""Accuracy of the extrinsic calibration methods of thesis §3.1.1-3.1.2 against the true mount (issue 19).

24 mounts of the cab camera of ``scenarios/track_beds.yaml`` (drawn around its mount: x 1.5 m, height
2.2-3.0 m, lateral +-0.3 m, roll +-2 deg, pitch 14-20 deg, yaw +-3 deg), cycled over the family's six straight
cases (gravel, grass, snow; sun, overcast). For each: the rail points of §3.1.1 (16 markers, click noise
0.5 px, distance noise 0.01 m: ``railcert.harness.calibration.fieldwork``) with PnP, and the rails and mast of
the frame rendered by railcert's camera (1 sample per pixel) with eq. 3.1-3.2. Prints the Markdown table of
benchmarks/README.md ("Calibration"): median and 95th percentile of the rotation (deg) and translation (m)
errors. Run: ``.venv/bin/python benchmarks/bench_calibration.py [--poses N]`` (about 10 s per pose).
"""

from __future__ import annotations

import portable  # noqa: F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)

import argparse
import json
import math
import pathlib

import numpy as np

from railcert.harness.calibration.extrinsics import extrinsics_from_points, extrinsics_from_rails_and_pole
from railcert.harness.calibration.fieldwork import (pose_errors, rail_point_correspondences, render_with_mount,
                                                    rendered_rail_and_pole_pixels)
from railcert.harness.expand import expand
from railcert.harness.frames import mount_pose
from railcert.harness.scan import build_case_world
from railcert.harness.scenario import load_scenario
from railcert.sensors.rig import camera_spec_for

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _mounts(n: int, rng: np.random.Generator) -> list[np.ndarray]:
    return [mount_pose(x_m=1.5, y_m=rng.uniform(-0.3, 0.3), z_m=rng.uniform(2.2, 3.0), roll_deg=rng.uniform(-2, 2),
                       pitch_deg=rng.uniform(14, 20), yaw_deg=rng.uniform(-3, 3)) for _ in range(n)]


def run(n_poses: int) -> dict[str, np.ndarray]:
    spec = load_scenario(ROOT / "scenarios" / "track_beds.yaml")
    straight = [c for c in expand(spec) if math.isinf(float(c.params["radius_m"]))]
    rng = np.random.default_rng(19)
    errors = {"points": [], "rails-pole": []}
    worlds = {}
    for i, mount in enumerate(_mounts(n_poses, rng)):
        case = straight[i % len(straight)]
        world = worlds.setdefault(case.case_id, build_case_world(spec, case))
        camera = camera_spec_for(world.spec.sensor("cab_camera"))
        k, dist = camera.camera_matrix, np.array(camera.distortion)
        gauge = world.track.rail_centre_distance_m
        points, pixels = rail_point_correspondences(mount, camera_matrix=k, distortion=dist, gauge_m=gauge,
                                                    image_size=(camera.width_px, camera.height_px), rng=rng)
        estimate = extrinsics_from_points(points, pixels, camera_matrix=k, distortion=dist, accept_error=True)
        errors["points"].append(pose_errors(estimate.pose, mount))
        seen = rendered_rail_and_pole_pixels(render_with_mount(world, case, "cab_camera", mount),
                                             [o.name for o in world.objects], what=f"pose {i}")
        estimate = extrinsics_from_rails_and_pole(seen["rail_left"], seen["rail_right"], seen["pole"],
                                                  camera_matrix=k, distortion=dist, gauge_m=gauge, x_m=1.5,
                                                  accept_error=True)
        errors["rails-pole"].append(pose_errors(estimate.pose, mount, ignore_x=True))
        print(f"pose {i:2d} case {case.case_id} {case.params['bed']}/{case.params['overcast']}: "
              f"points {errors['points'][-1][0]:.3f} deg {errors['points'][-1][1]:.4f} m, rails-pole "
              f"{errors['rails-pole'][-1][0]:.3f} deg {errors['rails-pole'][-1][1]:.4f} m", flush=True)
    return {key: np.array(value) for key, value in errors.items()}


def table(errors: dict[str, np.ndarray]) -> str:
    rows = ["| method (thesis) | poses | rotation median [deg] | rotation p95 [deg] | translation median [m] | "
            "translation p95 [m] |", "|---|---|---|---|---|---|"]
    names = {"points": "rail points + PnP (§3.1.1)", "rails-pole": "rails + pole, eq. 3.1-3.2 (§3.1.2; y, z only)"}
    for key, value in errors.items():
        rot, trans = value[:, 0], value[:, 1]
        rows.append(f"| {names[key]} | {len(value)} | {np.median(rot):.3f} | {np.percentile(rot, 95):.3f} | "
                    f"{np.median(trans):.4f} | {np.percentile(trans, 95):.4f} |")
    return "\n".join(rows)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=24, help="number of mounts (default 24)")
    errors = run(parser.parse_args().poses)
    print(table(errors))
    print(json.dumps({key: {"poses": len(v), "rotation_deg_median": float(np.median(v[:, 0])),
                            "rotation_deg_p95": float(np.percentile(v[:, 0], 95)),
                            "translation_m_median": float(np.median(v[:, 1])),
                            "translation_m_p95": float(np.percentile(v[:, 1], 95))} for key, v in errors.items()}))
