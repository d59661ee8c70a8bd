"""Intrinsic calibration (issue 19, thesis §2.1-2.2) against OpenCV's own published test result."""

import json
import pathlib

import cv2
import numpy as np
import pytest

from railcert.harness.calibration.common import CalibrationError
from railcert.harness.calibration.intrinsics import (board_points, calibrate_images, calibrate_views, detect_board,
                                                     opencv_yaml, read_opencv_yaml, write_intrinsics_raillabel,
                                                     write_opencv_yaml)
from railcert.sensors.camera.model import osdar23_camera

ROOT = pathlib.Path(__file__).resolve().parents[3]
SAMPLES = sorted((ROOT / "fixtures" / "opencv_calib").glob("left*.jpg"))

# OpenCV modules/python/test/test_calibration.py (@20a13ea7), fixtures/opencv_calib/README.md
OPENCV_RMS = 0.196334638034
OPENCV_K = np.array([[532.80992189, 0.0, 342.4952186], [0.0, 532.93346422, 233.8879292], [0.0, 0.0, 1.0]])
OPENCV_DIST = np.array([-2.81325576e-01, 2.91130406e-02, 1.21234330e-03, -1.40825372e-04, 1.54865844e-01])


@pytest.fixture(scope="module")
def sample_result():
    assert len(SAMPLES) == 13, SAMPLES
    return calibrate_images(SAMPLES, (9, 6), square_m=1.0)


def test_opencv_sample_check(sample_result):
    # issue 19: rms within 0.005 and K within 0.5 px of OpenCV's published test result
    assert abs(sample_result.rms_px - OPENCV_RMS) < 0.005
    assert np.max(np.abs(sample_result.camera_matrix - OPENCV_K)) < 0.5
    # OpenCV's own tolerance on the distortion is L1 0.001; k2 and k3 are strongly correlated and differ by
    # ~0.005 in L1 between OpenCV versions (reference/data/SOURCES.md, "Reproduced here")
    assert np.sum(np.abs(sample_result.distortion - OPENCV_DIST)) < 0.01
    assert len(sample_result.files) == 13 and sample_result.image_size == (640, 480)


def test_per_view_errors_make_up_the_total(sample_result):
    per_view = sample_result.per_view_rms_px
    assert per_view.shape == (13,) and np.all(per_view > 0) and np.all(per_view < 0.5)
    # every view has 54 points: the total RMS is the RMS of the per-view RMS values
    assert np.sqrt(np.mean(per_view ** 2)) == pytest.approx(sample_result.rms_px, rel=1e-3)
    assert sample_result.tilt_spread_deg == pytest.approx(65.4, abs=0.1)  # the value cited in MIN_TILT_SPREAD_DEG


def test_opencv_yaml_round_trips(sample_result, tmp_path):
    path = write_opencv_yaml(tmp_path / "calib.yml", sample_result)
    back = read_opencv_yaml(path)
    np.testing.assert_allclose(back["camera_matrix"], sample_result.camera_matrix, rtol=1e-12)
    np.testing.assert_allclose(back["distortion"], sample_result.distortion, rtol=1e-12)
    assert back["image_size"] == (640, 480) and back["rms_px"] == pytest.approx(sample_result.rms_px)
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert storage.getNode("per_view_reprojection_errors").mat().shape == (13, 1)
    assert storage.getNode("extrinsic_parameters").mat().shape == (13, 6)
    storage.release()
    assert opencv_yaml(sample_result).startswith("%YAML")


def test_reads_opencv_sample_output():
    # samples/data/left_intrinsics.yml, written by OpenCV's C++ calibration sample (fixtures/opencv_calib/README.md)
    sample = read_opencv_yaml(ROOT / "fixtures" / "opencv_calib" / "left_intrinsics.yml")
    assert sample["camera_matrix"][0, 0] == pytest.approx(535.91573396163199)
    assert sample["camera_matrix"][1, 2] == pytest.approx(235.57082909788173)
    assert sample["rms_px"] == pytest.approx(0.39259098975581364) and sample["image_size"] == (640, 480)


def test_raillabel_output_is_read_by_the_osdar23_reader(sample_result, tmp_path):
    path = write_intrinsics_raillabel(tmp_path / "calib.json", sample_result, stream="left")
    camera = osdar23_camera("left", path=path)
    np.testing.assert_allclose(camera.camera_matrix, sample_result.camera_matrix, rtol=1e-12)
    np.testing.assert_allclose(camera.distortion, sample_result.distortion, rtol=1e-12)
    assert (camera.width_px, camera.height_px) == (640, 480)
    np.testing.assert_allclose(np.reshape(camera.mount_in_calibration_frame, (4, 4)), np.eye(4), atol=1e-12)
    assert "rms_px=" in json.loads(path.read_text())["openlabel"]["metadata"]["comment"]


