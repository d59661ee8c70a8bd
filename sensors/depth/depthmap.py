"""Ground-truth floating-point depth maps at any resolution (thesis §6.3.7, output mode 4).

BlenSor "extends the Blender functionality to facilitate exporting of a
floating point depth map, rendered at an arbitrary resolution", used as ground
truth for algorithms working on 2.5-D data.  :func:`render_depth_map` does the
same for a railcert scene: an ideal pinhole camera (no noise, no lens
distortion, no sensor model) casts one ray through the centre of every pixel,
in one vectorised engine call, and records per pixel

* ``depth_m`` -- distance of the first surface along the optical axis (the
  "z-buffer" value, what a 2.5-D algorithm expects);
* ``range_m`` -- radial distance along the pixel's ray;
* ``object_id`` -- the hit object (-1: nothing);
* ``normal_world`` -- the hit triangle's unit normal, world frame, facing the camera.

Camera model
------------
The camera pose is ``T_world_camera`` in a REP 103 body frame (x forward
along the optical axis, y left, z up; :mod:`railcert.harness.frames`).  Images use the
OpenCV optical frame ``OPTICAL_FROM_BODY`` (x right, y down, z forward):
pixel ``(v, u)`` (row ``v``, column ``u``) looks along the optical-frame ray
``((u - c_x) / f_x, (v - c_y) / f_y, 1)`` with

* ``f_x = W / (2 tan(fov_h / 2))``, ``f_y = H / (2 tan(fov_v / 2))`` (square
  pixels, ``f_y = f_x``, when ``fov_v_deg`` is None);
* ``c_x = (W - 1) / 2``, ``c_y = (H - 1) / 2``: pixel-*centre* coordinates,
  the centre of pixel (0, 0) is (0, 0), as in :attr:`TofSpec.camera_matrix`.

so ``intrinsics = [[f_x, 0, c_x], [0, f_y, c_y], [0, 0, 1]]`` projects a
point ``p_opt = OPTICAL_FROM_BODY @ (T_world_camera^-1 p_world)`` to
``(u, v, 1) = K p_opt / p_opt.z`` with ``depth_m[v, u] = p_opt.z``.

On the Mitsuba engine (its :meth:`~railcert.sensors.engines.mitsuba_engine.MitsubaEngine.fused_trace`
hook) the rays are made, cast and turned into depths in one Dr.Jit kernel, with the numpy path's float32
operations in its order, so every array is the numpy path's byte for byte (issue 15: no (N, 3) ray arrays;
``benchmarks/README.md``); other engines, and Mitsuba with ``fused=False``, take the numpy path.

Files
-----
* ``.npz`` (:func:`write_npz` / :func:`read_npz`): every field, lossless;
* 16-bit PNG (:func:`write_png16` / :func:`read_png16`): §6.3.7's grey-scale
  depth image, ``value = round(65535 d / max_distance)``, 0 where nothing is
  hit or the depth exceeds ``max_distance``;
* PFM (:func:`write_pfm` / :func:`read_pfm`): the float32 depth exactly
  (inf stays inf), greyscale ``Pf``, little-endian, rows bottom to top as the
  format requires.

All writers are atomic (:func:`railcert.harness.fileio.atomic_write_bytes`).
"""

from __future__ import annotations

import io
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from railcert.harness.fileio import atomic_write_bytes
from railcert.harness.frames import OPTICAL_FROM_BODY
from railcert.sensors.engines.base import Engine
from railcert.sensors.range import steps
from railcert.sensors.range.device import device_array

__all__ = [
    "DepthMap",
    "camera_intrinsics",
    "render_depth_map",
    "write_npz",
    "read_npz",
    "write_png16",
    "read_png16",
    "write_pfm",
    "read_pfm",
]

_RIGID_TOLERANCE = 1e-6


