"""Types, input checks and the engine-independent half of every ray engine.

The ray-engine contract (docs/ARCHITECTURE.md, "Core types" and "Engines and scene
sources") is defined here:

* :class:`MeshInstance` -- one triangle mesh with an object id and an optional
  rigid motion ``T_world_object(t)`` (a core type, :mod:`railcert.harness.scene`,
  re-exported here with :class:`EngineError` and :class:`RayInputError`);
* :class:`Hits` -- the first hit of every ray (distance, object, triangle,
  face normal, barycentric coordinates);
* :class:`Engine` -- the protocol every engine implements (``cast`` and
  ``cast_raw``);
* :class:`EngineError` -- raised for unknown engine names, unusable engines
  and invalid inputs.

:class:`RayEngineBase` implements the part of ``cast`` that does not depend on
the ray tracer: input checks, per-ray time handling and moving objects.
Static instances live in one acceleration structure built once; each moving
instance has its own structure in its own frame, and every call transforms the
rays (not the mesh) into that frame with the inverse pose at each ray's time,
so nothing is ever rebuilt per call.  Engines only provide "cast these rays
against the static scene" and "cast these rays against moving instance k";
an engine that can do better overrides :meth:`RayEngineBase._cast_scene`
(Mitsuba fuses all of it into Dr.Jit kernels).

Units are SI (metres, seconds).  Poses follow :mod:`railcert.harness.frames`
(``T_parent_child`` maps child coordinates to parent coordinates).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from railcert.harness.defaults import ENGINE_NAMES  # defined once, for the parsers; public here
from railcert.harness.frames import invert_pose, transform_directions, transform_points
# the mesh type and its input errors are core (a world hands meshes to an engine without importing it)
from railcert.harness.scene import EngineError, MeshInstance, RayInputError

__all__ = [
    "ENGINE_NAMES",
    "EngineBackend",
    "UNIT_TOLERANCE",
    "EngineError",
    "RayInputError",
    "MeshInstance",
    "Hits",
    "Engine",
    "RayEngineBase",
    "check_rays",
    "shared_origin",
    "ray_times",
    "face_normals",
    "rays_look_coherent",
]


#: Largest accepted ``| |d|^2 - 1 |`` for a ray direction ``d``.  Float32 unit
#: vectors are good to ~1e-7; 1e-4 (|d| within 5e-5 of 1) only rejects
#: directions that were never normalised, which would silently scale t_hit.
UNIT_TOLERANCE = 1e-4

#: Relative (to the box diagonal) and absolute padding of a moving instance's
#: bounding box in the ray-culling test, so that rays grazing the box are cast
#: rather than culled by float rounding.
_BOX_PAD_REL = 1e-4
_BOX_PAD_ABS_M = 1e-6

#: Rays per consecutive-pair sample in :func:`rays_look_coherent`.
_COHERENCE_SAMPLES = 1024


@dataclass(frozen=True)
class EngineBackend:
    """One ray engine as :func:`railcert.sensors.engines.make_engine` finds it on ``ENGINES``.

    Attributes
    ----------
    name : str
        The engine's name (``--engine NAME``).
    options : tuple of str
        The keyword options its factory takes.
    status : callable
        ``status() -> (usable, reason)``: whether it is usable on this machine, in one line.
    factory : callable
        ``factory(meshes, **options) -> Engine``; imports the engine's heavy library only when called.
    """

    name: str
    options: tuple[str, ...]
    status: Callable[[], tuple[bool, str]]
    factory: Callable[..., Engine]


@dataclass(frozen=True)
class Hits:
    """First hit of each ray; misses are ``inf`` / ``-1`` / zeros.

    Attributes
    ----------
    t_hit : ndarray of shape (N,), float32
        Distance in metres along the unit ray direction; ``+inf`` on a miss.
    object_id : ndarray of shape (N,), int32
        :attr:`MeshInstance.object_id` of the hit instance; ``-1`` on a miss.
    primitive_id : ndarray of shape (N,), int32
        Index of the hit triangle within that instance's ``faces``; ``-1`` on
        a miss.
    normal : ndarray of shape (N, 3), float32
        Unit geometric (face) normal in the world frame, oriented against the
        ray (``dot(normal, direction) <= 0``); zeros on a miss.
    uv : ndarray of shape (N, 2), float32
        Barycentric ``(u, v)`` of the hit point ``p = (1-u-v) v0 + u v1 + v v2``
        of that triangle; zeros on a miss.
    """

    t_hit: np.ndarray
    object_id: np.ndarray
    primitive_id: np.ndarray
    normal: np.ndarray
    uv: np.ndarray

    def __len__(self) -> int:
        return len(self.t_hit)

    @property
    def hit(self) -> np.ndarray:
        """ndarray of shape (N,), bool: True where the ray hit something."""
        return self.object_id >= 0

    @classmethod
    def misses(cls, n: int) -> Hits:
        """``n`` misses (``inf``, ``-1``, zeros)."""
        return cls(
            t_hit=np.full(n, np.inf, dtype=np.float32),
            object_id=np.full(n, -1, dtype=np.int32),
            primitive_id=np.full(n, -1, dtype=np.int32),
            normal=np.zeros((n, 3), dtype=np.float32),
            uv=np.zeros((n, 2), dtype=np.float32),
        )

    def points(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """World hit points ``o + t d``, ndarray of shape (N, 3) float64; NaN on a miss."""
        t = np.where(self.hit, self.t_hit.astype(np.float64), np.nan)
        return np.asarray(origins, dtype=np.float64) + t[:, None] * np.asarray(directions, dtype=np.float64)


@runtime_checkable
class Engine(Protocol):
    """What every ray engine provides (see :mod:`railcert.sensors.engines`)."""

    name: str

    def cast(self, origins: np.ndarray, directions: np.ndarray, time: float | np.ndarray = 0.0, *,
             check: bool = True, coherent: bool | None = None) -> Hits:
        """First hit of each ray against the whole scene, moving instances placed at each ray's time.

        Parameters
        ----------
        origins : ndarray of shape (N, 3)
            Ray origins in metres, world frame; rays from one point may give
            ``np.broadcast_to(origin, (N, 3))`` (:func:`shared_origin`).
        directions : ndarray of shape (N, 3)
            Unit ray directions, world frame (checked, never renormalised).
        time : float or ndarray of shape (N,), float64
            Time of each ray in seconds (a float applies to all rays).
        check : bool, keyword-only
            Check unit directions and finite origins (False for rays unit by construction).
        coherent : bool or None, keyword-only
            The caller's knowledge of scan-line order; None: the engine decides.
        """
        ...

    def cast_raw(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Fastest cast of the same rays against the static scene only; t_hit of shape (N,) float32."""
        ...