def _synthetic_views(rotations_deg, *, k, pattern=(8, 5), square_m=0.05, noise_px=0.0, seed=0):
    objects = board_points(pattern, square_m=square_m).astype(np.float64)
    rng = np.random.default_rng(seed)
    views = []
    for angles in rotations_deg:
        rvec = cv2.Rodrigues(cv2.Rodrigues(np.radians(np.array(angles[:3], float)))[0])[0]
        tvec = np.array([-0.15, -0.1, angles[3] if len(angles) > 3 else 1.0])
        uv, _ = cv2.projectPoints(objects, rvec, tvec, k, np.zeros(5))
        views.append(uv.reshape(-1, 2) + rng.normal(0.0, noise_px, (len(objects), 2)))
    return views


def test_synthetic_views_recover_the_true_camera():
    k = np.array([[800.0, 0, 330.0], [0, 790.0, 245.0], [0, 0, 1]])
    poses = [(20, 0, 0), (0, 25, 5), (-15, -20, 0), (10, 15, -10), (-25, 5, 3), (30, -10, 8), (-5, 30, -4),
             (15, -25, 2), (-30, -5, -6), (5, 10, 12)]
    views = _synthetic_views(poses, k=k, noise_px=0.1)
    result = calibrate_views(views, (640, 480), pattern=(8, 5), square_m=0.05)
    assert np.max(np.abs(result.camera_matrix - k)) < 3.0 and result.rms_px < 0.2


def test_parallel_boards_are_refused():
    k = np.array([[800.0, 0, 320.0], [0, 800.0, 240.0], [0, 0, 1]])
    views = _synthetic_views([(0, 0, 0, 0.8), (0, 0, 0, 1.0), (0, 0, 0, 1.3), (0, 0, 0, 1.6)], k=k, noise_px=0.05)
    with pytest.raises(CalibrationError, match="parallel"):
        calibrate_views(views, (640, 480), pattern=(8, 5), square_m=0.05, accept_error=True)


def test_images_without_a_board_are_named(tmp_path):
    blank = np.full((120, 160), 128, np.uint8)
    paths = []
    for i in range(3):
        paths.append(tmp_path / f"empty{i}.png")
        cv2.imwrite(str(paths[-1]), blank)
    with pytest.raises(CalibrationError, match=r"empty0.png, .*empty1.png, .*empty2.png: no 9x6 chessboard found; "
                                               r"0 of 3 image\(s\) show the board, need at least min_views=3"):
        calibrate_images(paths, (9, 6), square_m=0.025)


def test_too_few_views_and_unreadable_files(tmp_path):
    with pytest.raises(CalibrationError, match=r"2 of 2 image\(s\) show the board \(.*left01.jpg, .*left02.jpg\), need at least min_views=3"):
        calibrate_images(SAMPLES[:2], (9, 6), square_m=0.025)
    bad = tmp_path / "not_an_image.png"
    bad.write_text("hello")
    with pytest.raises(CalibrationError, match="not_an_image.png: not a readable image"):
        calibrate_images([bad], (9, 6), square_m=0.025)
    with pytest.raises(CalibrationError, match="missing.png: no such file"):
        calibrate_images([tmp_path / "missing.png"], (9, 6), square_m=0.025)


def test_rms_above_the_threshold_is_refused_unless_accepted():
    with pytest.raises(CalibrationError, match=r"left04.jpg: rms_px=0\.1\d+ >= max_rms_px=0.1: .*--accept-error"):
        calibrate_images(SAMPLES[:4], (9, 6), square_m=0.025, max_rms_px=0.1)
    result = calibrate_images(SAMPLES[:4], (9, 6), square_m=0.025, max_rms_px=0.1, accept_error=True)
    assert result.rms_px > 0.1


def test_circle_grid_is_detected_and_calibrated():
    pattern, spacing_px = (6, 4), 40
    image = np.full((300, 400), 255, np.uint8)
    for (x, y, _) in board_points(pattern, square_m=1.0):
        cv2.circle(image, (int(80 + spacing_px * x), int(60 + spacing_px * y)), 10, 0, -1, lineType=cv2.LINE_AA)
    centres = detect_board(image, pattern, kind="circles")
    assert centres is not None and centres.shape == (24, 2)
    assert np.allclose(centres[0], (80, 60), atol=0.5) and np.allclose(centres[-1], (280, 180), atol=0.5)
    k = np.array([[700.0, 0, 320.0], [0, 700.0, 240.0], [0, 0, 1]])
    views = _synthetic_views([(20, 0, 0), (0, 25, 5), (-15, -20, 0), (10, 15, -10)], k=k, pattern=pattern,
                             square_m=0.04, noise_px=0.05)
    result = calibrate_views(views, (640, 480), pattern=pattern, square_m=0.04, kind="circles")
    assert result.kind == "circles" and np.max(np.abs(result.camera_matrix - k)) < 5.0
