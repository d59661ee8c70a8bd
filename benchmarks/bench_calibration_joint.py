"""Thermal resistor-grid calibration (thesis §2.2.2) and joint LiDAR-camera calibration (§3.1.3) on rendered
and scanned targets, against railcert's ground truth (issue 19).

Thermal: the heated 7 x 5 resistor board (``railcert.harness.calibration.targets``) at 20 poses ``outdoor``
(cycled over the six straight cases of ``scenarios/track_beds.yaml``: the track, its masts and a person
holding the board as distractors) and 15 poses ``office`` (the board before a 295 K wall), as in thesis
Table 1 (15/20 outdoor, 15/15 office); FLIR PathFindIR (320 x 240, no distortion), 16 samples per pixel.
Per setting: the detection rate, the mean distance of the detected resistors from their true pixels, and
the intrinsics of ``cv2.calibrateCamera`` on the detected views against the camera's true ``K``.

LiDAR-camera: 24 poses of the 0.9 x 0.7 m chessboard on its stick ahead of the rig of
``scenarios/common/cab_camera.yaml`` (roof HDL-64E S2 with its noise, cab Basler scout at 1 sample per pixel),
case ``first``. Errors of the LiDAR board corners per frame, then of ``T_lidar_camera`` from all frames and
from 20 random subsets of 6 frames (median and 95th percentile).

Run: ``.venv/bin/python benchmarks/bench_calibration_joint.py [--thermal-only | --lidar-only] [--lidar-noise off]
[--images DIR]`` (``--images``: the thermal frames as 16-bit PNGs, for ``railcert calibrate thermal DIR/office_*.png
--grid 7x5 --spacing-m 0.06 --out ir.yml``)
(about 4 s per thermal frame and 10 s per LiDAR-camera pose on 2 cores).
"""

from __future__ import annotations

import portable  # noqa: F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)

import argparse
import dataclasses
import math
import pathlib

import cv2
import numpy as np

from railcert.harness.calibration.fieldwork import pose_errors
from railcert.harness.calibration.intrinsics import calibrate_views
from railcert.harness.calibration.lidar_camera import board_in_image, board_in_scan, calibrate_lidar_camera
from railcert.harness.calibration.targets import (LIDAR_BOARD, THESIS_RESISTOR_BOARD, board_corners,
                                                  lidar_board_poses, lidar_camera_frame, render_thermal_target,
                                                  thermal_board_poses)
from railcert.harness.calibration.thermal import detect_resistor_grid
from railcert.harness.errors import RailcertError
from railcert.harness.expand import expand, find_case
from railcert.harness.scan import build_case_world
from railcert.harness.scenario import load_scenario
from railcert.sensors.rig import camera_spec_for

ROOT = pathlib.Path(__file__).resolve().parents[1]
THESIS_TABLE_1 = {"outdoor": ("15/20", 0.2677), "office": ("15/15", 0.3007)}


def thermal(setting: str, n_poses: int, images: pathlib.Path | None = None) -> dict:
    spec = load_scenario(ROOT / "scenarios" / "track_beds.yaml")
    straight = [c for c in expand(spec) if math.isinf(float(c.params["radius_m"]))]
    worlds = [build_case_world(spec, c) for c in straight]
    rng = np.random.default_rng(2012 if setting == "outdoor" else 2013)
    views, errors, size, true_k = [], [], None, None
    for k, pose in enumerate(thermal_board_poses(n_poses, rng)):
        case, world = straight[k % len(straight)], worlds[k % len(worlds)]
        frame, truth = render_thermal_target(world, case, pose, setting=setting)
        size, true_k = (frame.spec.width_px, frame.spec.height_px), frame.spec.camera_matrix
        found = detect_resistor_grid(frame.image, THESIS_RESISTOR_BOARD.squares)
        if images is not None:  # 16-bit PNGs for railcert calibrate thermal
            images.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(images / f"{setting}_{k:02d}.png"), frame.image)
        if found is not None:
            views.append(found.points_px)
            errors.append(float(np.mean(np.linalg.norm(found.points_px - truth, axis=1))))
        print(f"{setting} {k}: {'found' if found is not None else 'not found'}", flush=True)
    result = calibrate_views(views, size, pattern=THESIS_RESISTOR_BOARD.squares,
                             square_m=THESIS_RESISTOR_BOARD.square_m, kind="circles", accept_error=True)
    k_err = np.abs(result.camera_matrix - true_k)
    return {"setting": setting, "found": len(views), "poses": n_poses, "point_error_px": float(np.mean(errors)),
            "rms_px": result.rms_px, "fx": k_err[0, 0], "fy": k_err[1, 1], "cx": k_err[0, 2], "cy": k_err[1, 2]}


def _without_lidar_noise(world, name: str):
    sensors = tuple(dataclasses.replace(s, noise=False) if s.name == name else s for s in world.spec.sensors)
    return dataclasses.replace(world, spec=dataclasses.replace(world.spec, sensors=sensors))