def check_rays(origins: npt.ArrayLike, directions: npt.ArrayLike, *, check_unit: bool = True
              ) -> tuple[np.ndarray, np.ndarray]:
    """Check rays and return them as contiguous float32 arrays (one shared origin as a broadcast).

    Parameters
    ----------
    origins, directions : array_like of shape (N, 3)
        Ray origins (metres) and unit directions.  Rays from one point (a camera's) may pass ``origins`` as
        ``np.broadcast_to(origin, (N, 3))``: it stays a broadcast (:func:`shared_origin`), not N copies.
        A float32 array whose three components are each contiguous (``(3, N)`` transposed, Fortran order)
        is kept as it is, as a C-contiguous one is (no interleaving copy).
    check_unit : bool
        Also check that every direction has unit length within
        :data:`UNIT_TOLERANCE` and every origin is finite (two passes over
        the data, ~1 ms per million rays).

    Returns
    -------
    origins, directions : ndarray of shape (N, 3), float32
        C- or Fortran-contiguous; ``origins`` a read-only broadcast of one float32 row where it was given as one.

    Raises
    ------
    RayInputError
        Wrong shapes, non-finite origins, or a direction that is not unit length.
    """
    one = shared_origin(origins)
    o = _contiguous_float32(origins) if one is None else np.broadcast_to(one, np.shape(origins))
    d = _contiguous_float32(directions)
    if o.ndim != 2 or o.shape[1] != 3:
        raise RayInputError(f"origins must have shape (N, 3), got {o.shape}")
    if d.shape != o.shape:
        raise RayInputError(f"directions must have the shape of origins {o.shape}, got {d.shape}")
    if check_unit and len(o):
        # One reduction instead of an elementwise isfinite: NaN and inf propagate.
        if not np.isfinite(o.sum(dtype=np.float64)):
            bad = int(np.flatnonzero(~np.isfinite(o).all(axis=1))[0])
            raise RayInputError(f"origins must be finite; origins[{bad}] = {o[bad].tolist()}")
        err = np.abs(np.einsum("ij,ij->i", d, d) - np.float32(1.0))
        worst = int(np.argmax(err))
        if not err[worst] <= UNIT_TOLERANCE:  # also catches NaN
            raise RayInputError(
                f"directions must be unit vectors (| |d|^2 - 1 | <= {UNIT_TOLERANCE:g}); "
                f"directions[{worst}] = {d[worst].tolist()} has |d| = {float(np.sqrt(np.dot(d[worst], d[worst]))):.6g}"
            )
    return o, d


