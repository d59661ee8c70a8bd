"""``railcert calibrate ...``: calibrate the rig (issue 19, thesis ch. 2-3), each method stating its error.

``railcert calibrate intrinsics``: intrinsics from board images with OpenCV (thesis §2.1-2.2,
:mod:`railcert.harness.calibration.intrinsics`).
"""

from __future__ import annotations

import argparse

from railcert.harness.cli.case import UsageError
from railcert.harness.outcomes import EXIT_OK


_CALIBRATE_EPILOG = """\
Every method states its reprojection error (thesis 2.1.1) and refuses a
result above --max-rms-px (default 1 px) unless --accept-error is given.
Bad input (no board, too few views, parallel boards) exits 2 with a message
naming the files and what is missing.

examples:
  railcert calibrate intrinsics fixtures/opencv_calib/left*.jpg --pattern 9x6 --square-m 0.025 --out calib.yml
"""

_INTRINSICS_EPILOG = """\
Detects the board in every image (chessboard inner corners with sub-pixel
refinement, or circle-grid centres), runs OpenCV's calibrateCamera (Zhang's
method: K and distortion k1, k2, p1, p2, k3) and writes OpenCV YAML (the keys
of OpenCV's calibration sample, with per-view errors and board poses) and,
with --raillabel, an OSDaR23/raillabel calibration that railcert's camera
model reads (model osdar23:<stream>; intrinsics only: identity pose).

examples:
  railcert calibrate intrinsics fixtures/opencv_calib/left*.jpg --pattern 9x6 --square-m 0.025 --out calib.yml
  railcert calibrate intrinsics shots/*.png --pattern 4x11 --board acircles --square-m 0.02 --out c.yml \\
      --raillabel c.json --stream cab_camera
"""


def register(commands) -> None:
    calibrate = commands.add_parser("calibrate", help="calibrate sensors (intrinsics), each result with its error",
                                    epilog=_CALIBRATE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
                                    description="Calibrate the rig (thesis ch. 2-3); see the subcommands.")
    methods = calibrate.add_subparsers(dest="method", metavar="METHOD")
    methods.required = True
    intrinsics = methods.add_parser("intrinsics", help="camera intrinsics from board images (OpenCV, thesis 2.2)",
                                    epilog=_INTRINSICS_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
                                    description="Intrinsic camera calibration from chessboard or circle-grid images.")
    intrinsics.add_argument("images", nargs="+", metavar="IMAGES", help="board images of one camera")
    intrinsics.add_argument("--pattern", required=True, metavar="COLSxROWS",
                            help="board points: inner corners of a chessboard (e.g. 9x6) or circles of a grid")
    intrinsics.add_argument("--square-m", required=True, type=float, metavar="M",
                            help="square size (circle spacing) in metres")
    intrinsics.add_argument("--board", default="chessboard", choices=("chessboard", "circles", "acircles"),
                            help="board kind (default chessboard)")
    intrinsics.add_argument("--out", required=True, metavar="OUT.yml", help="OpenCV YAML to write")
    intrinsics.add_argument("--raillabel", default=None, metavar="OUT.json",
                            help="also write an OSDaR23/raillabel calibration")
    intrinsics.add_argument("--stream", default="camera", metavar="NAME",
                            help="stream name in the raillabel file (default camera)")
    _error_options(intrinsics)
    intrinsics.set_defaults(handler=_intrinsics)


def _error_options(command) -> None:
    command.add_argument("--max-rms-px", type=float, default=None, metavar="PX",
                         help="refuse a result whose RMS reprojection error is at or above PX (default 1.0)")
    command.add_argument("--accept-error", action="store_true",
                         help="keep the result whatever its reprojection error")


def parse_pattern(text: str) -> tuple[int, int]:
    """``COLSxROWS`` (e.g. ``9x6``) to ``(columns, rows)``; a UsageError names the bad value."""
    try:
        columns, rows = (int(v) for v in text.lower().split("x"))
        if columns < 2 or rows < 2:
            raise ValueError
    except ValueError:
        raise UsageError(f"--pattern={text}: write COLSxROWS with at least 2 of each, e.g. 9x6 (the inner "
                         "corners of a chessboard)") from None
    return columns, rows


def _intrinsics(args) -> int:
    from railcert.harness.calibration.common import DEFAULT_MAX_RMS_PX  # heavy: OpenCV (the package imports cv2)
    from railcert.harness.calibration.intrinsics import (  # heavy: OpenCV
        calibrate_images, write_intrinsics_raillabel, write_opencv_yaml)

    pattern = parse_pattern(args.pattern)
    if not args.square_m > 0:
        raise UsageError(f"--square-m={args.square_m:g}: the square size must be > 0 m")
    if not args.out.lower().endswith((".yml", ".yaml")):
        raise UsageError(f"--out={args.out}: write a .yml or .yaml file (OpenCV FileStorage YAML)")
    result = calibrate_images(args.images, pattern, square_m=args.square_m, kind=args.board,
                              max_rms_px=args.max_rms_px or DEFAULT_MAX_RMS_PX, accept_error=args.accept_error)
    written = [write_opencv_yaml(args.out, result)]
    if args.raillabel:
        written.append(write_intrinsics_raillabel(args.raillabel, result, stream=args.stream))
    k = result.camera_matrix
    skipped = len(args.images) - len(result.files)
    print(f"{', '.join(str(p) for p in written)}: {len(result.files)} views ({skipped} without a board), "
          f"rms {result.rms_px:.6f} px; fx {k[0, 0]:.3f} fy {k[1, 1]:.3f} cx {k[0, 2]:.3f} cy {k[1, 2]:.3f} px; "
          f"distortion {' '.join(f'{d:.6g}' for d in result.distortion)}")
    worst = int(result.per_view_rms_px.argmax())
    print(f"per-view rms px: min {result.per_view_rms_px.min():.4f}, max {result.per_view_rms_px.max():.4f} "
          f"({result.files[worst]})")
    return EXIT_OK
