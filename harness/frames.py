"""Coordinate frames and rigid transforms: the one place where rotations are built.

Conventions (docs/ARCHITECTURE.md, "Frames and units"):

* World and train frames follow ROS REP 103: x forward, y left, z up, metres.
* Mount angles ``roll``, ``pitch``, ``yaw`` rotate about the train frame's x,
  y and z axes, composed as ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (REP 103
  fixed-axis roll-pitch-yaw).  A positive pitch tilts the sensor's forward
  axis down toward the track; a positive yaw turns it left.
* Camera optical frames follow OpenCV: x right, y down, z forward.
* The thesis (Gschwandtner 2012, §2-3) writes train coordinates as X right,
  Y up, Z forward; :func:`rep103_from_thesis` converts at that boundary.

A pose is a ``(4, 4)`` homogeneous matrix ``T_parent_child`` that maps points
given in the child frame into the parent frame.  Stacks of poses have shape
``(N, 4, 4)``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = [
    "OPTICAL_FROM_BODY",
    "THESIS_FROM_REP103",
    "rotation_rpy",
    "pose_matrix",
    "mount_pose",
    "mount_pose_rad",
    "invert_pose",
    "transform_points",
    "transform_directions",
    "rotate_components_f32",
    "rep103_from_thesis",
    "quaternion_from_rotation",
    "rotation_from_quaternion",
    "rpy_from_rotation",
]

#: Rotation taking vectors in a REP 103 body frame (x fwd, y left, z up) to the
#: OpenCV optical frame (x right, y down, z fwd): x_opt = -y, y_opt = -z, z_opt = x.
OPTICAL_FROM_BODY = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])

#: Rotation taking REP 103 train vectors to the thesis's train frame
#: (X right, Y up, Z forward): X = -y, Y = z, Z = x.
THESIS_FROM_REP103 = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def rotation_rpy(roll_rad: npt.ArrayLike, pitch_rad: npt.ArrayLike, yaw_rad: npt.ArrayLike, *,
                 out: np.ndarray | None = None) -> np.ndarray:
    """Rotation matrix ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (REP 103).

    Parameters
    ----------
    roll_rad, pitch_rad, yaw_rad : float or ndarray of shape (N,)
        Angles in radians about x, y and z.
    out : ndarray of shape (3, 3) or (N, 3, 3), float64, optional
        Where to write the rotation (e.g. the ``[..., :3, :3]`` block of poses, so that a pose stack is
        filled without a temporary: :meth:`railcert.harness.world.alignment.Alignment.poses_at`); the same
        values as without it.

    Returns
    -------
    ndarray of shape (3, 3), or (N, 3, 3) for array input (``out`` when given).

    Notes
    -----
    With ``c_a = cos a`` and ``s_a = sin a``::

        R = [[c_y c_p,  (c_y s_p) s_r - s_y c_r,  (c_y s_p) c_r + s_y s_r],
             [s_y c_p,  (s_y s_p) s_r + c_y c_r,  (s_y s_p) c_r - c_y s_r],
             [-s_p,     c_p s_r,                  c_p c_r]]

    evaluated in that order (``c_y s_p`` and ``s_y s_p`` once each: the products ``cy * sp * sr`` always
    formed first), so every entry has the bits it always had.
    """
    roll = np.asarray(roll_rad, dtype=np.float64)
    pitch = np.asarray(pitch_rad, dtype=np.float64)
    yaw = np.asarray(yaw_rad, dtype=np.float64)
    shape = roll.shape if roll.shape == pitch.shape == yaw.shape else np.broadcast_shapes(roll.shape, pitch.shape,
                                                                                          yaw.shape)
    if out is None:
        out = np.empty(shape + (3, 3))
    elif out.shape != shape + (3, 3) or out.dtype != np.float64:
        raise ValueError(f"rotation_rpy(out=...): out has shape {out.shape} and dtype {out.dtype}; the angles need "
                         f"a float64 array of shape {shape + (3, 3)} (or pass no out)")
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    cy_sp, sy_sp = cy * sp, sy * sp
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy_sp * sr - sy * cr
    out[..., 0, 2] = cy_sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy_sp * sr + cy * cr
    out[..., 1, 2] = sy_sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def pose_matrix(rotation: npt.ArrayLike, translation: npt.ArrayLike) -> np.ndarray:
    """Homogeneous pose from ``rotation (..., 3, 3)`` and ``translation (..., 3)``."""
    rotation = np.asarray(rotation, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64)
    shape = np.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    pose = np.zeros(shape + (4, 4))
    pose[..., :3, :3] = rotation
    pose[..., :3, 3] = translation
    pose[..., 3, 3] = 1.0
    return pose


def mount_pose_rad(*, x_m: float = 0.0, y_m: float = 0.0, z_m: float = 0.0, roll_rad: float = 0.0,
                   pitch_rad: float = 0.0, yaw_rad: float = 0.0) -> np.ndarray:
    """Pose ``T_train_sensor`` of a sensor mounted on the train (angles in radians, as a MountSpec holds them)."""
    return pose_matrix(rotation_rpy(roll_rad, pitch_rad, yaw_rad), [x_m, y_m, z_m])


def mount_pose(*, x_m: float = 0.0, y_m: float = 0.0, z_m: float = 0.0, roll_deg: float = 0.0, pitch_deg: float = 0.0,
               yaw_deg: float = 0.0) -> np.ndarray:
    """Pose ``T_train_sensor`` from angles in degrees (poses written by hand; a scenario's MountSpec is in
    radians already: :func:`mount_pose_rad`)."""
    return mount_pose_rad(x_m=x_m, y_m=y_m, z_m=z_m, roll_rad=np.radians(roll_deg), pitch_rad=np.radians(pitch_deg),
                          yaw_rad=np.radians(yaw_deg))


def invert_pose(pose: npt.ArrayLike) -> np.ndarray:
    """Inverse of a rigid pose (or a stack of poses) without a general matrix inverse."""
    pose = np.asarray(pose, dtype=np.float64)
    rotation_t = np.swapaxes(pose[..., :3, :3], -1, -2)
    translation = -np.einsum("...ij,...j->...i", rotation_t, pose[..., :3, 3])
    return pose_matrix(rotation_t, translation)


def transform_points(pose: npt.ArrayLike, points: npt.ArrayLike) -> np.ndarray:
    """Apply ``pose (4, 4)`` or per-point poses ``(N, 4, 4)`` to ``points (N, 3)``."""
    pose = np.asarray(pose, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    if pose.ndim == 2:
        return points @ pose[:3, :3].T + pose[:3, 3]
    return np.einsum("nij,nj->ni", pose[:, :3, :3], points) + pose[:, :3, 3]


def transform_directions(pose: npt.ArrayLike, directions: npt.ArrayLike) -> np.ndarray:
    """Rotate ``directions (N, 3)`` by ``pose`` (translation ignored)."""
    pose = np.asarray(pose, dtype=np.float64)
    directions = np.asarray(directions, dtype=np.float64)
    if pose.ndim == 2:
        return directions @ pose[:3, :3].T
    return np.einsum("nij,nj->ni", pose[:, :3, :3], directions)


def rotate_components_f32(rotation: npt.ArrayLike, x: npt.ArrayLike, y: npt.ArrayLike, z: npt.ArrayLike, *,
                          order: str = "C") -> np.ndarray:
    """``rotation @ v`` for the vectors ``v = (x[i], y[i], z[i])``, in float32, without BLAS.

    Parameters
    ----------
    rotation : array_like of shape (3, 3)
    x, y, z : ndarray of shape (N,)
        The vectors' components (contiguous arrays read fastest).
    order : {"C", "F"}, keyword-only
        The result's memory order: "C" interleaved rows; "F" each component contiguous (written without
        the strided copy; the ray engines take it as it is, ``railcert.sensors.engines.base.check_rays``).

    Returns
    -------
    ndarray of shape (N, 3), float32, C- or Fortran-contiguous as ``order`` says

    Notes
    -----
    Nine single-threaded float32 multiply-adds over the component arrays.  A
    ``(N, 3) @ (3, 3)`` matmul is faster on an idle machine (OpenBLAS sgemm,
    0.75 ms for 307k vectors on two cores), but in a process whose other thread
    pool is busy -- Dr.Jit's, right after the Mitsuba engine's cast -- OpenBLAS's
    threads starve and the same product took 62 ms (the best of 20 frames of
    the Kinect model); this takes about 3 ms either way.
    """
    if order not in ("C", "F"):
        raise ValueError(f"order={order!r}: must be 'C' (interleaved rows) or 'F' (contiguous components)")
    r = np.asarray(rotation, dtype=np.float32)
    n = len(x)
    columns = np.empty((3, n), dtype=np.float32) if order == "F" else None
    out = columns.T if columns is not None else np.empty((n, 3), dtype=np.float32)
    tmp = np.empty(n, dtype=np.float32)
    acc = np.empty(n, dtype=np.float32) if columns is None else None
    for row in range(3):
        into = acc if columns is None else columns[row]
        np.multiply(x, r[row, 0], out=into)
        into += np.multiply(y, r[row, 1], out=tmp)
        into += np.multiply(z, r[row, 2], out=tmp)
        if columns is None:
            out[:, row] = into
    return out


def rep103_from_thesis(vectors: npt.ArrayLike) -> np.ndarray:
    """Convert thesis train coordinates (X right, Y up, Z forward) to REP 103 (x fwd, y left, z up)."""
    return np.asarray(vectors, dtype=np.float64) @ THESIS_FROM_REP103


def quaternion_from_rotation(rotation: npt.ArrayLike) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` of rotation matrices (Shepperd's method, vectorised).

    Parameters
    ----------
    rotation : array_like of shape (..., 3, 3)
        Proper rotation matrices (a pose's ``[:3, :3]`` block).

    Returns
    -------
    ndarray of shape (..., 4), float64
        ``q = [w, x, y, z]`` with ``R = I + 2 w [v]x + 2 [v]x^2`` (``v = (x, y, z)``,
        Hamilton convention, the rotation by angle ``2 acos(w)`` about ``v``),
        normalised, sign chosen so that ``w >= 0`` (for ``w == 0`` exactly the
        first non-zero of ``x, y, z`` is positive).
    """
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape[-2:] != (3, 3):
        raise ValueError(f"rotation must have shape (..., 3, 3), got {r.shape}")
    m00, m01, m02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    m10, m11, m12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    m20, m21, m22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    # Four candidates, each |4 q_k| * q: the one with the largest |q_k| is well conditioned.
    candidates = np.stack([
        np.stack([1.0 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], axis=-1),
        np.stack([m21 - m12, 1.0 + m00 - m11 - m22, m01 + m10, m02 + m20], axis=-1),
        np.stack([m02 - m20, m01 + m10, 1.0 - m00 + m11 - m22, m12 + m21], axis=-1),
        np.stack([m10 - m01, m02 + m20, m12 + m21, 1.0 - m00 - m11 + m22], axis=-1),
    ], axis=-2)  # (..., 4, 4): row k is 4 q_k q
    # |q_k|^2 is proportional to candidates[k, k]; pick the largest.
    best = np.argmax(np.einsum("...kk->...k", candidates), axis=-1)
    q = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    # Sign: w >= 0; on w == 0 the first non-zero vector component positive.
    lead = np.where(q[..., 0] != 0.0, q[..., 0],
                    np.where(q[..., 1] != 0.0, q[..., 1], np.where(q[..., 2] != 0.0, q[..., 2], q[..., 3])))
    return np.where((lead < 0.0)[..., None], -q, q)