@dataclass(frozen=True, eq=False)
class DepthMap:
    """One rendered ground-truth depth map.

    Attributes
    ----------
    depth_m : ndarray of shape (H, W), float32
        Depth along the optical axis in metres; ``inf`` where nothing is hit
        (or the range exceeds ``max_distance_m``).
    range_m : ndarray of shape (H, W), float32
        Distance along the pixel's ray; ``inf`` where nothing is hit.
    object_id : ndarray of shape (H, W), int32
        Hit object's id; -1 where nothing is hit.
    normal_world : ndarray of shape (H, W, 3), float32
        Unit face normal of the hit triangle in the world frame, oriented
        toward the camera; zeros where nothing is hit.
    intrinsics : ndarray of shape (3, 3), float64
        OpenCV camera matrix in pixel-centre coordinates (module docstring).
    pose_world : ndarray of shape (4, 4), float64
        ``T_world_camera`` (REP 103 body frame, optical axis +x).
    time_s : float
        Time at which the scene was posed.
    max_distance_m : float
        Range cut-off of the render (``inf``: none); default 16-bit PNG scale.
    """

    depth_m: np.ndarray
    range_m: np.ndarray
    object_id: np.ndarray
    normal_world: np.ndarray
    intrinsics: np.ndarray
    pose_world: np.ndarray
    time_s: float = 0.0
    max_distance_m: float = math.inf

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return self.depth_m.shape

    @property
    def hit(self) -> np.ndarray:
        """ndarray of shape (H, W), bool: the pixel's ray hit a surface."""
        return self.object_id >= 0

    def depth16(self, max_distance_m: float | None = None) -> np.ndarray:
        """§6.3.7 16-bit image ``round(65535 d / max_distance)``; 0 where no hit or ``d > max_distance``.

        Parameters
        ----------
        max_distance_m : float or None
            Scale; None uses :attr:`max_distance_m` (which must then be finite).
        """
        scale = self.max_distance_m if max_distance_m is None else float(max_distance_m)
        if not (math.isfinite(scale) and scale > 0.0):
            raise ValueError(f"max_distance_m={scale!r}: the 16-bit depth image needs a finite positive scale "
                             "(pass max_distance_m, or render with one)")
        depth = self.depth_m.astype(np.float64)
        ok = np.isfinite(depth) & (depth <= scale)
        out = np.zeros(depth.shape, dtype=np.uint16)
        out[ok] = np.round(65535.0 * depth[ok] / scale).astype(np.uint16)
        return out


def camera_intrinsics(width_px: int, height_px: int, fov_h_deg: float, fov_v_deg: float | None = None) -> np.ndarray:
    """OpenCV camera matrix (3, 3) of the pinhole model (module docstring); square pixels if ``fov_v_deg`` is None."""
    width_px, height_px = _check_size("width_px", width_px), _check_size("height_px", height_px)
    fx = 0.5 * width_px / math.tan(math.radians(_check_fov("fov_h_deg", fov_h_deg)) / 2.0)
    fy = fx if fov_v_deg is None else 0.5 * height_px / math.tan(math.radians(_check_fov("fov_v_deg", fov_v_deg)) / 2.0)
    return np.array([[fx, 0.0, 0.5 * (width_px - 1)], [0.0, fy, 0.5 * (height_px - 1)], [0.0, 0.0, 1.0]])


def _check_size(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}={value!r}: must be an int >= 1")
    return int(value)


def _check_fov(name: str, value) -> float:
    value = float(value)
    if not (0.0 < value < 180.0):
        raise ValueError(f"{name}={value!r}: must lie in (0, 180) degrees")
    return value


def _check_pose(pose) -> np.ndarray:
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise ValueError(f"pose_world must be a finite (4, 4) matrix T_world_camera, got shape {pose.shape}")
    rotation = pose[:3, :3]
    error = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
    if error > _RIGID_TOLERANCE or not np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0]) or np.linalg.det(rotation) < 0:
        raise ValueError(f"pose_world must be a rigid pose (orthonormal right-handed rotation, last row [0, 0, 0, 1]); "
                         f"|R^T R - I| = {error:.3g}")
    return pose


