"""Intrinsic camera calibration with OpenCV from views of a planar board (thesis §2.1-2.2).

The board is a chessboard (inner corners, §2.2.1) or a circle grid (circle centres, §2.2.1, Figure 8b).
Its points have the board coordinates of eq. 2.6, ``(c_w X_c, c_h Y_c, 0)`` with square (or circle
spacing) ``square_m``; corners are refined to sub-pixel positions (``cv2.cornerSubPix``); Zhang's method
(thesis [59], ``cv2.calibrateCamera``) estimates ``K`` of eq. 2.3 and the OpenCV distortion
``(k1, k2, p1, p2, k3)``. The quality is the reprojection error of §2.1.1: per view and in total, as RMS
``sqrt(1/N sum_i d^2(p_i, p'_i))`` (the square root of eq. 2.5; eq. 2.4 is its un-normalised sum).

Checked against OpenCV's own test (``modules/python/test/test_calibration.py``, the left*.jpg sample images
in ``fixtures/opencv_calib/``): rms 0.196334, ``K`` [[532.81, 0, 342.50], [0, 532.93, 233.89]]
(``harness/calibration/tests/test_intrinsics.py``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from railcert.harness.calibration.common import (DEFAULT_MAX_RMS_PX, CalibrationError, check_reprojection,
                                                 write_raillabel)
from railcert.harness.fileio import atomic_write_bytes

__all__ = [
    "BOARD_KINDS",
    "MIN_VIEWS",
    "MIN_TILT_SPREAD_DEG",
    "IntrinsicCalibration",
    "board_points",
    "detect_board",
    "calibrate_views",
    "calibrate_images",
    "opencv_yaml",
    "write_opencv_yaml",
    "read_opencv_yaml",
    "write_intrinsics_raillabel",
]

#: Board kinds: chessboard inner corners, symmetric and asymmetric circle grids (thesis §2.2.1, Figure 8).
BOARD_KINDS = ("chessboard", "circles", "acircles")

#: Fewest views with a detected board. Zhang's method needs at least 3 views of a plane to determine all
#: five parameters of K from the homographies without assumptions (thesis [59]; Zhang 2000, §3.1).
MIN_VIEWS = 3

#: Least spread of board orientations, degrees (largest angle between two board normals). Views of
#: parallel boards add no constraint on K (Zhang 2000, §3.3 "degenerate configurations"); the value is a
#: choice of railcert: OpenCV's 13 sample views spread by 65.4 deg (measured, test_intrinsics.py).
MIN_TILT_SPREAD_DEG = 5.0

#: cornerSubPix settings of OpenCV's test_calibration.py: window (5, 5), criteria EPS + COUNT, 30, 0.1.
SUBPIX_WINDOW_PX = (5, 5)
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.1)


@dataclass(frozen=True)
class IntrinsicCalibration:
    """Result of :func:`calibrate_views`.

    Attributes
    ----------
    camera_matrix : ndarray of shape (3, 3)
        ``K`` of thesis eq. 2.3 (pixels; OpenCV pixel-centre coordinates).
    distortion : ndarray of shape (5,)
        OpenCV ``(k1, k2, p1, p2, k3)``.
    image_size : tuple of int
        ``(width_px, height_px)``.
    rms_px : float
        Total RMS reprojection error over all points, pixels (sqrt of eq. 2.5).
    per_view_rms_px : ndarray of shape (V,)
        RMS reprojection error of each view, pixels.
    rvecs, tvecs : ndarray of shape (V, 3)
        Board pose per view (Rodrigues vector, rad; translation in the unit of ``square_m``).
    files : tuple of str
        The image of each view (empty strings where views were given as arrays).
    pattern : tuple of int
        ``(columns, rows)`` of board points.
    square_m : float
        Square size (circle spacing), metres.
    kind : str
        One of :data:`BOARD_KINDS`.
    tilt_spread_deg : float
        Largest angle between two board normals, degrees.
    """

    camera_matrix: np.ndarray
    distortion: np.ndarray
    image_size: tuple[int, int]
    rms_px: float
    per_view_rms_px: np.ndarray
    rvecs: np.ndarray
    tvecs: np.ndarray
    files: tuple[str, ...]
    pattern: tuple[int, int]
    square_m: float
    kind: str
    tilt_spread_deg: float


def board_points(pattern: tuple[int, int], *, square_m: float, kind: str = "chessboard") -> np.ndarray:
    """Board coordinates of the pattern's points (thesis eq. 2.6), row by row as OpenCV orders them.

    Parameters
    ----------
    pattern : tuple of int
        ``(columns, rows)``: inner corners of a chessboard, or circles of a grid.
    square_m : float, keyword-only
        Square size or circle spacing ``c_w = c_h``, metres (> 0).
    kind : str, keyword-only
        One of :data:`BOARD_KINDS`; ``acircles`` places every other row half a spacing across.

    Returns
    -------
    ndarray of shape (columns * rows, 3), float32
        ``(X, Y, 0)`` in metres.
    """
    columns, rows = (int(v) for v in pattern)
    if columns < 2 or rows < 2:
        raise CalibrationError(f"pattern={pattern!r}: a board needs at least 2 x 2 points, e.g. 9x6")
    if not square_m > 0:
        raise CalibrationError(f"square_m={square_m!r}: the square size must be > 0 m")
    if kind not in BOARD_KINDS:
        raise CalibrationError(f"kind={kind!r}: unknown board; known: {', '.join(BOARD_KINDS)}")
    row, col = np.divmod(np.arange(columns * rows), columns)
    x = (2 * col + row % 2).astype(np.float64) if kind == "acircles" else col.astype(np.float64)
    points = np.zeros((columns * rows, 3), dtype=np.float32)
    points[:, 0], points[:, 1] = x * square_m, row * square_m
    return points


def detect_board(image: np.ndarray, pattern: tuple[int, int], *, kind: str = "chessboard",
                 subpix_window_px: tuple[int, int] = SUBPIX_WINDOW_PX) -> np.ndarray | None:
    """Board points in one grey image, sub-pixel refined; None where the board is not found.

    Parameters
    ----------
    image : ndarray of shape (H, W), uint8
        Grey image.
    pattern : tuple of int
        ``(columns, rows)`` of points.
    kind : str, keyword-only
        One of :data:`BOARD_KINDS`.
    subpix_window_px : tuple of int, keyword-only
        Half-size of the ``cornerSubPix`` search window (chessboards; circle centres are blob centroids,
        already sub-pixel).

    Returns
    -------
    ndarray of shape (columns * rows, 2), float32, pixels, or None
    """
    if kind == "chessboard":
        found, corners = cv2.findChessboardCorners(image, tuple(pattern))
        if not found:
            return None
        corners = cv2.cornerSubPix(image, corners, tuple(subpix_window_px), (-1, -1), SUBPIX_CRITERIA)
    else:
        flag = cv2.CALIB_CB_SYMMETRIC_GRID if kind == "circles" else cv2.CALIB_CB_ASYMMETRIC_GRID
        found, corners = cv2.findCirclesGrid(image, tuple(pattern), flags=flag)
        if not found:
            return None
    return np.asarray(corners, dtype=np.float32).reshape(-1, 2)


def _tilt_spread_deg(rvecs: np.ndarray) -> float:
    normals = [cv2.Rodrigues(np.asarray(r, dtype=np.float64))[0][:, 2] for r in rvecs]
    angles = [np.degrees(np.arccos(np.clip(abs(float(a @ b)), 0.0, 1.0)))
              for a, b in itertools.combinations(normals, 2)]
    return float(max(angles, default=0.0))


def calibrate_views(image_points: list[np.ndarray], image_size: tuple[int, int], *, pattern: tuple[int, int],
                    square_m: float, kind: str = "chessboard", flags: int = 0, files: tuple[str, ...] = (),
                    max_rms_px: float = DEFAULT_MAX_RMS_PX, accept_error: bool = False,
                    min_views: int = MIN_VIEWS) -> IntrinsicCalibration:
    """Zhang's calibration (``cv2.calibrateCamera``) of detected board points, with the checks of issue 19.

    Parameters
    ----------
    image_points : list of ndarray of shape (N, 2)
        Board points per view, pixels (from :func:`detect_board`).
    image_size : tuple of int
        ``(width_px, height_px)``.
    pattern, square_m, kind : keyword-only
        The board (:func:`board_points`).
    flags : int, keyword-only
        ``cv2.calibrateCamera`` flags (0: full K and 5 distortion coefficients).
    files : tuple of str, keyword-only
        The image of each view, for messages and the result.
    max_rms_px, accept_error : keyword-only
        Refusal threshold (:func:`railcert.harness.calibration.common.check_reprojection`).
    min_views : int, keyword-only
        Fewest views (default :data:`MIN_VIEWS`).

    Raises
    ------
    CalibrationError
        Fewer than ``min_views`` views; boards all (nearly) parallel; the optimisation fails; the RMS
        error is above the threshold.
    """
    files = tuple(files) or ("",) * len(image_points)
    named = ", ".join(f for f in files if f) or f"{len(image_points)} view(s)"
    if len(image_points) < min_views:
        raise CalibrationError(f"{named}: {len(image_points)} view(s) with a board, need at least "
                               f"min_views={min_views}; add images that show the whole board")
    objects = board_points(pattern, square_m=square_m, kind=kind)
    object_points = [objects] * len(image_points)
    points = [np.asarray(p, dtype=np.float32).reshape(-1, 1, 2) for p in image_points]
    try:
        rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(object_points, points, tuple(int(v) for v in image_size),
                                                         None, None, flags=flags)
    except cv2.error as error:
        raise CalibrationError(f"{named}: cv2.calibrateCamera failed ({error.err or error}); the views may be "
                               "degenerate (all boards parallel): tilt the board between views") from None
    rvecs, tvecs = np.asarray(rvecs).reshape(-1, 3), np.asarray(tvecs).reshape(-1, 3)
    spread = _tilt_spread_deg(rvecs)
    if spread < MIN_TILT_SPREAD_DEG:
        raise CalibrationError(f"{named}: tilt_spread_deg={spread:.2f} < {MIN_TILT_SPREAD_DEG:g}: the boards are "
                               "all parallel (a degenerate set of poses, K is not determined); tilt the board "
                               "by at least 10 deg between views")
    per_view = []
    for view, rvec, tvec in zip(points, rvecs, tvecs):
        projected, _ = cv2.projectPoints(objects, rvec, tvec, k, dist)
        per_view.append(float(np.sqrt(np.mean(np.sum((projected - view).reshape(-1, 2) ** 2, axis=1)))))
    check_reprojection(float(rms), max_rms_px=max_rms_px, accept_error=accept_error, what=named)
    return IntrinsicCalibration(
        camera_matrix=np.asarray(k, dtype=np.float64), distortion=np.asarray(dist, dtype=np.float64).ravel()[:5],
        image_size=(int(image_size[0]), int(image_size[1])), rms_px=float(rms), per_view_rms_px=np.array(per_view),
        rvecs=rvecs, tvecs=tvecs, files=files, pattern=(int(pattern[0]), int(pattern[1])), square_m=float(square_m),
        kind=kind, tilt_spread_deg=spread)


def _read_grey(path: Path) -> np.ndarray:
    if not path.is_file():
        raise CalibrationError(f"{path}: no such file; name existing images")
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise CalibrationError(f"{path}: not a readable image (PNG, JPEG, ...)")
    return image


def calibrate_images(paths: list[str | Path], pattern: tuple[int, int], *, square_m: float,
                     kind: str = "chessboard", flags: int = 0, max_rms_px: float = DEFAULT_MAX_RMS_PX,
                     accept_error: bool = False, min_views: int = MIN_VIEWS) -> IntrinsicCalibration:
    """Detect the board in every image file and calibrate (:func:`detect_board`, :func:`calibrate_views`).

    Images without a board are left out and named in the error if too few remain. All images must have
    the same size.

    Parameters
    ----------
    paths : list of path
        Image files (grey or colour; read as grey).
    pattern : tuple of int
        ``(columns, rows)`` of board points, e.g. ``(9, 6)``.
    square_m, kind, flags, max_rms_px, accept_error, min_views : keyword-only
        As :func:`calibrate_views`.

    Raises
    ------
    CalibrationError
        An unreadable file; images of different sizes; too few boards (naming the images without one);
        and the refusals of :func:`calibrate_views`.
    """
    if not paths:
        raise CalibrationError("no images given: name the calibration images (IMAGES...)")
    views, files, missing, size = [], [], [], None
    for path in (Path(p) for p in paths):
        image = _read_grey(path)
        if size is None:
            size = (image.shape[1], image.shape[0])
        elif (image.shape[1], image.shape[0]) != size:
            raise CalibrationError(f"{path}: image size {image.shape[1]}x{image.shape[0]} differs from "
                                   f"{files[0] if files else paths[0]} ({size[0]}x{size[1]}); calibrate one camera "
                                   "at one resolution")
        points = detect_board(image, pattern, kind=kind)
        if points is None:
            missing.append(str(path))
        else:
            views.append(points)
            files.append(str(path))
    if len(views) < min_views:
        columns, rows = pattern
        without = f"{', '.join(missing)}: no {columns}x{rows} {kind} found; " if missing else ""
        shown = f" ({', '.join(files)})" if files else ""
        raise CalibrationError(
            f"{without}{len(views)} of {len(paths)} image(s) show the board{shown}, need at least "
            f"min_views={min_views}; add views, check --pattern (inner corners for a chessboard) and that the "
            "whole board is in view")
    return calibrate_views(views, size, pattern=pattern, square_m=square_m, kind=kind, flags=flags,
                           files=tuple(files), max_rms_px=max_rms_px, accept_error=accept_error,
                           min_views=min_views)


def opencv_yaml(result: IntrinsicCalibration) -> str:
    """The result as OpenCV ``FileStorage`` YAML (the keys of OpenCV's calibration sample,
    ``samples/data/left_intrinsics.yml``)."""
    storage = cv2.FileStorage("calibration.yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    storage.write("nframes", len(result.per_view_rms_px))
    storage.write("image_width", result.image_size[0])
    storage.write("image_height", result.image_size[1])
    storage.write("board_width", result.pattern[0])
    storage.write("board_height", result.pattern[1])
    storage.write("board_kind", result.kind)
    storage.write("square_size", result.square_m)
    storage.write("camera_matrix", result.camera_matrix)
    storage.write("distortion_coefficients", result.distortion.reshape(5, 1))
    storage.write("avg_reprojection_error", result.rms_px)
    storage.write("per_view_reprojection_errors", result.per_view_rms_px.reshape(-1, 1))
    storage.write("extrinsic_parameters", np.hstack([result.rvecs, result.tvecs]))
    return storage.releaseAndGetString()


def write_opencv_yaml(path: str | Path, result: IntrinsicCalibration) -> Path:
    """Write :func:`opencv_yaml` to ``path`` atomically; returns the path."""
    return atomic_write_bytes(path, opencv_yaml(result).encode())


def read_opencv_yaml(path: str | Path) -> dict:
    """Read an OpenCV calibration YAML (ours or OpenCV's sample's).

    Returns
    -------
    dict
        ``camera_matrix`` (3, 3), ``distortion`` (5,), ``image_size`` ``(width_px, height_px)``,
        ``rms_px`` (float or None).

    Raises
    ------
    CalibrationError
        Missing file or keys.
    """
    if not Path(path).is_file():
        raise CalibrationError(f"{path}: no such calibration file")
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        k, dist = storage.getNode("camera_matrix").mat(), storage.getNode("distortion_coefficients").mat()
        width, height = storage.getNode("image_width").real(), storage.getNode("image_height").real()
        rms_node = storage.getNode("avg_reprojection_error")
        rms = None if rms_node.empty() else float(rms_node.real())
    finally:
        storage.release()
    if k is None or dist is None or k.shape != (3, 3) or not width or not height:
        raise CalibrationError(f"{path}: not an OpenCV camera calibration: needs camera_matrix (3x3), "
                               "distortion_coefficients, image_width and image_height")
    return {"camera_matrix": np.asarray(k, float), "distortion": np.resize(np.asarray(dist, float).ravel(), 5),
            "image_size": (int(width), int(height)), "rms_px": rms}


def write_intrinsics_raillabel(path: str | Path, result: IntrinsicCalibration, *, stream: str = "camera") -> Path:
    """Write the intrinsics as an OSDaR23/raillabel calibration (readable by
    :func:`railcert.sensors.camera.model.osdar23_camera` as ``osdar23_camera(stream, path=path)``).

    Intrinsics say nothing about the mount, so the camera sits at the origin of ``base`` (identity pose;
    ``base`` is the camera's own frame) and the file's comment says so; use the extrinsic calibration to
    write a mount.
    """
    comment = (f"railcert intrinsic calibration (thesis 2.2, OpenCV calibrateCamera) of {len(result.files)} "
               f"{result.pattern[0]}x{result.pattern[1]} {result.kind} views, rms_px={result.rms_px:.6f}; intrinsics "
               "only: the pose is the identity (base = the camera's own frame), the mount is not calibrated")
    sensor = {"pose": np.eye(4), "camera_matrix": result.camera_matrix, "distortion": result.distortion,
              "image_size": result.image_size}
    return write_raillabel(path, {stream: sensor}, comment=comment)