def rotation_from_quaternion(x: float, y: float, z: float, w: float) -> np.ndarray:
    """Rotation matrix (3, 3) of the quaternion ``x, y, z, w`` (OpenLABEL's order; normalised first).

    The inverse of :func:`quaternion_from_rotation` (Hamilton convention); a
    quaternion of zero length raises ``ValueError``.
    """
    q = np.array([w, x, y, z], dtype=np.float64)
    norm = np.linalg.norm(q)
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"quaternion (x, y, z, w) = ({x!r}, {y!r}, {z!r}, {w!r}) has no direction: its length "
                         "must be finite and > 0")
    q /= norm
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rpy_from_rotation(rotation: npt.ArrayLike) -> tuple[float, float, float]:
    """``(roll, pitch, yaw)`` in radians of a rotation (3, 3): the inverse of :func:`rotation_rpy`.

    Pitch in [-pi/2, pi/2]; at pitch = +-pi/2 (gimbal lock) roll and yaw are one angle and roll takes it.
    """
    r = np.asarray(rotation, dtype=np.float64)[:3, :3]
    pitch = float(np.arcsin(-np.clip(r[2, 0], -1.0, 1.0)))
    return float(np.arctan2(r[2, 1], r[2, 2])), pitch, float(np.arctan2(r[1, 0], r[0, 0]))
