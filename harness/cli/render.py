"""``railcert render`` and ``railcert detect-track``: one camera frame of a case."""

from __future__ import annotations

import argparse

from railcert.harness.cli.case import UsageError, case_arguments, case_camera
from railcert.harness.outcomes import EXIT_OK


_RENDER_EPILOG = """\
Renders one camera frame of a case with Mitsuba 3 (sun and sky of
world.lighting, shadows, the camera's lens distortion, exposure, sensor noise
and the motion blur of the train during the exposure) and writes beside the
image its exact ground truth: object ids, semantic classes, depth and the
rails and centreline projected into the image and the bird's-eye view.

examples:
  railcert render scenarios/track_beds.yaml --case first --camera cab_camera --out frame.png
  railcert render scenarios/track_winter.yaml --case first --camera cab_camera --time-s 1.5 --samples 16 --out f.png
"""


_DETECT_TRACK_EPILOG = """\
Renders the camera frame, runs the track detector (thesis ch. 5) on it and
writes the detected centreline (train frame: x ahead, y left, metres), the
true centreline and the horizontal detection error every 5 m ahead
({"distance_m": [...], "error_m": [...]}; null where the detection does not
reach).

examples:
  railcert detect-track scenarios/track_beds.yaml --case first --camera cab_camera --out track.json
  railcert detect-track scenarios/track_trees.yaml --case first --camera cab_camera --detector thesis-polynomial \\
      --out track.json
"""


def register(commands: argparse._SubParsersAction) -> None:
    render = commands.add_parser("render", help="render a camera frame of a case and its ground truth",
                                 epilog=_RENDER_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
                                 description="Render one camera frame (Mitsuba 3) with exact ground truth.")
    _camera_arguments(render)
    render.add_argument("--out", required=True, metavar="OUT.png",
                        help="image to write; the ground truth goes beside it (OUT_ids.png, OUT_depth.npz, ...)")
    render.set_defaults(handler=_render)

    detect_track = commands.add_parser("detect-track", help="detect the track in a camera frame and score it",
                                       epilog=_DETECT_TRACK_EPILOG,
                                       formatter_class=argparse.RawDescriptionHelpFormatter,
                                       description="Run a track detector on one rendered camera frame.")
    _camera_arguments(detect_track)
    detect_track.add_argument("--detector", default=None, metavar="NAME",
                              help="track detector (default world.track_detection.detector, else thesis-hough)")
    detect_track.add_argument("--out", required=True, metavar="OUT.json", help="JSON file to write")
    detect_track.set_defaults(handler=_detect_track)


def _camera_arguments(command) -> None:
    case_arguments(command)
    command.add_argument("--camera", required=True, metavar="NAME", help="camera name from world.sensors")
    command.add_argument("--time-s", type=float, default=0.0, metavar="T", help="start of the exposure (default 0)")
    command.add_argument("--samples", type=int, default=None, metavar="N",
                         help="samples per pixel (default the camera's samples_per_pixel)")


def _render_case_frame(args, *, ground_truth: bool):
    """World, camera spec and rendered frame of ``--case`` / ``--camera`` / ``--time-s``."""
    from railcert.harness.track_eval import render_case_camera  # lazy: only this command loads it

    if args.samples is not None and not 1 <= args.samples <= 4096:
        raise UsageError(f"--samples={args.samples}: must be between 1 and 4096")
    spec, case, world, camera = case_camera(args)
    frame = render_case_camera(world, case, args.camera, args.time_s, samples_per_pixel=args.samples,
                               ground_truth=ground_truth)
    return world, case, camera, frame


def _render(args) -> int:
    from pathlib import Path

    from railcert.sensors.camera.render import write_frame  # lazy: only this command loads it

    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise UsageError(f"--out={args.out}: write a .png file")
    _, case, camera, frame = _render_case_frame(args, ground_truth=True)
    paths = write_frame(frame, out.parent, stem=out.stem)
    print(f"{paths['image']}: {camera.width_px}x{camera.height_px} {camera.modality} frame of case {case.case_id} "
          f"at {args.time_s:g} s, exposure {frame.exposure_s:g} s, {frame.samples_per_pixel} samples/pixel; "
          f"ground truth: {', '.join(str(p) for key, p in paths.items() if key != 'image')}")
    return EXIT_OK


def _detect_track(args) -> int:
    import json

    import numpy as np  # heavy: numpy (only this command loads it)

    from railcert.detectors.track import centreline_error_m, track_detector_names  # lazy: only this command loads it
    from railcert.harness.fileio import atomic_write_bytes  # lazy: only this command loads it
    from railcert.harness.track_eval import (  # lazy: only this command loads it
        ERROR_DISTANCES_M, make_track_detector, true_centreline_train)

    world, case, _, frame = _render_case_frame(args, ground_truth=False)
    configured = world.spec.track_detection
    name = args.detector or (configured.detector if configured is not None else "thesis-hough")
    if name not in track_detector_names():
        raise UsageError(f"--detector={name}: unknown track detector; known: {', '.join(track_detector_names())}")
    _, detector = make_track_detector(world, name, args.camera)
    detection = detector.detect(frame.image, time_s=frame.mid_exposure_s)
    truth = true_centreline_train(world, frame.mid_exposure_s)
    distances = np.asarray(ERROR_DISTANCES_M)
    errors = centreline_error_m(detection.centreline_m, truth, distances_m=distances) if detection.found else \
        np.full(len(distances), np.nan)

    def clean(values):
        return [None if not np.isfinite(v) else round(float(v), 6) for v in np.ravel(values)]

    result = {
        "case_id": case.case_id, "camera": args.camera, "time_s": args.time_s,
        "mid_exposure_s": frame.mid_exposure_s, "detector": name, "found": bool(detection.found),
        "confidence": float(detection.confidence) if np.isfinite(detection.confidence) else None,
        "frame": "train (REP 103: x ahead, y left, metres; origin P_zero)",
        "detected_centreline_m": [clean(p) for p in np.asarray(detection.centreline_m)],
        "true_centreline_m": [clean(p) for p in truth[(truth[:, 0] >= 0.0) & (truth[:, 0] <= distances[-1])]],
        "distance_m": clean(distances), "error_m": clean(errors),
        "timings_s": {key: round(float(v), 6) for key, v in detection.timings_s.items()},
    }
    path = atomic_write_bytes(args.out, (json.dumps(result, indent=1) + "\n").encode())
    at_40 = result["error_m"][list(distances).index(40.0)]
    print(f"{path}: track {'found' if detection.found else 'NOT found'} by {name} in case {case.case_id} at "
          f"{args.time_s:g} s; error at 40 m: {'n/a' if at_40 is None else f'{at_40:.3f} m'}")
    return EXIT_OK
