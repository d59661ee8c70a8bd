"""Scene and motion builders for LiDAR tests and benchmarks (analytic geometry with known planes), and frame
comparisons.

Nothing here is used by the sensor model itself.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from railcert.harness.frames import pose_matrix
from railcert.sensors.range import FrameRequest

from .frame import LidarFrame

__all__ = ["quad_mesh", "wall_x", "room_planes", "static_pose_fn", "linear_pose_fn", "velocity_motion",
           "assert_same_frame", "frames_on_each"]


def quad_mesh(corners) -> tuple[np.ndarray, np.ndarray]:
    """Two triangles spanning the planar quad ``corners`` (4, 3), in order around the quad.

    Returns
    -------
    vertices : ndarray of shape (4, 3), float64
    faces : ndarray of shape (2, 3), int32
    """
    corners = np.asarray(corners, dtype=np.float64)
    if corners.shape != (4, 3):
        raise ValueError(f"corners must have shape (4, 3), got {corners.shape}")
    return corners, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)


def wall_x(x_m: float, half_width_m: float, z_low_m: float, z_high_m: float, y_centre_m: float = 0.0):
    """Quad in the plane ``x = x_m`` spanning y in ``y_centre +- half_width`` and z in ``[z_low, z_high]``."""
    y0, y1 = y_centre_m - half_width_m, y_centre_m + half_width_m
    return quad_mesh([[x_m, y0, z_low_m], [x_m, y1, z_low_m], [x_m, y1, z_high_m], [x_m, y0, z_high_m]])


def room_planes(half_size_m=(6.0, 4.0, 2.5), centre_m=(0.0, 0.0, 0.0)):
    """Six walls of an axis-aligned room, each its own quad, and their planes.

    Returns
    -------
    list of (vertices, faces, normal, offset)
        ``normal . p = offset`` on wall k; walls are ordered -x, +x, -y, +y, -z, +z.
    """
    h = np.asarray(half_size_m, dtype=np.float64)
    c = np.asarray(centre_m, dtype=np.float64)
    walls = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            others = [a for a in range(3) if a != axis]
            corners = []
            for u, v in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = c.copy()
                p[axis] += sign * h[axis]
                p[others[0]] += u * h[others[0]] * 1.001
                p[others[1]] += v * h[others[1]] * 1.001
                corners.append(p)
            normal = np.zeros(3)
            normal[axis] = 1.0
            vertices, faces = quad_mesh(corners)
            walls.append((vertices, faces, normal, float(c[axis] + sign * h[axis])))
    return walls


def static_pose_fn(pose):
    """``sensor_pose_fn`` returning the constant pose (4, 4) at every time."""
    pose = np.asarray(pose, dtype=np.float64)

    def pose_fn(times):
        return np.repeat(pose[None], len(np.atleast_1d(times)), axis=0)

    return pose_fn


def linear_pose_fn(pose_at_zero, velocity_m_s):
    """``sensor_pose_fn`` translating ``pose_at_zero`` with constant world velocity (3,)."""
    pose = np.asarray(pose_at_zero, dtype=np.float64)
    velocity = np.asarray(velocity_m_s, dtype=np.float64)

    def pose_fn(times):
        times = np.atleast_1d(np.asarray(times, dtype=np.float64))
        out = np.repeat(pose[None], len(times), axis=0)
        out[:, :3, 3] += times[:, None] * velocity
        return out

    return pose_fn


def velocity_motion(velocity_m_s):
    """``MeshInstance.motion`` for an object translating with constant velocity from the origin pose."""
    velocity = np.asarray(velocity_m_s, dtype=np.float64)

    def motion(times):
        times = np.asarray(times, dtype=np.float64)
        return pose_matrix(np.broadcast_to(np.eye(3), (len(times), 3, 3)), times[:, None] * velocity)

    return motion


def assert_same_frame(a: LidarFrame, b: LidarFrame) -> None:
    """Assert two frames are the same: the point records byte for byte, every array field equal with its dtype,
    every other field equal (the header byte-wise, :meth:`~railcert.sensors.range.FrameHeader.differences`)."""
    assert a.points.dtype == b.points.dtype
    assert a.points.tobytes() == b.points.tobytes()
    for field in dataclasses.fields(LidarFrame):
        va, vb = getattr(a, field.name), getattr(b, field.name)
        if isinstance(va, np.ndarray) or isinstance(vb, np.ndarray):
            assert np.asarray(va).dtype == np.asarray(vb).dtype, field.name
            assert np.array_equal(va, vb), field.name
        else:
            assert va == vb, field.name


def frames_on_each(simulate, engines, spec, pose_fn, *, scene, draw_bias, part=None, seed=11, start_s=0.1,
                   weather=None) -> tuple[LidarFrame, ...]:
    """One frame request simulated on each of ``engines`` (a tuple of frames, in their order): the same start,
    slice, weather, noise stream (``seed``) and laser bias (``draw_bias(spec, rng)`` from seed 7, with noise
    on), to compare two paths of one sensor model (``simulate``: its module's function)."""
    bias = draw_bias(spec, np.random.default_rng(7)) if spec.noise else None
    return tuple(simulate(spec, engine, pose_fn, scene=scene,
                          request=FrameRequest(start_time_s=start_s, rng=np.random.default_rng(seed), part=part,
                                               laser_bias_m=bias, weather=weather))
                 for engine in engines)