def render_depth_map(engine: Engine, pose_world: ArrayLike, *, width_px: int, height_px: int, fov_h_deg: float,
                     fov_v_deg: float | None = None, time_s: float = 0.0,
                     max_distance_m: float = math.inf) -> DepthMap:
    """Render the ground-truth depth map seen from ``pose_world`` (thesis §6.3.7, mode 4).

    Parameters
    ----------
    engine : Engine
        Ray engine over the scene (:func:`railcert.sensors.engines.make_engine`).
    pose_world : array_like of shape (4, 4)
        ``T_world_camera``, REP 103 body frame: the camera looks along its +x.
    width_px, height_px : int, keyword-only
        Any resolution (2000 x 2000 takes one cast of 4 M rays, ~0.5 GB peak).
    fov_h_deg : float, keyword-only
        Horizontal field of view (full angle, degrees, in (0, 180)).
    fov_v_deg : float or None, keyword-only
        Vertical field of view; None: square pixels (``f_y = f_x``).
    time_s : float, keyword-only
        Time at which moving objects are posed (every pixel at the same instant).
    max_distance_m : float, keyword-only
        Hits with a range beyond this are reported as misses; also the default
        scale of :meth:`DepthMap.depth16`.

    Returns
    -------
    DepthMap
    """
    pose = _check_pose(pose_world)
    width_px, height_px = _check_size("width_px", width_px), _check_size("height_px", height_px)
    max_distance_m = float(max_distance_m)
    if not max_distance_m > 0.0:  # also NaN
        raise ValueError(f"max_distance_m={max_distance_m!r}: must be > 0 (inf: no cut-off)")
    time_s = float(time_s)
    if not math.isfinite(time_s):
        raise ValueError(f"time_s={time_s!r}: must be finite")
    K = camera_intrinsics(width_px, height_px, fov_h_deg, fov_v_deg)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]

    # Optical-frame rays (x, y, 1) per pixel, row-major (v, u) so consecutive
    # rays are neighbours (coherent).  1 / |(x, y, 1)| is the cosine to the
    # optical axis: depth = range * cos.
    x = ((np.arange(width_px) - cx) / fx).astype(np.float32)
    y = ((np.arange(height_px) - cy) / fy).astype(np.float32)
    # (H, W) float32 passes with preallocated buffers: the float64 (H, W) temporaries of the
    # direct expressions cost more than the cast's own numpy work at 2000 x 2000.
    inv_norm = np.add(np.square(x)[None, :], np.square(y)[:, None] + np.float32(1.0))
    np.sqrt(inv_norm, out=inv_norm)
    np.divide(np.float32(1.0), inv_norm, out=inv_norm)
    # world direction = R_world_body @ OPTICAL_FROM_BODY^T @ optical; with
    # optical = (x, y, 1) this is x * a + y * b + c for three world vectors.
    to_world = (pose[:3, :3] @ OPTICAL_FROM_BODY.T).astype(np.float32)
    a, b, c = to_world[:, 0], to_world[:, 1], to_world[:, 2]
    fused = steps.fused_hits(engine, None)  # no scene tables, no mirrors: only whether the engine lends its trace
    if fused is not None:
        range_m, object_id, normal, depth_m = _cast_in_dr(fused, pose, x, y, to_world, time_s, max_distance_m)
        return _depth_map(depth_m, range_m, object_id, normal, K, pose, time_s, max_distance_m)
    # each component contiguous, handed over as (N, 3) in Fortran order (the engines take it without
    # interleaving it; railcert.sensors.engines.base.check_rays), and the one origin as a broadcast
    components = np.empty((3, height_px, width_px), dtype=np.float32)
    for k in range(3):
        np.add((x * a[k])[None, :], (y * b[k] + c[k])[:, None], out=components[k])
        components[k] *= inv_norm
    directions = components.reshape(3, -1).T
    origins = np.broadcast_to(pose[:3, 3].astype(np.float32), directions.shape)

    hits = engine.cast(origins, directions, time_s, check=False, coherent=True)
    del components, directions, origins

    # The engine hands over fresh arrays with misses already inf / -1 / 0 (the contract):
    # only hits beyond max_distance_m need to become misses.
    range_m = hits.t_hit.reshape(height_px, width_px)
    object_id = hits.object_id.reshape(height_px, width_px)
    normal = hits.normal.reshape(height_px, width_px, 3)
    far = np.flatnonzero((range_m > np.float32(max_distance_m)).ravel() & (object_id.ravel() >= 0))
    if len(far):
        range_m.reshape(-1)[far] = np.inf
        object_id.reshape(-1)[far] = -1
        normal.reshape(-1, 3)[far] = 0.0
    depth_m = range_m * inv_norm  # inf on a miss
    return _depth_map(depth_m, range_m, object_id, normal, K, pose, time_s, max_distance_m)


