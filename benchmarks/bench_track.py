"""Camera track detector (thesis ch. 5) at the Basler scA1300's 1296 x 966 on one core, both track models.

Frames: synthetic images of known rails (``railcert.detectors.track.synthetic``: a
straight, a 350 m left and a 230 m right curve, one low-contrast noisy),
rendered once, then fed in turn as a 32 fps sequence (``time_s`` steps of
1/32 s, so the polynomial method's dynamic mask is active as in operation).
OpenCV is limited to one thread and the BLAS/OpenMP pools to one.  For each
method, after ``--warmup`` frames: the median wall time of ``detect`` over
``--frames`` frames (``fps = 1 / median``), the median of every stage's time
(``TrackDetection.timings_s``, perf_counter), and the median detection error
at 5-45 m against the ground truth.  Target: >= 32 fps (the camera's rate).

The last line is one JSON object: ``{"fps", "fps_hough", "target_fps",
"stages_s", "stages_hough_s", "image", "ipm", ...}`` (``fps`` and
``stages_s`` are the default polynomial method).  Run:
``python benchmarks/bench_track.py``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import portable  # noqa: E402,F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)
import argparse  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from railcert.detectors.track import TrackDetector, centreline_error_m  # noqa: E402
from railcert.detectors.track.synthetic import render_track_image, track_centreline_m  # noqa: E402
from railcert.harness.frames import mount_pose  # noqa: E402
from railcert.sensors.camera.model import camera_spec  # noqa: E402

TARGET_FPS = 32.0
MOUNT = mount_pose(x_m=0.0, z_m=2.2, pitch_deg=13.2)
SCENES = (
    {"radius_m": float("inf")},
    {"radius_m": 350.0},
    {"radius_m": -230.0},
    {"radius_m": -300.0, "rail_grey": 120.0, "noise_std": 15.0, "texture_std": 25.0},
)


def _frames(spec):
    frames = []
    for k, options in enumerate(SCENES):
        image = render_track_image(spec, MOUNT, rng=np.random.default_rng(k), **options)
        truth = track_centreline_m(np.arange(0.0, 50.0, 0.25), radius_m=options["radius_m"])
        frames.append((image, truth))
    return frames


def measure(method: str, frames, *, n_frames: int, warmup: int) -> dict:
    spec = camera_spec("basler-sca1300")
    start = time.perf_counter()
    detector = TrackDetector(spec, MOUNT, method=method)
    init_s = time.perf_counter() - start
    walls, stages, errors = [], {}, []
    for i in range(warmup + n_frames):
        image, truth = frames[i % len(frames)]
        start = time.perf_counter()
        detection = detector.detect(image, time_s=i / TARGET_FPS)
        wall = time.perf_counter() - start
        if i < warmup:
            continue
        walls.append(wall)
        for name, value in detection.timings_s.items():
            stages.setdefault(name, []).append(value)
        errors.append(centreline_error_m(detection.centreline_m, truth) if detection.found
                      else np.full(9, np.nan))
    wall = float(np.median(walls))
    errors = np.array(errors)
    return {"method": method, "init_s": init_s, "frame_s": wall, "fps": 1.0 / wall,
            "frame_s_p90": float(np.quantile(walls, 0.9)),
            "stages_s": {name: float(np.median(v)) for name, v in stages.items()},
            "median_error_m_5_45": [None if np.isnan(e) else round(float(e), 4)
                                    for e in np.nanmedian(errors, axis=0)],
            "found": int(np.isfinite(errors).any(axis=1).sum()), "frames": n_frames,
            "ipm_shape": list(detector.ipm.shape),
            "hough_parameters": len(detector.hough.base) if detector.hough is not None else 0}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200, help="timed frames per method (median)")
    parser.add_argument("--warmup", type=int, default=8, help="untimed frames first")
    parser.add_argument("--method", action="append", choices=("polynomial", "hough"),
                        help="method to measure (repeatable; default both)")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    spec = camera_spec("basler-sca1300")
    frames = _frames(spec)
    results = {}
    for method in args.method or ("polynomial", "hough"):
        r = measure(method, frames, n_frames=args.frames, warmup=args.warmup)
        results[method] = r
        stages = ", ".join(f"{k} {v * 1e3:.2f}" for k, v in r["stages_s"].items())
        verdict = "meets" if r["fps"] >= TARGET_FPS else f"misses by {TARGET_FPS - r['fps']:.1f} fps"
        print(f"{method}: {r['frame_s'] * 1e3:.2f} ms/frame (p90 {r['frame_s_p90'] * 1e3:.2f}), "
              f"{r['fps']:.1f} fps ({verdict} the {TARGET_FPS:g} fps target); init {r['init_s']:.2f} s; "
              f"stages ms: {stages}; median error 5..45 m: {r['median_error_m_5_45']}")
    summary = {"image": [spec.height_px, spec.width_px], "opencv_threads": cv2.getNumThreads(),
               "target_fps": TARGET_FPS}
    if "polynomial" in results:
        r = results["polynomial"]
        summary.update(fps=r["fps"], frame_s=r["frame_s"], stages_s=r["stages_s"], ipm=r["ipm_shape"],
                       median_error_m=r["median_error_m_5_45"])
    if "hough" in results:
        r = results["hough"]
        summary.update(fps_hough=r["fps"], frame_s_hough=r["frame_s"], stages_hough_s=r["stages_s"],
                       hough_parameters=r["hough_parameters"], hough_init_s=r["init_s"],
                       median_error_m_hough=r["median_error_m_5_45"])
        if "fps" not in summary:
            summary.update(fps=r["fps"], stages_s=r["stages_s"], ipm=r["ipm_shape"])
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