def _contiguous_float32(values: npt.ArrayLike) -> np.ndarray:
    """``values`` as float32, C-contiguous unless it already is float32 in either contiguous order."""
    if isinstance(values, np.ndarray) and values.dtype == np.float32 and values.flags.f_contiguous:
        return values
    return np.ascontiguousarray(values, dtype=np.float32)


def shared_origin(origins: npt.ArrayLike) -> np.ndarray | None:
    """The one origin of rays given as ``np.broadcast_to(origin, (N, 3))`` (row stride 0), float32 (3,); else None.

    A camera-like sensor's N rays start at one point: the engines trace them from that point without N
    copies of it (a 2000 x 2000 depth map's 48 MB; issue 15, ``benchmarks/README.md``).
    """
    if not isinstance(origins, np.ndarray) or origins.ndim != 2 or origins.shape[1] != 3 or len(origins) < 2:
        return None
    if origins.strides[0] != 0:
        return None
    return np.ascontiguousarray(origins[0], dtype=np.float32)


def ray_times(time: npt.ArrayLike, n: int) -> np.ndarray:
    """Ray times as float64 seconds: shape (1,) for a scalar, (N,) for an array.

    Parameters
    ----------
    time : float or array_like of shape (N,)
        Time of every ray, or of each ray, in seconds.
    n : int
        Number of rays N.

    Returns
    -------
    ndarray of shape (1,) or (N,), float64
        A scalar stays one element so a moving instance is posed once, not N times.
    """
    t = np.asarray(time, dtype=np.float64)
    if t.ndim == 0:
        t = t.reshape(1)
    elif t.shape != (n,):
        raise RayInputError(f"time must be a float or have shape ({n},) like the rays, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise RayInputError("time must be finite")
    return t


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit geometric normals ``normalize((v1 - v0) x (v2 - v0))`` of each triangle.

    Parameters
    ----------
    vertices : ndarray of shape (V, 3)
    faces : ndarray of shape (F, 3), int

    Returns
    -------
    ndarray of shape (F, 3), float32
        Zeros for degenerate (zero-area) triangles, which no engine reports as hit.
    """
    v = np.asarray(vertices, dtype=np.float64)
    v0, v1, v2 = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    n = np.cross(v1 - v0, v2 - v0)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0).astype(np.float32)


def rays_look_coherent(origins: np.ndarray, directions: np.ndarray, scale_m: float) -> bool:
    """Guess whether neighbouring rays are neighbours in space (scan-line order).

    Samples up to 1024 consecutive pairs (O(1) cost): coherent when the median
    angle between neighbouring directions is below 1 degree and the median
    distance between neighbouring origins is below ``1e-3 * scale_m``.

    Parameters
    ----------
    origins, directions : ndarray of shape (N, 3)
    scale_m : float
        Size of the scene in metres (its bounding-box diagonal).
    """
    n = len(directions)
    if n < 64:
        return False
    i = np.linspace(0, n - 2, min(_COHERENCE_SAMPLES, n - 1)).astype(np.intp)
    cos = np.einsum("ij,ij->i", directions[i], directions[i + 1])
    if np.median(cos) < np.cos(np.radians(1.0)):
        return False
    step = np.linalg.norm(origins[i + 1] - origins[i], axis=1)
    return bool(np.median(step) <= 1e-3 * max(scale_m, 1e-9))


@dataclass(frozen=True)
class _StaticResult:
    """What an engine returns for a cast against its static or per-object structure.

    Arrays may be written to in place by :class:`RayEngineBase`, so engines
    hand over arrays nobody else holds.
    """

    t: np.ndarray  # (N,) float32, inf on miss
    object_id: np.ndarray  # (N,) int32, -1 on miss
    prim: np.ndarray  # (N,) int32, -1 on miss
    uv: np.ndarray  # (N, 2) float32, zeros on miss
    normal: np.ndarray  # (N, 3) float32 unit face normal in the structure's frame, against the ray; zeros on miss


class RayEngineBase:
    """Engine-independent half of :class:`Engine`: checks, times, moving instances.

    Subclasses build their structures in ``__init__`` (after calling
    ``super().__init__``) and implement :meth:`_cast_static`,
    :meth:`_cast_moving` and :meth:`_cast_static_t`.

    Parameters
    ----------
    meshes : sequence of MeshInstance
        Static and moving instances; object ids must be unique.
    coherent : bool or "auto"
        Whether rays come in scan-line order (neighbouring rays are neighbours
        in space).  Engines with a coherent path (Mitsuba's
        ``coherent=True``) use it only then: it is ~2.5x faster on coherent
        rays and ~3x slower on shuffled ones.  "auto" decides per call with
        :func:`rays_look_coherent`.
    """

    name: str = "base"

    def __init__(self, meshes: Sequence[MeshInstance], *, coherent: bool | str = "auto") -> None:
        meshes = list(meshes)
        for m in meshes:
            if not isinstance(m, MeshInstance):
                raise RayInputError(f"meshes must be MeshInstance objects, got {type(m).__name__}")
        ids = [m.object_id for m in meshes]
        if len(set(ids)) != len(ids):
            seen, dup = set(), []
            for i in ids:
                (dup.append(i) if i in seen else seen.add(i))
            raise EngineError(f"object ids must be unique per engine; duplicated: {sorted(set(dup))}")
        if coherent not in (True, False, "auto"):
            raise EngineError(f"coherent must be one of True, False, 'auto'; got {coherent!r}")
        self.coherent = coherent
        # Instances without triangles can never be hit; leaving them out keeps
        # the backends away from empty geometry (which Embree rejects).
        self._static = [m for m in meshes if m.motion is None and len(m.faces)]
        self._moving = [m for m in meshes if m.motion is not None and len(m.faces)]
        self._static_ids = np.array([m.object_id for m in self._static], dtype=np.int32)
        self._moving_ids = np.array([m.object_id for m in self._moving], dtype=np.int32)
        self._moving_boxes = [self._padded_box(m.vertices) for m in self._moving]
        self._moving_spheres = [self._bounding_sphere(m.vertices) for m in self._moving]
        if self._static:
            lo = np.min([m.vertices.min(axis=0) for m in self._static], axis=0)
            hi = np.max([m.vertices.max(axis=0) for m in self._static], axis=0)
            self._scale_m = float(np.linalg.norm(hi - lo))
        else:
            self._scale_m = 1.0

    # -- what a concrete engine implements ---------------------------------

    def _cast_static(self, o: np.ndarray, d: np.ndarray, coherent: bool) -> _StaticResult:
        """Cast float32 rays against the static structure.

        Normals must be unit, in the world frame and oriented against the ray.
        """
        raise NotImplementedError

    def _cast_moving(self, k: int, o: np.ndarray, d: np.ndarray, coherent: bool) -> _StaticResult:
        """Cast float32 rays, given in moving instance ``k``'s frame, against its own structure.

        Normals are in the object's frame, oriented against the (object-frame)
        ray; a rigid transform back to the world keeps that orientation.
        ``object_id`` is only read as hit (>= 0) or miss.
        """
        raise NotImplementedError

    def _cast_static_t(self, o: np.ndarray, d: np.ndarray, coherent: bool) -> np.ndarray:
        """Fastest t_hit-only cast against the static structure."""
        raise NotImplementedError

    # -- public API -------------------------------------------------------------

    @property
    def object_ids(self) -> tuple[int, ...]:
        """Object ids of every instance with triangles, static first."""
        return tuple(self._static_ids.tolist()) + tuple(self._moving_ids.tolist())

    def _use_coherent(self, o: np.ndarray, d: np.ndarray) -> bool:
        if self.coherent == "auto":
            return rays_look_coherent(o, d, self._scale_m)
        return bool(self.coherent)

    def cast_raw(self, origins: npt.ArrayLike, directions: npt.ArrayLike) -> np.ndarray:
        """Fastest cast of the rays against the static scene only (the benchmark baseline).

        No unit-length check, no moving instances, no ids, normals or uv.

        Parameters
        ----------
        origins, directions : ndarray of shape (N, 3)
            Ray origins (metres) and unit directions, world frame.

        Returns
        -------
        ndarray of shape (N,), float32
            Distance to the first static hit in metres; ``inf`` on a miss.
        """
        o, d = check_rays(origins, directions, check_unit=False)
        if len(o) == 0 or not self._static:
            return np.full(len(o), np.inf, dtype=np.float32)
        return self._cast_static_t(o, d, self._use_coherent(o, d))

    def cast(self, origins: npt.ArrayLike, directions: npt.ArrayLike, time: float = 0.0, *, check: bool = True,
             coherent: bool | None = None) -> Hits:
        """First hit of each ray; moving instances are placed at each ray's time.

        Parameters
        ----------
        origins : ndarray of shape (N, 3)
            Ray origins in metres, world frame; rays from one point may give
            ``np.broadcast_to(origin, (N, 3))`` (:func:`shared_origin`).
        directions : ndarray of shape (N, 3)
            Unit ray directions, world frame.  Checked (``| |d|^2 - 1 | <=
            1e-4``), never renormalised: t_hit is in units of the direction.
        time : float or ndarray of shape (N,), float64
            Time in seconds of every ray (float) or of each ray (array).
            Static instances ignore it.
        check : bool, keyword-only
            Check that directions are unit and origins finite (about 1 ms per
            100k rays).  Sensor models whose rays are unit by construction pass
            False; shapes are checked regardless.
        coherent : bool or None, keyword-only
            Whether the rays are in scan-line order, when the caller knows
            (a LiDAR does); None leaves it to the engine's ``coherent`` setting.

        Returns
        -------
        Hits

        Raises
        ------
        RayInputError
            Malformed rays or times, or a motion returning bad poses.
        """
        o, d = check_rays(origins, directions, check_unit=check)
        n = len(o)
        times = ray_times(time, n)
        if n == 0:
            return Hits.misses(0)
        coherent = self._use_coherent(o, d) if coherent is None else bool(coherent)
        # Poses once per distinct time, shared by every moving instance: a
        # LiDAR fires many lasers at once, so there are far fewer distinct
        # times than rays, and motion() may be costly.
        unique, inverse = _distinct_times(times, n) if self._moving else (times, None)
        res = self._cast_scene(o, d, unique, inverse, coherent)
        return Hits(t_hit=res.t, object_id=res.object_id, primitive_id=res.prim, normal=res.normal, uv=res.uv)

    def _cast_scene(self, o, d, unique, inverse, coherent) -> _StaticResult:
        """Nearest hit over the static structure and every moving instance.

        Engines may override this with a fused implementation (Mitsuba does);
        this one casts the static structure, then for each moving instance
        culls, transforms and compacts the rays in numpy and calls
        :meth:`_cast_moving` on the few rays that can reach the object.

        Parameters
        ----------
        o, d : ndarray of shape (N, 3), float32
            Checked rays.
        unique : ndarray of shape (U,), float64
            Distinct ray times (U == 1: one time for all rays).
        inverse : ndarray of shape (N,), int, or None
            Index of each ray's time in ``unique``; None when U is 1 or N.
        coherent : bool
            Whether the rays are in scan-line order.
        """
        if self._static:
            res = self._cast_static(o, d, coherent)
        else:
            miss = Hits.misses(len(o))
            res = _StaticResult(miss.t_hit, miss.object_id, miss.primitive_id, miss.uv, miss.normal)
        for k, inst in enumerate(self._moving):
            self._merge_moving(k, inst, o, d, unique, inverse, res.t, res.object_id, res.prim, res.uv, res.normal)
        return res

    # -- moving instances ----------------------------------------------------

    @staticmethod
    def _padded_box(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = vertices.min(axis=0).astype(np.float64), vertices.max(axis=0).astype(np.float64)
        pad = _BOX_PAD_REL * float(np.linalg.norm(hi - lo)) + _BOX_PAD_ABS_M
        return lo - pad, hi + pad

    @staticmethod
    def _bounding_sphere(vertices: np.ndarray) -> tuple[np.ndarray, float]:
        lo, hi = vertices.min(axis=0).astype(np.float64), vertices.max(axis=0).astype(np.float64)
        centre = (lo + hi) / 2
        radius = float(np.sqrt(((vertices - centre) ** 2).sum(axis=1).max()))
        return centre, radius * (1 + _BOX_PAD_REL) + _BOX_PAD_ABS_M

    def _merge_moving(self, k, inst, o, d, unique, inverse, t, object_id, prim, uv, normal) -> None:
        """Cast against moving instance ``k`` and keep its hits where nearer (in place).

        ``unique`` holds the distinct ray times and ``inverse`` maps each ray
        to one of them; None when ``unique`` has one entry per ray, or a
        single entry for all rays.
        """
        poses = inst.poses(unique)
        # 1. Cull with the object's bounding sphere at each ray's time: only
        #    the sphere centre is needed per ray, not the whole transform.
        centre_l, radius = self._moving_spheres[k]
        # float32 halves the memory traffic of these full-N passes; the
        # |w|^2 - b^2 cancellation is covered by padding r^2 with 1e-6 |w|^2
        # (float32 error of that difference is below ~4e-7 |w|^2).
        centre = (np.einsum("nij,j->ni", poses[:, :3, :3], centre_l) + poses[:, :3, 3]).astype(np.float32)
        if len(centre) == 1:
            w = centre[0] - o
        elif inverse is None:
            w = centre - o
        else:
            w = np.take(centre, inverse, axis=0) - o
        b = np.einsum("ij,ij->i", w, d)  # distance along the ray to the closest approach
        w_sq = np.einsum("ij,ij->i", w, w)
        r = np.float32(radius)
        candidate = np.flatnonzero((w_sq - b * b <= r * r + np.float32(1e-6) * w_sq) & (b >= -r) & (b - r <= t))
        if len(candidate) == 0:
            return
        # 2. Candidate rays into the object's frame; rigid, so t is unchanged.
        if len(poses) == 1:
            inv = invert_pose(poses[0])
        else:
            inv = invert_pose(poses[candidate if inverse is None else inverse[candidate]])
        o_obj = transform_points(inv, o[candidate])
        d_obj = transform_directions(inv, d[candidate])
        # 3. Slab test against the object's padded box (tighter than the
        #    sphere for long, thin objects).  fmin/fmax drop the NaN of
        #    0 * inf (ray parallel to a slab, origin on its plane): conservative.
        lo, hi = self._moving_boxes[k]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_d = 1.0 / d_obj
            t0 = (lo - o_obj) * inv_d
            t1 = (hi - o_obj) * inv_d
        near = np.fmin(t0, t1).max(axis=1)
        far = np.fmax(t0, t1).min(axis=1)
        keep = (near <= far) & (far >= 0.0) & (near <= t[candidate])
        candidate, o_obj, d_obj = candidate[keep], o_obj[keep], d_obj[keep]
        if inv.ndim == 3:
            inv = inv[keep]
        if len(candidate) == 0:
            return
        oc = o_obj.astype(np.float32)
        dc = d_obj.astype(np.float32)
        res = self._cast_moving(k, oc, dc, self._use_coherent(oc, dc))
        nearer = res.t < t[candidate]
        rows = candidate[nearer]
        if len(rows) == 0:
            return
        t[rows] = res.t[nearer]
        object_id[rows] = self._moving_ids[k]
        prim[rows] = res.prim[nearer]
        uv[rows] = res.uv[nearer]
        # Rigid pose: normals rotate like directions, n_world = R n_obj = R_inv^T n_obj,
        # and dot(n, d) is unchanged, so they stay oriented against the ray.
        n_obj = res.normal[nearer].astype(np.float64)
        if inv.ndim == 2:
            n_world = n_obj @ inv[:3, :3]
        else:
            n_world = np.einsum("nji,nj->ni", inv[nearer, :3, :3], n_obj)
        normal[rows] = n_world.astype(np.float32)


def _distinct_times(times: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Distinct ray times and each ray's index into them (None: one entry per ray).

    A scalar time stays one entry.  Sorted times (firing order) are split into
    runs in O(N); otherwise they are hashed (:func:`_factorize`).  Either way
    the result is dropped when most times turn out to be distinct.
    """
    if len(times) == 1:
        return times, None  # one time: it applies to every ray
    step = np.diff(times)
    if np.all(step >= 0):
        starts = np.flatnonzero(step) + 1
        if len(starts) + 1 > n // 2:
            return times, None
        inverse = np.zeros(n, dtype=np.intp)
        inverse[starts] = 1
        return times[np.r_[0, starts]], np.cumsum(inverse)
    unique, inverse = _factorize(times)
    if len(unique) > n // 2:
        return times, None
    return unique, inverse


def _factorize(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct values and each value's index into them.

    pyarrow's hash-based ``dictionary_encode`` is O(N) (1.3 ms for 256k
    times, against 5.7 ms for the sort inside ``np.unique``); pyarrow is a
    railcert dependency anyway, imported here only on first use.
    """
    try:
        import pyarrow as pa
    except ImportError:  # pragma: no cover - pyarrow is a declared dependency
        return np.unique(values, return_inverse=True)
    encoded = pa.array(values).dictionary_encode()
    return encoded.dictionary.to_numpy(zero_copy_only=False), encoded.indices.to_numpy(zero_copy_only=False)
