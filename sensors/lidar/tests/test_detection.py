"""Detection rule, thesis eq. 6.1 as the text and Figure 49 describe it (with the erratum fixed)."""

import numpy as np
import pytest

from railcert.harness.frames import pose_matrix, rotation_rpy
from railcert.sensors.engines import MeshInstance, make_engine
from railcert.sensors.lidar import detected, fire, required_reflectivity, simulate, velodyne_spec
from railcert.sensors.lidar.testing import quad_mesh, static_pose_fn
from railcert.sensors.range import FrameRequest, SceneOptics

REFLECTIVITIES = (0.0, 0.05, 0.10, 0.15, 0.25, 0.5, 0.7, 0.9)
# Hand-computed truth table for the HDL-64E S2 defaults (d_lower 50 m, 10 % -> 80 % at 120 m):
# r_min(60) = 0.1 + 0.7 * 10 / 70 = 0.2, r_min(100) = 0.1 + 0.7 * 50 / 70 = 0.6.
TRUTH = {
    40.0: (False, True, True, True, True, True, True, True),  # anything > 0
    60.0: (False, False, False, False, True, True, True, True),  # >= 0.2
    100.0: (False, False, False, False, False, False, True, True),  # >= 0.6
    130.0: (False,) * 8,  # beyond the maximum range
}


@pytest.mark.parametrize("distance", sorted(TRUTH))
def test_truth_table(distance):
    spec = velodyne_spec()
    got = detected(np.full(len(REFLECTIVITIES), distance), np.array(REFLECTIVITIES), spec)
    assert tuple(bool(g) for g in got) == TRUTH[distance]


def test_required_reflectivity_ramp_and_erratum():
    spec = velodyne_spec()
    r = required_reflectivity(np.array([10.0, 49.999, 50.0, 60.0, 85.0, 100.0, 120.0, 120.001]), spec)
    np.testing.assert_allclose(r[:7], [0.0, 0.0, 0.1, 0.2, 0.45, 0.6, 0.8], atol=1e-12)
    assert np.isinf(r[7])
    # the printed eq. 6.1 (numerator without - d_lower) would require 0.1 + 0.7 * 60 / 70 = 0.7 at 60 m
    assert detected(60.0, 0.3, spec) and 0.1 + 0.7 * 60 / 70 > 0.3
    # the edges: at d_lower the ramp starts at r_lower, at max range r_upper is still enough
    assert detected(50.0, 0.1, spec) and not detected(50.0, 0.0999, spec)
    assert detected(120.0, 0.8, spec) and not detected(120.0, 0.7999, spec)


def test_thresholds_follow_the_options():
    spec = velodyne_spec(d_lower_m=20.0, max_range_m=60.0, r_lower=0.2, r_upper=0.6)
    assert not detected(40.0, 0.39, spec) and detected(40.0, 0.41, spec)  # r_min(40) = 0.4
    assert not detected(61.0, 1.0, spec)


def _patch(distance, yaw, half=1.5):
    """A square facing the sensor at ``distance`` along ``yaw`` (REP 103), centred at sensor height."""
    corners = np.array([[distance, -half, -half], [distance, half, -half], [distance, half, half], [distance, -half, half]])
    rotated = corners @ rotation_rpy(0.0, 0.0, yaw).T
    return quad_mesh(rotated)


@pytest.mark.parametrize("reflectivity, visible", [(0.25, (True, True, False, False)), (0.7, (True, True, True, False)),
                                                   (0.0, (False, False, False, False))])
def test_simulated_patches_at_40_60_100_130_m(reflectivity, visible):
    distances = (40.0, 60.0, 100.0, 130.0)
    yaws = (0.0, 0.5, 1.0, 1.5)
    engine = make_engine("open3d", [MeshInstance(k, *_patch(d, y)) for k, (d, y) in enumerate(zip(distances, yaws))])
    spec = velodyne_spec(rate_hz=15.0, noise=False)
    # the patches span +-1.5 m at sensor height: several upper-block lasers (-0.7 .. +0.7 deg) hit each
    frame = simulate(spec, engine, static_pose_fn(pose_matrix(np.eye(3), [0.0, 0.0, 0.0])),
                     scene=SceneOptics(reflectivity_by_object=np.full(4, reflectivity)),
                     request=FrameRequest(start_time_s=0.0, rng=None))
    counts = np.bincount(frame.points["object_id"], minlength=4)
    assert tuple(bool(c) for c in counts) == visible
    # every patch is hit by rays; the invisible ones are rejected by the rule, not missed
    table = fire(spec)
    hit_ids = engine.cast(table.origin_sensor, table.direction_sensor, table.time_s).object_id
    assert set(np.unique(hit_ids[hit_ids >= 0]).tolist()) == {0, 1, 2, 3}
    hit_rays = frame.n_rays - frame.n_no_hit
    assert frame.n_below_threshold == hit_rays - len(frame) and frame.n_below_threshold > 0
    if len(frame):
        assert np.all(detected(frame.points["distance_m"], frame.points["intensity"], spec))


def test_incidence_cosine_option():
    # a patch at 55 m tilted 60 deg about z: cos(incidence) ~ 0.5
    corners = np.array([[0.0, -2.0, -3.0], [0.0, 2.0, -3.0], [0.0, 2.0, 3.0], [0.0, -2.0, 3.0]])
    tilted = corners @ rotation_rpy(0.0, 0.0, np.radians(60.0)).T + [55.0, 0.0, 0.0]
    engine = make_engine("open3d", [MeshInstance(0, *quad_mesh(tilted))])
    kwargs = dict(scene=SceneOptics(reflectivity_by_object=np.array([0.25])),
                  request=FrameRequest(start_time_s=0.0, rng=None))
    plain = simulate(velodyne_spec(noise=False), engine, static_pose_fn(np.eye(4)), **kwargs)
    lambert = simulate(velodyne_spec(noise=False, incidence_cosine=True), engine, static_pose_fn(np.eye(4)), **kwargs)
    assert len(plain) > 0  # 0.25 >= r_min(~55 m) = 0.15
    assert len(lambert) == 0  # 0.25 * ~0.5 = 0.125 < 0.15
    assert lambert.n_below_threshold == len(plain)
    np.testing.assert_allclose(plain.points["intensity"], 0.25)
