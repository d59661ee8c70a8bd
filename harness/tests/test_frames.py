import numpy as np
import pytest

from railcert.harness import frames


def test_positive_pitch_tilts_forward_axis_down():
    rotation = frames.rotation_rpy(0.0, np.radians(10.0), 0.0)
    forward = rotation @ [1.0, 0.0, 0.0]
    assert forward[2] == pytest.approx(-np.sin(np.radians(10.0)))
    assert forward[0] == pytest.approx(np.cos(np.radians(10.0)))


def test_positive_yaw_turns_left():
    forward = frames.rotation_rpy(0.0, 0.0, np.radians(90.0)) @ [1.0, 0.0, 0.0]
    np.testing.assert_allclose(forward, [0.0, 1.0, 0.0], atol=1e-15)


def test_rpy_is_rz_ry_rx():
    roll, pitch, yaw = 0.3, -0.2, 1.1
    rx = np.array([[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]])
    ry = np.array([[np.cos(pitch), 0, np.sin(pitch)], [0, 1, 0], [-np.sin(pitch), 0, np.cos(pitch)]])
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    np.testing.assert_allclose(frames.rotation_rpy(roll, pitch, yaw), rz @ ry @ rx, atol=1e-15)


def test_stacked_rotations_match_single():
    angles = np.array([[0.1, 0.2, 0.3], [-1.0, 0.5, 2.0]])
    stacked = frames.rotation_rpy(angles[:, 0], angles[:, 1], angles[:, 2])
    for row, rotation in zip(angles, stacked):
        np.testing.assert_allclose(rotation, frames.rotation_rpy(*row))


def test_invert_pose_round_trip():
    pose = frames.mount_pose(x_m=0.5, y_m=-0.2, z_m=3.9, roll_deg=3, pitch_deg=7, yaw_deg=-20)
    np.testing.assert_allclose(frames.invert_pose(pose) @ pose, np.eye(4), atol=1e-14)
    points = np.array([[1.0, 2.0, 3.0], [-4.0, 0.0, 9.0]])
    back = frames.transform_points(frames.invert_pose(pose), frames.transform_points(pose, points))
    np.testing.assert_allclose(back, points, atol=1e-13)


def test_per_point_poses():
    poses = np.stack([frames.mount_pose(x_m=1.0), frames.mount_pose(yaw_deg=90.0)])
    points = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(frames.transform_points(poses, points), [[2.0, 0.0, 0.0], [0.0, 1.0, 0.0]], atol=1e-15)


def test_optical_frame_axes():
    # Forward in the body frame is +z in the optical frame; left is -x; up is -y.
    np.testing.assert_allclose(frames.OPTICAL_FROM_BODY @ [1, 0, 0], [0, 0, 1])
    np.testing.assert_allclose(frames.OPTICAL_FROM_BODY @ [0, 1, 0], [-1, 0, 0])
    np.testing.assert_allclose(frames.OPTICAL_FROM_BODY @ [0, 0, 1], [0, -1, 0])


def test_thesis_frame_conversion():
    # Thesis: X right, Y up, Z forward.
    np.testing.assert_allclose(frames.rep103_from_thesis([[0, 0, 1], [1, 0, 0], [0, 1, 0]]),
                               [[1, 0, 0], [0, -1, 0], [0, 0, 1]])


def _rotation_of_quaternion(q):
    """Independent Hamilton quaternion -> rotation matrix (test reference)."""
    w, x, y, z = np.moveaxis(np.asarray(q), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def test_quaternion_round_trip_random_rpy():
    rng = np.random.default_rng(12)
    angles = rng.uniform(-np.pi, np.pi, size=(2000, 3))
    angles[:, 1] /= 2.0  # pitch in [-pi/2, pi/2]
    rotation = frames.rotation_rpy(angles[:, 0], angles[:, 1], angles[:, 2])
    q = frames.quaternion_from_rotation(rotation)
    assert q.shape == (2000, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert np.all(q[:, 0] >= 0.0)
    np.testing.assert_allclose(_rotation_of_quaternion(q), rotation, atol=1e-12)


def test_quaternion_known_values_and_shapes():
    q = frames.quaternion_from_rotation(np.eye(3))
    np.testing.assert_allclose(q, [1.0, 0.0, 0.0, 0.0])
    yaw = 0.7  # about z: (cos(yaw/2), 0, 0, sin(yaw/2))
    np.testing.assert_allclose(frames.quaternion_from_rotation(frames.rotation_rpy(0.0, 0.0, yaw)),
                               [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)], atol=1e-15)
    # 180 degrees about x, y, z (w = 0: the branches other than the trace one).
    for axis, rpy in enumerate(([np.pi, 0, 0], [0, 0, 0], [0, 0, np.pi])):
        if axis == 1:
            rotation = np.diag([-1.0, 1.0, -1.0])
        else:
            rotation = frames.rotation_rpy(*rpy)
        q = frames.quaternion_from_rotation(rotation)
        expected = np.zeros(4)
        expected[axis + 1] = 1.0
        np.testing.assert_allclose(q, expected, atol=1e-8)
    stack = frames.rotation_rpy(np.zeros((2, 3)), np.full((2, 3), 0.3), np.zeros((2, 3)))
    assert frames.quaternion_from_rotation(stack).shape == (2, 3, 4)
    with pytest.raises(ValueError, match="shape"):
        frames.quaternion_from_rotation(np.eye(4))


def test_rotate_components_f32_is_the_rotation_in_float32():
    rotation = frames.rotation_rpy(0.3, -0.2, 1.1)
    v = np.random.default_rng(3).standard_normal((1000, 3)).astype(np.float32)
    out = frames.rotate_components_f32(rotation, *(np.ascontiguousarray(v[:, k]) for k in range(3)))
    assert out.dtype == np.float32 and out.shape == (1000, 3) and out.flags.c_contiguous
    np.testing.assert_allclose(out, v.astype(np.float64) @ rotation.T, atol=2e-6)
    # each component contiguous: the same values, bit for bit, without the interleaving copy
    columns = frames.rotate_components_f32(rotation, *(np.ascontiguousarray(v[:, k]) for k in range(3)), order="F")
    assert columns.shape == (1000, 3) and columns.flags.f_contiguous and not columns.flags.c_contiguous
    assert np.ascontiguousarray(columns).tobytes() == out.tobytes()
    with pytest.raises(ValueError, match=r"order='K': must be 'C' \(interleaved rows\) or 'F'"):
        frames.rotate_components_f32(rotation, *v.T, order="K")
