"""Surface optics shared by the range sensors: mirrors (thesis §6.3.5) and textured reflectivity (§6.3.6).

One mechanism for every ray-cast sensor (rotating LiDAR, ToF camera ...):

* :func:`trace_with_mirrors` -- cast rays through an engine and follow the
  ones that hit a *totally reflecting* object (``Material.mirror``): the ray
  is reflected about the hit normal and cast again, up to ``max_bounces``
  times.  The sensor measures the **total path length** but, not knowing about
  the mirror, places the point along its *original* beam at that distance: a
  ghost object appears behind the mirror (thesis Figure 58).
* :func:`reflectivity_at_hits` -- per-hit reflectivity: constant materials by
  a per-object lookup table, procedurally textured ones (``Material.texture``,
  noise / clouds / voronoi) by :meth:`railcert.harness.world.materials.Material.reflectivity_at`
  at the world hit points, so one far, dark object can be partly visible
  (thesis Figure 50), and image-textured ones by
  :meth:`~railcert.harness.world.materials.Material.reflectivity_at_uv` at the hit's
  texture coordinates, interpolated from the mesh's per-vertex ``uv`` with the
  hit's barycentric coordinates (:func:`interpolate_uv`; ``Hits.uv`` of both
  engines is ``(b1, b2)`` with ``p = (1 - b1 - b2) v0 + b1 v1 + b2 v2``, see
  :class:`railcert.sensors.engines.base.Hits`).

Both work on whole arrays; the only Python loops are over bounces and over
textured *objects*, never over rays.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from railcert.sensors.engines.base import Hits

__all__ = [
    "MIRROR_EPSILON_M",
    "MirrorTrace",
    "trace_with_mirrors",
    "has_texture",
    "has_image_texture",
    "interpolate_uv",
    "reflectivity_at_hits",
]

#: Offset (m) of a reflected ray's origin from the mirror, along the mirror normal
#: (towards the side the ray came from, where it leaves), so the new cast cannot hit the
#: mirror itself again at t ~ 0 through float32 round-off.  The engines compute in
#: float32; the offset grows with the hit point's distance from the world origin,
#: ``max(MIRROR_EPSILON_M, 16 * eps_float32 * |p|_inf)`` (1e-4 m below ~50 m, 19 mm at
#: 10 km).  The measured path of a bounced ray starts at the offset point, so it is
#: short by at most that offset per bounce.
MIRROR_EPSILON_M = 1e-4
_EPS_REL = 16.0 * float(np.finfo(np.float32).eps)


@dataclass(frozen=True)
class MirrorTrace:
    """Result of :func:`trace_with_mirrors`; unpacks as ``hits, path_length_m, first_mirror_id, bounces``.

    Attributes
    ----------
    hits : Hits
        Hit of each ray's *final* segment (the first non-mirror surface, or a
        miss): ``t_hit`` along that segment, ``object_id``, ``normal`` (facing
        the final segment), ``primitive_id``, ``uv``.
    path_length_m : ndarray of shape (N,), float64
        Total distance travelled, all segments summed; ``inf`` for a miss
        (also a miss after a mirror, or a ray still on a mirror after
        ``max_bounces``).  Equals ``engine.cast(...).t_hit`` for rays that hit
        no mirror.
    first_mirror_id : ndarray of shape (N,), int32
        Object id of the first mirror on the path, ``-1`` for none.
    bounces : ndarray of shape (N,), int32
        Reflections performed (0 for rays that hit no mirror).
    final_origins, final_directions : ndarray of shape (N, 3), float32
        Origin and unit direction of each ray's final segment (the input rays
        where ``bounces == 0``).
    """

    hits: Hits
    path_length_m: np.ndarray
    first_mirror_id: np.ndarray
    bounces: np.ndarray
    final_origins: np.ndarray
    final_directions: np.ndarray

    def __iter__(self) -> Iterator:
        return iter((self.hits, self.path_length_m, self.first_mirror_id, self.bounces))

    def hit_points(self) -> np.ndarray:
        """World point of each final hit, ``final_origin + t_hit final_direction``, (N, 3) float64; NaN on a miss."""
        return self.hits.points(self.final_origins, self.final_directions)


def _mirror_lookup(mirror_by_object) -> np.ndarray:
    mirrors = np.asarray(mirror_by_object)
    if mirrors.ndim != 1 or mirrors.dtype != np.bool_:
        raise ValueError(f"mirror_by_object must be a bool array of shape (K,), got {mirrors.dtype} {mirrors.shape}")
    return mirrors


def _is_mirror(object_id: np.ndarray, mirrors: np.ndarray) -> np.ndarray:
    """Whether each hit is on a mirror (misses and ids beyond the table are not)."""
    ok = (object_id >= 0) & (object_id < len(mirrors))
    out = np.zeros(len(object_id), dtype=bool)
    out[ok] = mirrors[object_id[ok]]
    return out


def trace_with_mirrors(engine: Any, origins: npt.ArrayLike, directions: npt.ArrayLike, times: npt.ArrayLike, *,
                       mirror_by_object: npt.ArrayLike, max_bounces: int = 3, coherent: bool = False) -> MirrorTrace:
    """Cast rays, reflecting those that hit a mirror, up to ``max_bounces`` reflections (thesis §6.3.5).

    Parameters
    ----------
    engine : railcert.sensors.engines.Engine
    origins, directions : array_like of shape (N, 3)
        World rays; ``directions`` unit (the engine's check is skipped).
    times : float or array_like of shape (N,)
        Ray times; a reflected ray keeps its ray's time (light's flight time
        is negligible against the scene's motion).
    mirror_by_object : array_like of shape (K,), bool
        Whether each object id is a total reflector (``Material.mirror``).
        Ids beyond K are not mirrors.
    max_bounces : int
        Reflections allowed; a ray still on a mirror after that many is a miss
        (it never returns to the sensor within the model).  0 makes every
        mirror hit a miss.
    coherent : bool
        Passed to the *first* cast (True for scan-ordered sensor rays); the
        reflected casts are always ``coherent=False``.

    Returns
    -------
    MirrorTrace
        ``hits, path_length_m, first_mirror_id, bounces = trace``.

    Notes
    -----
    At a mirror hit ``p = o + t d`` with normal ``n`` (unit, facing the ray)
    the new ray is ``d' = d - 2 (d . n) n`` (renormalised in float64) from
    ``p + eps n`` (see :data:`MIRROR_EPSILON_M`).  Only the rays still on a
    mirror are cast again, as one vectorised cast per bounce.
    """
    mirrors = _mirror_lookup(mirror_by_object)
    if isinstance(max_bounces, bool) or not isinstance(max_bounces, (int, np.integer)) or max_bounces < 0:
        raise ValueError(f"max_bounces must be an int >= 0, got {max_bounces!r}")
    origins = np.ascontiguousarray(origins, dtype=np.float32)
    directions = np.ascontiguousarray(directions, dtype=np.float32)
    n = len(origins)
    times = np.broadcast_to(np.asarray(times, dtype=np.float64), (n,))

    first = engine.cast(origins, directions, times, check=False, coherent=coherent)
    t_hit = first.t_hit.copy()
    object_id = first.object_id.copy()
    primitive_id = first.primitive_id.copy()
    normal = first.normal.copy()
    uv = first.uv.copy()
    path = t_hit.astype(np.float64)
    first_mirror = np.full(n, -1, dtype=np.int32)
    bounces = np.zeros(n, dtype=np.int32)
    seg_o = origins.copy()
    seg_d = directions.copy()

    active = np.flatnonzero(_is_mirror(object_id, mirrors))
    first_mirror[active] = object_id[active]
    for _ in range(int(max_bounces)):
        if len(active) == 0:
            break
        d = seg_d[active].astype(np.float64)
        nrm = normal[active].astype(np.float64)
        p = seg_o[active].astype(np.float64) + t_hit[active].astype(np.float64)[:, None] * d
        d_new = d - 2.0 * np.einsum("ij,ij->i", d, nrm)[:, None] * nrm
        d_new /= np.linalg.norm(d_new, axis=1)[:, None]
        eps = np.maximum(MIRROR_EPSILON_M, _EPS_REL * np.abs(p).max(axis=1))
        o_new = p + eps[:, None] * nrm
        seg_o[active] = o_new
        seg_d[active] = d_new
        h = engine.cast(seg_o[active], seg_d[active], times[active], check=False, coherent=False)
        t_hit[active] = h.t_hit
        object_id[active] = h.object_id
        primitive_id[active] = h.primitive_id
        normal[active] = h.normal
        uv[active] = h.uv
        path[active] += h.t_hit  # inf on a miss
        bounces[active] += 1
        active = active[_is_mirror(h.object_id, mirrors)]
    if len(active):  # still on a mirror after max_bounces: no return
        t_hit[active] = np.inf
        object_id[active] = -1
        primitive_id[active] = -1
        normal[active] = 0.0
        uv[active] = 0.0
        path[active] = np.inf
    hits = Hits(t_hit=t_hit, object_id=object_id, primitive_id=primitive_id, normal=normal, uv=uv)
    return MirrorTrace(hits, path, first_mirror, bounces, seg_o, seg_d)


def has_texture(materials: Sequence[Any]) -> bool:
    """Whether any of ``materials`` (sequence of Material or None) has a texture."""
    return materials is not None and any(getattr(m, "texture", None) is not None for m in materials)


def has_image_texture(materials: Sequence[Any]) -> bool:
    """Whether any of ``materials`` has an image texture (it needs texture coordinates and hit barycentrics)."""
    return materials is not None and any(getattr(m, "has_image_texture", False) for m in materials)


def interpolate_uv(faces: np.ndarray, uv: npt.ArrayLike, primitive_ids: npt.ArrayLike | None,
                   barycentric_uv: npt.ArrayLike | None) -> np.ndarray:
    """Texture coordinates at hits on one mesh, from its per-vertex ``uv`` and the hits' barycentrics.

    Parameters
    ----------
    faces : array_like of shape (F, 3), int
    uv : array_like of shape (V, 2)
        Per-vertex texture coordinates.
    primitive_ids : array_like of shape (M,), int
        Hit triangles, in ``[0, F)``.
    barycentric_uv : array_like of shape (M, 2)
        ``Hits.uv``: ``(b1, b2)`` of each hit, ``p = (1 - b1 - b2) v0 + b1 v1 + b2 v2``.

    Returns
    -------
    ndarray of shape (M, 2), float64
        ``(1 - b1 - b2) uv[f0] + b1 uv[f1] + b2 uv[f2]``.
    """
    faces = np.asarray(faces)
    uv = np.asarray(uv, dtype=np.float64)
    prim = np.asarray(primitive_ids)
    if len(prim) and (prim.min() < 0 or prim.max() >= len(faces)):
        raise ValueError(f"primitive ids must lie in [0, {len(faces) - 1}], got [{prim.min()}, {prim.max()}]")
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv must have shape (V, 2), got {uv.shape}")
    tri = faces[prim]
    b = np.asarray(barycentric_uv, dtype=np.float64).reshape(-1, 2)
    b0 = 1.0 - b[:, 0] - b[:, 1]
    return b0[:, None] * uv[tri[:, 0]] + b[:, 0, None] * uv[tri[:, 1]] + b[:, 1, None] * uv[tri[:, 2]]


def reflectivity_at_hits(object_ids: npt.ArrayLike, points_world: npt.ArrayLike, materials: Sequence, *,
                         table: npt.ArrayLike | None = None, primitive_ids: npt.ArrayLike | None = None,
                         barycentric_uv: npt.ArrayLike | None = None, texcoords: Sequence[Any] | None = None
                        ) -> np.ndarray:
    """Reflectivity of each hit: lookup for constant materials, the texture for textured ones.

    Parameters
    ----------
    object_ids : array_like of shape (M,), int
        Hit object ids, all in ``[0, len(materials))`` (no misses).
    points_world : array_like of shape (M, 3)
        World hit points (procedural textures are functions of world position).
    materials : sequence of Material
        Indexed by object id (e.g. ``[obj.material for obj in world.objects]``).
    table : array_like of shape (K,), optional
        Reflectivity of the untextured objects (default
        ``[m.reflectivity for m in materials]``, e.g.
        ``World.reflectivity_by_object``); its dtype is kept.
    primitive_ids : array_like of shape (M,), int, optional
        Hit triangle of each hit (``Hits.primitive_id``); needed for image textures.
    barycentric_uv : array_like of shape (M, 2), optional
        ``Hits.uv`` of each hit; needed for image textures.
    texcoords : sequence, optional
        Per object id ``(faces (F, 3), uv (V, 2))`` or None
        (``World.texcoords_by_object``); needed for image-textured objects.

    Returns
    -------
    ndarray of shape (M,)
        ``table[object_ids]``, with the hits on each procedurally textured
        object replaced by ``materials[id].reflectivity_at(points)`` and those on
        each image-textured object by ``materials[id].reflectivity_at_uv(uv)``
        (:func:`interpolate_uv`); one vectorised call per textured object
        present among the hits.

    Raises
    ------
    ValueError
        Ids outside the table, or an image-textured object hit without
        ``primitive_ids``, ``barycentric_uv`` or its ``texcoords``.
    """
    ids = np.asarray(object_ids)
    if table is None:
        table = np.array([m.reflectivity for m in materials], dtype=np.float64)
    table = np.asarray(table)
    if len(table) != len(materials):
        raise ValueError(f"table has {len(table)} entries, materials has {len(materials)}")
    if len(ids) and (ids.min() < 0 or ids.max() >= len(materials)):
        raise ValueError(f"object ids must lie in [0, {len(materials) - 1}], got [{ids.min()}, {ids.max()}]")
    out = np.take(table, ids)
    textured = [k for k, m in enumerate(materials) if m.texture is not None]
    if not textured or not len(ids):
        return out
    points = None
    for k in np.intersect1d(textured, ids):
        k = int(k)
        sel = np.flatnonzero(ids == k)
        mat = materials[k]
        if mat.has_image_texture:
            mesh = None if texcoords is None or k >= len(texcoords) else texcoords[k]
            if mesh is None or primitive_ids is None or barycentric_uv is None:
                missing = [name for name, v in (("texcoords", mesh), ("primitive_ids", primitive_ids),
                                                ("barycentric_uv", barycentric_uv)) if v is None]
                raise ValueError(f"object {k} (material {mat.name!r}) has an image texture; it needs "
                                 f"{', '.join(missing)} (per-vertex uv of its mesh and the hits' triangles and "
                                 "barycentrics)")
            faces, uv = mesh
            at = interpolate_uv(faces, uv, np.take(np.asarray(primitive_ids), sel),
                                np.take(np.asarray(barycentric_uv).reshape(-1, 2), sel, axis=0))
            out[sel] = mat.reflectivity_at_uv(at)
        else:
            if points is None:
                points = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
            out[sel] = mat.reflectivity_at(points[sel])
    return out