def _depth_map(depth_m: np.ndarray, range_m: np.ndarray, object_id: np.ndarray, normal: np.ndarray, K: np.ndarray,
               pose: np.ndarray, time_s: float, max_distance_m: float) -> DepthMap:
    """The :class:`DepthMap` of the arrays (made read-only, the pose copied)."""
    for array in (depth_m, range_m, object_id, normal, K):
        array.setflags(write=False)
    pose = pose.copy()
    pose.setflags(write=False)
    return DepthMap(depth_m=depth_m, range_m=range_m, object_id=object_id, normal_world=normal, intrinsics=K,
                    pose_world=pose, time_s=time_s, max_distance_m=max_distance_m)


def _cast_in_dr(fused, pose: np.ndarray, x: np.ndarray, y: np.ndarray, to_world: np.ndarray, time_s: float,
                max_distance_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`render_depth_map`'s rays, cast and depths in one Dr.Jit kernel (issue 15), the same bits.

    The engine's :attr:`~railcert.sensors.engines.mitsuba_engine.FusedTrace.hits`: the pixel rays are made
    in the kernel from the ``x`` (W,) and ``y`` (H,) tables with the numpy path's float32 operations in its
    order (``(x a_k + (y b_k + c_k)) (1 / sqrt(x^2 + (y^2 + 1)))``, IEEE-rounded alike: Dr.Jit's portable target
    has fast math off), so the engine traces the same rays to the same hits; no (N, 3) ray arrays, and the
    depth, the cut-off and the misses in the same kernel.  Returns ``range_m``, ``object_id`` (H, W),
    ``normal`` (H, W, 3) and ``depth_m`` (H, W).
    """
    dr, m = fused.dr, fused.m
    height, width = len(y), len(x)
    pixel = dr.arange(m.UInt32, height * width)
    row = pixel // width
    xs = dr.gather(m.Float, device_array(m.Float, x), pixel - row * width)
    ys = dr.gather(m.Float, device_array(m.Float, y), row)
    inv_norm = 1.0 / dr.sqrt(xs * xs + (ys * ys + 1.0))
    a, b, c = (dr.opaque(m.Vector3f, to_world[:, k].tolist()) for k in range(3))
    direction = m.Vector3f(*((xs * a[k] + (ys * b[k] + c[k])) * inv_norm for k in range(3)))
    ray = m.Ray3f(dr.opaque(m.Point3f, pose[:3, 3].astype(np.float32).tolist()), direction)
    t, oid, n = fused.hits(ray, time_s)
    far = (t > dr.opaque(m.Float, max_distance_m)) & (oid >= 0)  # hits beyond max_distance_m become misses
    t = dr.select(far, np.inf, t)
    oid = dr.select(far, -1, oid)
    n_flat = dr.ravel(dr.select(far, 0.0, n), order="F")  # (x0, y0, z0, x1, ...): C-contiguous (N, 3)
    depth = t * inv_norm  # inf on a miss
    dr.eval(t, oid, n_flat, depth)
    shape = (height, width)
    return (t.numpy().reshape(shape), oid.numpy().reshape(shape), n_flat.numpy().reshape(height, width, 3),
            depth.numpy().reshape(shape))


# --- files ----------------------------------------------------------------------------------

_NPZ_FIELDS = ("depth_m", "range_m", "object_id", "normal_world", "intrinsics", "pose_world")


def write_npz(depth_map: DepthMap, path: str | os.PathLike[str]) -> Path:
    """Every field of ``depth_map`` as an uncompressed ``.npz`` (atomic)."""
    buffer = io.BytesIO()
    arrays = {name: np.asarray(getattr(depth_map, name)) for name in _NPZ_FIELDS}
    np.savez(buffer, **arrays, time_s=np.float64(depth_map.time_s),
             max_distance_m=np.float64(depth_map.max_distance_m))
    return atomic_write_bytes(path, buffer.getvalue())


def read_npz(path: str | os.PathLike[str]) -> DepthMap:
    """Read a file written by :func:`write_npz`."""
    with np.load(path, allow_pickle=False) as data:
        fields = {name: data[name] for name in _NPZ_FIELDS}
        return DepthMap(**fields, time_s=float(data["time_s"]), max_distance_m=float(data["max_distance_m"]))


def write_png16(depth_map: DepthMap, path: str | os.PathLike[str], *, max_distance_m: float | None = None) -> Path:
    """16-bit grey-scale PNG of :meth:`DepthMap.depth16` (thesis §6.3.7; atomic)."""
    from PIL import Image

    image = Image.fromarray(depth_map.depth16(max_distance_m))
    buffer = io.BytesIO()
    image.save(buffer, format="PNG")
    return atomic_write_bytes(path, buffer.getvalue())


def read_png16(path: str | os.PathLike[str], max_distance_m: float | None = None) -> np.ndarray:
    """Read a 16-bit PNG: the raw uint16 values (H, W), or depths in metres (0 -> inf) if ``max_distance_m`` is given."""
    from PIL import Image

    with Image.open(path) as image:
        values = np.array(image)
    if values.dtype != np.uint16:
        values = values.astype(np.uint16)
    if max_distance_m is None:
        return values
    depth = values.astype(np.float64) * (float(max_distance_m) / 65535.0)
    depth[values == 0] = np.inf
    return depth


def write_pfm(depth_map_or_array: DepthMap | np.ndarray, path: str | os.PathLike[str]) -> Path:
    """Float32 depth (``DepthMap.depth_m`` or an (H, W) array) as greyscale little-endian PFM (atomic, exact)."""
    depth = depth_map_or_array.depth_m if isinstance(depth_map_or_array, DepthMap) else depth_map_or_array
    depth = np.asarray(depth, dtype="<f4")
    if depth.ndim != 2:
        raise ValueError(f"PFM depth must have shape (H, W), got {depth.shape}")
    height, width = depth.shape
    header = f"Pf\n{width} {height}\n-1.0\n".encode("ascii")
    return atomic_write_bytes(path, header + np.ascontiguousarray(depth[::-1]).tobytes())


def read_pfm(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a greyscale PFM (either byte order) into an (H, W) float32 array, top row first."""
    data = Path(path).read_bytes()
    header = re.match(rb"(\S+)\s+(\d+)\s+(\d+)\s+(\S+)\s", data[:256])
    if header is None or header.group(1) != b"Pf":
        raise ValueError(f"{path}: not a greyscale PFM (expected 'Pf <width> <height> <scale>')")
    width, height, scale = int(header.group(2)), int(header.group(3)), float(header.group(4))
    dtype = "<f4" if scale < 0 else ">f4"
    values = np.frombuffer(data, dtype=dtype, count=width * height, offset=header.end())
    return values.reshape(height, width)[::-1].astype(np.float32)
