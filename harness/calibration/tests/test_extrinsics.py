"""Extrinsic calibration (issue 19, thesis §3.1.1-3.1.2), scored against the true mount."""

import pathlib

import cv2
import numpy as np
import pytest

from railcert.harness.calibration.common import CalibrationError
from railcert.harness.calibration.extrinsics import (extrinsics_from_points, extrinsics_from_rails_and_pole,
                                                     mount_angles_deg)
from railcert.harness.calibration.fieldwork import (pose_errors, rail_point_correspondences, render_with_mount,
                                                    rendered_rail_and_pole_pixels)
from railcert.harness.expand import expand, find_case
from railcert.harness.frames import mount_pose
from railcert.harness.scan import build_case_world
from railcert.harness.scenario import load_scenario
from railcert.sensors.rig import camera_spec_for

ROOT = pathlib.Path(__file__).resolve().parents[3]
K = np.array([[1600.0, 0, 647.5], [0, 1600.0, 482.5], [0, 0, 1]])  # the cab camera (6 mm on the Basler scout)
GAUGE_M = 1.067
TRUE = mount_pose(x_m=1.5, y_m=0.2, z_m=2.6, roll_deg=1.5, pitch_deg=17, yaw_deg=-2)


def _project(points):
    from railcert.harness.calibration.extrinsics import _optical_from_train  # the module's own convention

    rotation, t = _optical_from_train(TRUE)
    return cv2.projectPoints(np.asarray(points, float), cv2.Rodrigues(rotation)[0], t, K, np.zeros(5))[0].reshape(-1, 2)


def test_mount_angles_invert_the_mount():
    assert mount_angles_deg(TRUE) == pytest.approx((1.5, 17.0, -2.0))


def test_rails_and_pole_recover_the_mount_exactly_from_exact_lines():
    s = np.linspace(8, 40, 12)
    left = _project(np.c_[s, np.full(12, GAUGE_M / 2), np.zeros(12)])
    right = _project(np.c_[s, np.full(12, -GAUGE_M / 2), np.zeros(12)])
    pole = _project(np.c_[np.full(6, 20.0), np.full(6, 3.0), np.linspace(0, 6, 6)])
    result = extrinsics_from_rails_and_pole(left, right, pole, camera_matrix=K, distortion=np.zeros(5),
                                            gauge_m=GAUGE_M, x_m=1.5)
    rotation_deg, translation_m = pose_errors(result.pose, TRUE)
    assert rotation_deg < 0.01 and translation_m < 0.001 and result.method == "rails-pole"


def test_points_recover_the_mount_within_the_click_noise():
    points, pixels = rail_point_correspondences(TRUE, camera_matrix=K, distortion=np.zeros(5), gauge_m=GAUGE_M,
                                                image_size=(1296, 966), rng=np.random.default_rng(3))
    result = extrinsics_from_points(points, pixels, camera_matrix=K, distortion=np.zeros(5))
    rotation_deg, translation_m = pose_errors(result.pose, TRUE)
    assert len(points) == 16 and 0.2 < result.rms_px < 1.0
    assert rotation_deg < 0.5 and translation_m < 0.05


def test_bad_input_is_refused():
    with pytest.raises(CalibrationError, match=r"3 point\(s\), need at least MIN_POINTS=6"):
        extrinsics_from_points(np.zeros((3, 3)), np.zeros((3, 2)), camera_matrix=K, distortion=np.zeros(5))
    line = np.c_[np.arange(8.0), np.zeros(8), np.zeros(8)]
    with pytest.raises(CalibrationError, match="the points lie on one line"):
        extrinsics_from_points(line, _project(line + [8, 0, 0]), camera_matrix=K, distortion=np.zeros(5))
    with pytest.raises(CalibrationError, match=r"pole_px has 1 pixel\(s\)"):
        extrinsics_from_rails_and_pole(np.zeros((2, 2)) + [[0, 0], [1, 1]], np.array([[5, 0], [4, 1.0]]),
                                       np.zeros((1, 2)), camera_matrix=K, distortion=np.zeros(5), gauge_m=1.0, x_m=0)
    parallel = np.array([[0.0, 0], [0, 100]])
    with pytest.raises(CalibrationError, match="parallel in the image: no vanishing point"):
        extrinsics_from_rails_and_pole(parallel, parallel + [50, 0], parallel + [200, 0], camera_matrix=K,
                                       distortion=np.zeros(5), gauge_m=1.0, x_m=0)


def test_rails_and_pole_on_a_rendered_frame():
    spec = load_scenario(ROOT / "scenarios" / "track_beds.yaml")
    case = find_case(expand(spec), "first")  # gravel, straight, sun
    world = build_case_world(spec, case)
    camera = camera_spec_for(world.spec.sensor("cab_camera"))
    true = mount_pose(x_m=1.5, y_m=0.15, z_m=2.5, roll_deg=1.0, pitch_deg=16, yaw_deg=-1.5)
    frame = render_with_mount(world, case, "cab_camera", true)
    seen = rendered_rail_and_pole_pixels(frame, [o.name for o in world.objects])
    result = extrinsics_from_rails_and_pole(seen["rail_left"], seen["rail_right"], seen["pole"],
                                            camera_matrix=camera.camera_matrix, distortion=np.array(camera.distortion),
                                            gauge_m=world.track.rail_centre_distance_m, x_m=1.5)
    rotation_deg, translation_m = pose_errors(result.pose, true, ignore_x=True)
    assert rotation_deg < 0.1 and translation_m < 0.03  # measured 0.026 deg, 0.013 m