def lidar_camera(n_poses: int, *, lidar_noise: bool = True) -> dict:
    spec = load_scenario(ROOT / "scenarios" / "track_beds.yaml")
    case = find_case(expand(spec), "first")
    world = build_case_world(spec, case)
    if not lidar_noise:  # the method's own error: ring sampling and the rectangle fit, no range noise or bias
        world = _without_lidar_noise(world, "roof_lidar")
    cam = camera_spec_for(world.spec.sensor("cab_camera"))
    lidar_mount = world.mount_pose("roof_lidar")
    true = np.linalg.inv(lidar_mount) @ world.mount_pose("cab_camera")
    frames, corner_errors = [], []
    for k, pose in enumerate(lidar_board_poses(n_poses, np.random.default_rng(2014))):
        image, points = lidar_camera_frame(spec, world, case, pose, camera="cab_camera", lidar="roof_lidar")
        try:
            corners, normal = board_in_scan(points, LIDAR_BOARD, case.rng(f"calibration/ransac/{k}"))
            pixels = board_in_image(image, LIDAR_BOARD, camera_matrix=cam.camera_matrix, distortion=cam.distortion)
        except RailcertError as error:
            print(f"pose {k}: {error}", flush=True)
            continue
        truth = board_corners(LIDAR_BOARD, np.linalg.inv(lidar_mount) @ pose)
        corner_errors.extend(np.linalg.norm(corners - truth, axis=1))
        frames.append((corners, pixels, normal))
        print(f"pose {k}: corners within {np.linalg.norm(corners - truth, axis=1).max():.3f} m", flush=True)

    def solve(subset):
        result = calibrate_lidar_camera([f[0] for f in subset], [f[1] for f in subset], [f[2] for f in subset],
                                        camera_matrix=cam.camera_matrix, distortion=cam.distortion, accept_error=True)
        return (*pose_errors(result.pose, true), result.rms_px)

    full = solve(frames)
    rng = np.random.default_rng(7)
    subsets = np.array([solve([frames[i] for i in rng.choice(len(frames), 6, replace=False)]) for _ in range(20)])
    return {"poses": n_poses, "used": len(frames), "corner_median_m": float(np.median(corner_errors)),
            "corner_p95_m": float(np.percentile(corner_errors, 95)), "full": full, "subsets": subsets}


def print_tables(thermal_rows: list[dict], joint: dict | None) -> None:
    if thermal_rows:
        print("| setting | detected (railcert) | detected (thesis Table 1) | point error [px] | rms [px] (railcert) "
              "| rms [px] (thesis) | fx err [px] | fy err [px] | cx err [px] | cy err [px] |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for r in thermal_rows:
            rate, rms = THESIS_TABLE_1[r["setting"]]
            print(f"| {r['setting']} | {r['found']}/{r['poses']} | {rate} | {r['point_error_px']:.3f} | "
                  f"{r['rms_px']:.4f} "
                  f"| {rms} | {r['fx']:.2f} | {r['fy']:.2f} | {r['cx']:.2f} | {r['cy']:.2f} |")
    if joint:
        s = joint["subsets"]
        print(f"\nLiDAR-camera: {joint['used']} of {joint['poses']} poses used; corner error median "
              f"{joint['corner_median_m']:.3f} m, p95 {joint['corner_p95_m']:.3f} m")
        print("| frames | calibrations | rotation median [deg] | rotation p95 [deg] | translation median [m] "
              "| translation p95 [m] | rms [px] |")
        print("|---|---|---|---|---|---|---|")
        f = joint["full"]
        print(f"| all {joint['used']} | 1 | {f[0]:.3f} | - | {f[1]:.4f} | - | {f[2]:.2f} |")
        print(f"| 6 (random subsets) | {len(s)} | {np.median(s[:, 0]):.3f} | {np.percentile(s[:, 0], 95):.3f} | "
              f"{np.median(s[:, 1]):.4f} | {np.percentile(s[:, 1], 95):.4f} | {np.median(s[:, 2]):.2f} |")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--thermal-only", action="store_true")
    parser.add_argument("--lidar-only", action="store_true")
    parser.add_argument("--lidar-poses", type=int, default=24)
    parser.add_argument("--images", type=pathlib.Path, default=None, metavar="DIR",
                        help="also write the thermal frames as 16-bit PNGs (inputs of railcert calibrate thermal)")
    parser.add_argument("--lidar-noise", choices=("on", "off"), default="on",
                        help="off: the LiDAR without range noise and bias (the method's own error)")
    args = parser.parse_args()
    rows = [] if args.lidar_only else [thermal("outdoor", 20, args.images), thermal("office", 15, args.images)]
    print_tables(rows, None if args.thermal_only else lidar_camera(args.lidar_poses,
                                                                     lidar_noise=args.lidar_noise == "on"))
