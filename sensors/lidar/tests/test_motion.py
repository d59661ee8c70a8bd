"""Motion during the rotation (thesis §6.4.1): one snapshot of the world per simulation interval, the sensor's
pose and the moving objects at the same time."""

import numpy as np
import pytest

from railcert.harness.frames import pose_matrix
from railcert.sensors.engines import MeshInstance, make_engine
from railcert.sensors.lidar import simulate, velodyne_spec
from railcert.sensors.lidar.testing import linear_pose_fn, static_pose_fn, velocity_motion, wall_x
from railcert.sensors.range import FrameRequest, SceneOptics

SPEED_M_S = 50.0 / 3.6  # a train at 50 km/h
WALL_M = 30.0
MOUNT = pose_matrix(np.eye(3), [0.0, 0.0, 1.5])


@pytest.fixture(scope="module")
def wall_engine():
    return make_engine("open3d", [MeshInstance(0, *wall_x(WALL_M, 60.0, -30.0, 30.0))])


def _scan(spec, engine, pose_fn, k=1):
    return simulate(spec, engine, pose_fn, scene=SceneOptics(reflectivity_by_object=np.full(k, 0.9)),
                    request=FrameRequest(start_time_s=0.0, rng=None))


def _match(a, b):
    """Row indices of the same firings (laser id, time) in frames a and b."""
    key_a = a.points["laser_id"].astype(np.int64) * 10**9 + np.rint(a.points["timestamp_s"] * 1e8).astype(np.int64)
    key_b = b.points["laser_id"].astype(np.int64) * 10**9 + np.rint(b.points["timestamp_s"] * 1e8).astype(np.int64)
    common, ia, ib = np.intersect1d(key_a, key_b, return_indices=True)
    return ia, ib


@pytest.mark.parametrize("pose_sample", ["midpoint", "start"])
def test_moving_train_scan_is_displaced_by_the_block_pose(wall_engine, pose_sample):
    spec = velodyne_spec(noise=False, pose_sample=pose_sample)
    static = _scan(spec, wall_engine, static_pose_fn(MOUNT))
    moving = _scan(spec, wall_engine, linear_pose_fn(MOUNT, [SPEED_M_S, 0.0, 0.0]))
    ia, ib = _match(static, moving)
    assert len(ia) > 0.95 * len(static)
    # the sensor is v * t_pose closer to the wall for every firing of a block: the point slides
    # along its (unchanged, sensor-frame) beam by v * t_pose / u_x
    t_pose = moving.header.pose_time_s[moving.block_index[ib]]
    shift = SPEED_M_S * t_pose
    p_static = static.xyz()[ia]
    u = p_static / static.points["distance_m"][ia, None]
    expected = p_static - (shift / u[:, 0])[:, None] * u
    np.testing.assert_allclose(moving.xyz()[ib], expected, atol=3e-4)
    np.testing.assert_allclose(moving.points["x_m"][ib], WALL_M - shift, atol=1e-4)
    # the world points stay on the wall
    np.testing.assert_allclose(moving.xyz_world()[:, 0], WALL_M, atol=1e-4)
    # per-firing displacement is a step function of the 1 ms intervals: at most v * interval (start)
    # or v * interval / 2 (midpoint) away from the true pose at the firing time, plus the 22.6 us a
    # firing sequence lasts (a sequence belongs to the interval holding its start)
    true_shift = SPEED_M_S * moving.points["timestamp_s"][ib]
    half = 0.5 if pose_sample == "midpoint" else 1.0
    bound = SPEED_M_S * (spec.simulation_interval_s * half + max(spec.laser_firing_offset_s))
    assert np.abs(true_shift - shift).max() <= bound + 1e-6
    assert np.abs(true_shift - shift).max() > 0.8 * bound  # the step is really there
    # the wall ahead is scanned mid-rotation (seam behind the sensor), over ~50 ms: ~0.7 m of travel
    assert 0.4 < shift.min() and shift.max() < 1.0 and shift.max() - shift.min() > 0.5


def test_one_pose_per_rotation_is_the_thesis_coarse_case(wall_engine):
    spec = velodyne_spec(noise=False, simulation_interval_s=0.1)
    moving = _scan(spec, wall_engine, linear_pose_fn(MOUNT, [SPEED_M_S, 0.0, 0.0]))
    assert len(moving.header.pose_world) == 1
    np.testing.assert_allclose(moving.points["x_m"], WALL_M - SPEED_M_S * 0.05, atol=1e-4)


@pytest.mark.parametrize("pose_sample", ["midpoint", "start"])
def test_a_moving_object_is_where_it_is_at_its_blocks_pose_time(pose_sample):
    # the wall drives toward a static sensor at 50 km/h: x_wall(t) = 30 - v t, each block one snapshot
    motion = velocity_motion([-SPEED_M_S, 0.0, 0.0])
    engine = make_engine("open3d", [MeshInstance(0, *wall_x(WALL_M, 60.0, -30.0, 30.0), motion=motion)])
    spec = velodyne_spec(noise=False, pose_sample=pose_sample)
    frame = _scan(spec, engine, static_pose_fn(np.eye(4)))
    t_block = frame.header.pose_time_s[frame.block_index]
    np.testing.assert_allclose(frame.points["x_m"], WALL_M - SPEED_M_S * t_block, atol=2e-4)
    # against the wall at each pulse's firing time: within the sensor pose's own bound, and the step is there
    t = frame.points["timestamp_s"]
    half = 0.5 if pose_sample == "midpoint" else 1.0
    bound = SPEED_M_S * (spec.simulation_interval_s * half + max(spec.laser_firing_offset_s))
    off = np.abs(frame.points["x_m"] - (WALL_M - SPEED_M_S * t))
    assert off.max() <= bound + 2e-4 and off.max() > 0.8 * bound


def test_a_block_per_firing_sequence_places_a_moving_object_within_one_sequence_of_each_pulse():
    motion = velocity_motion([-SPEED_M_S, 0.0, 0.0])
    engine = make_engine("open3d", [MeshInstance(0, *wall_x(WALL_M, 60.0, -30.0, 30.0), motion=motion)])
    spec = velodyne_spec(noise=False, simulation_interval_s=0.0)
    frame = _scan(spec, engine, static_pose_fn(np.eye(4)))
    t, t_block = frame.points["timestamp_s"], frame.header.pose_time_s[frame.block_index]
    # a block per sequence, its pose time halfway to the next sequence: every pulse within 30 us of it (the
    # 1 ms default puts pulses up to 0.52 ms from theirs, the test above)
    assert np.abs(t - t_block).max() < 30e-6
    np.testing.assert_allclose(frame.points["x_m"], WALL_M - SPEED_M_S * t, atol=SPEED_M_S * 30e-6 + 2e-4)
