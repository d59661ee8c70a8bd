"""Triangle-mesh primitives, all vectorised, all with outward (counter-clockwise) winding.

A mesh is a pair ``(vertices, faces)``: ``vertices`` an ndarray of shape
(V, 3) float64 in metres, ``faces`` an ndarray of shape (F, 3) int32 of vertex
indices, wound counter-clockwise seen from outside (right-hand rule normal
points out of the solid, or up for open surfaces).  The tests check the
winding through the signed volume of closed meshes.

Nothing here loops over vertices; the few Python loops run over subdivision
levels or lattice corners.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from railcert.harness.frames import transform_points

__all__ = [
    "Mesh", "Part", "merge", "transform", "strip_faces", "extrude", "box", "box_uv", "hexahedron", "rings", "frustum",
    "capsule", "ellipsoid", "icosphere", "signed_volume", "recentre_on_footprint",
]

Mesh = tuple[np.ndarray, np.ndarray]


class Part(NamedTuple):
    """A named mesh a builder hands to :func:`railcert.harness.world.world.build_world`.

    ``kind`` decides the semantic class (one table in :mod:`railcert.harness.world.world`).
    """

    name: str
    kind: str
    vertices: np.ndarray
    faces: np.ndarray
    material: "object"  # railcert.harness.world.materials.Material

#: Faces of a hexahedron whose vertices are bottom 0-3 then top 4-7, each
#: quadruple counter-clockwise seen from above (-x-y, +x-y, +x+y, -x+y).
_HEX_FACES = np.array([
    [0, 2, 1], [0, 3, 2],  # bottom (-z)
    [4, 5, 6], [4, 6, 7],  # top (+z)
    [0, 1, 5], [0, 5, 4],  # -y
    [1, 2, 6], [1, 6, 5],  # +x
    [2, 3, 7], [2, 7, 6],  # +y
    [3, 0, 4], [3, 4, 7],  # -x
], dtype=np.int32)


def merge(meshes: Iterable[Mesh]) -> Mesh:
    """Concatenate meshes into one (face indices offset accordingly)."""
    meshes = list(meshes)
    if not meshes:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int32)
    counts = np.cumsum([0] + [len(v) for v, _ in meshes[:-1]])
    vertices = np.concatenate([v for v, _ in meshes]).astype(np.float64, copy=False)
    faces = np.concatenate([f + np.int32(offset) for (_, f), offset in zip(meshes, counts)]).astype(np.int32)
    return vertices, faces


def transform(mesh: Mesh, pose: npt.ArrayLike) -> Mesh:
    """Apply a rigid ``pose (4, 4)`` to a mesh."""
    vertices, faces = mesh
    return transform_points(pose, vertices), faces


def strip_faces(n_stations: int, n_columns: int, *, closed: bool = False) -> np.ndarray:
    """Faces of a grid of ``n_stations`` x ``n_columns`` vertices (vertex ``i * n_columns + j``).

    Each quad ``(i, j)-(i, j+1)-(i+1, j+1)-(i+1, j)`` becomes two triangles.
    With station index ``i`` along ``+x`` of a sweep and column index ``j``
    along a cross-section polyline, the normals point to the right of the
    polyline's direction seen from ``+x``: outward for a counter-clockwise
    closed profile, up for an open profile running from ``+y`` to ``-y``.
    ``closed=True`` also joins the last column to the first.

    Returns
    -------
    ndarray of shape (2 * (n_stations - 1) * n_quads_per_row, 3), int32
    """
    cols = np.arange(n_columns if closed else n_columns - 1)
    rows = np.arange(n_stations - 1)
    j0 = cols
    j1 = (cols + 1) % n_columns
    a = rows[:, None] * n_columns + j0[None, :]
    b = rows[:, None] * n_columns + j1[None, :]
    c = (rows[:, None] + 1) * n_columns + j1[None, :]
    d = (rows[:, None] + 1) * n_columns + j0[None, :]
    first = np.stack([a, b, c], axis=-1)
    second = np.stack([a, c, d], axis=-1)
    return np.stack([first, second], axis=2).reshape(-1, 3).astype(np.int32)


def extrude(frames: np.ndarray, profile_yz: np.ndarray, *, closed: bool) -> Mesh:
    """Sweep a cross-section along a sequence of frames.

    Parameters
    ----------
    frames : ndarray of shape (N, 4, 4)
        Poses of the cross-section plane; the profile lies in each frame's
        ``(y, z)`` plane.
    profile_yz : ndarray of shape (P, 2) or (N, P, 2)
        Cross-section vertices (the same for every station, or one per station).
    closed : bool
        Whether the profile is a closed polygon (counter-clockwise) or an open
        polyline (running from ``+y`` to ``-y`` for an upward surface).

    Returns
    -------
    Mesh
        ``N * P`` vertices, station-major.
    """
    frames = np.asarray(frames, dtype=np.float64)
    profile = np.asarray(profile_yz, dtype=np.float64)
    n = len(frames)
    if profile.ndim == 2:
        profile = np.broadcast_to(profile, (n,) + profile.shape)
    p = profile.shape[1]
    rotation = frames[:, :3, :3]
    # world = t + R[:, :, 1] * y + R[:, :, 2] * z, for every station and profile vertex.
    vertices = (frames[:, None, :3, 3]
                + rotation[:, None, :, 1] * profile[:, :, 0, None]
                + rotation[:, None, :, 2] * profile[:, :, 1, None])
    return vertices.reshape(n * p, 3), strip_faces(n, p, closed=closed)


def hexahedron(corners: np.ndarray) -> Mesh:
    """A closed hexahedron from 8 corners: bottom 0-3 then top 4-7, each CCW seen from above."""
    return np.asarray(corners, dtype=np.float64).reshape(8, 3), _HEX_FACES.copy()


def box(size_m: npt.ArrayLike, centre_m: npt.ArrayLike = (0.0, 0.0, 0.0)) -> Mesh:
    """An axis-aligned box of ``size_m = (x, y, z)`` centred at ``centre_m``."""
    half = 0.5 * np.asarray(size_m, dtype=np.float64)
    unit = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                     [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=np.float64)
    return hexahedron(unit * half + np.asarray(centre_m, dtype=np.float64))


#: Corners of each face of a box for :func:`box_uv`, as indices into the 8 corners of :func:`box`
#: (bottom 0-3, top 4-7), counter-clockwise seen from outside, starting at the corner that gets
#: ``(u, v) = (0, 0)``.  Every face shows the image unmirrored seen from outside: side faces start
#: at their bottom-left corner, so ``u`` runs to the right along the bottom edge and ``v`` up (+z);
#: the top face has ``u`` along +x and ``v`` along +y (seen from above), the bottom face ``u`` along
#: -x and ``v`` along +y (seen from below).
_BOX_FACE_CORNERS = np.array([
    [1, 0, 3, 2],  # bottom (-z), seen from below
    [4, 5, 6, 7],  # top (+z)
    [0, 1, 5, 4],  # -y
    [1, 2, 6, 5],  # +x
    [2, 3, 7, 6],  # +y
    [3, 0, 4, 7],  # -x
], dtype=np.int32)
_QUAD_UV = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def box_uv(size_m: npt.ArrayLike, centre_m: npt.ArrayLike = (0.0, 0.0, 0.0)
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`box` with per-face texture coordinates: 24 vertices (4 per face), 12 triangles.

    Each face maps the whole texture square ``[0, 1]^2`` (Blender's "reset"
    unwrap), the image unmirrored seen from outside: on the four sides ``u``
    runs along the bottom edge to the right (counter-clockwise around the box
    seen from above) and ``v`` up; on the top ``u`` runs along +x and ``v``
    along +y; on the bottom ``u`` along -x and ``v`` along +y.  The faces are the planar
    quads of :func:`box` with the same outward winding, so a ray hits the same
    surface point either way (only the triangle numbering differs).

    Returns
    -------
    vertices : ndarray of shape (24, 3), float64
    faces : ndarray of shape (12, 3), int32
    uv : ndarray of shape (24, 2), float64
    """
    corners, _ = box(size_m, centre_m)
    vertices = corners[_BOX_FACE_CORNERS.ravel()]
    quad = np.arange(0, 24, 4, dtype=np.int32)[:, None]
    faces = np.concatenate([quad + np.array([0, 1, 2]), quad + np.array([0, 2, 3])], axis=1).reshape(-1, 3)
    uv = np.tile(_QUAD_UV, (6, 1))
    return vertices, faces.astype(np.int32), uv


def _basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors ``u, v`` with ``u x v = axis`` (axis a unit vector)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, axis)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def rings(centres: npt.ArrayLike, radii: npt.ArrayLike, axis: npt.ArrayLike, *, n_around: int = 12,
          bottom: npt.ArrayLike | None = None, top: npt.ArrayLike | None = None,
          scale_uv: tuple[float, float] = (1.0, 1.0)) -> Mesh:
    """A closed surface of revolution from rings stacked along ``axis``.

    Parameters
    ----------
    centres : ndarray of shape (R, 3)
        Ring centres, ordered along ``axis``.
    radii : ndarray of shape (R,)
    axis : ndarray of shape (3,)
        Direction from the first ring to the last.
    n_around : int
        Vertices per ring.
    bottom, top : ndarray of shape (3,) or None
        Points closing the first and last ring with a fan (poles or flat-cap
        centres); None leaves that end open.
    scale_uv : (float, float)
        Elliptic cross-section: ring radii scaled by these along ``u`` and ``v``.

    Returns
    -------
    Mesh
    """
    centres = np.asarray(centres, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    u, v = _basis(axis)
    phi = np.linspace(0.0, 2.0 * np.pi, n_around, endpoint=False)
    offsets = (np.cos(phi)[:, None] * u * scale_uv[0] + np.sin(phi)[:, None] * v * scale_uv[1])  # (n, 3)
    vertices = (centres[:, None, :] + radii[:, None, None] * offsets[None]).reshape(-1, 3)
    n_rings = len(centres)
    faces = [strip_faces(n_rings, n_around, closed=True)]
    k = np.arange(n_around)
    extra = []
    if bottom is not None:
        pole = len(vertices) + len(extra)
        extra.append(np.asarray(bottom, dtype=np.float64))
        faces.append(np.column_stack([np.full(n_around, pole), (k + 1) % n_around, k]))
    if top is not None:
        pole = len(vertices) + len(extra)
        last = (n_rings - 1) * n_around
        extra.append(np.asarray(top, dtype=np.float64))
        faces.append(np.column_stack([np.full(n_around, pole), last + k, last + (k + 1) % n_around]))
    if extra:
        vertices = np.vstack([vertices, np.array(extra)])
    return vertices, np.concatenate(faces).astype(np.int32)


def frustum(p0: npt.ArrayLike, p1: npt.ArrayLike, r0: float, r1: float, *, n_around: int = 12, caps: bool = True
           ) -> Mesh:
    """A tapered cylinder from ``p0`` (radius ``r0``) to ``p1`` (radius ``r1``), optionally capped."""
    p0 = np.asarray(p0, dtype=np.float64)
    p1 = np.asarray(p1, dtype=np.float64)
    return rings(np.vstack([p0, p1]), [r0, r1], p1 - p0, n_around=n_around,
                 bottom=p0 if caps else None, top=p1 if caps else None)


def capsule(p0: npt.ArrayLike, p1: npt.ArrayLike, r0: float, r1: float, *, n_around: int = 12, n_cap: int = 3) -> Mesh:
    """A tapered capsule: a frustum from ``p0`` to ``p1`` with hemispherical ends of radii ``r0``, ``r1``."""
    p0 = np.asarray(p0, dtype=np.float64)
    p1 = np.asarray(p1, dtype=np.float64)
    axis = p1 - p0
    axis = axis / np.linalg.norm(axis)
    bottom_angles = np.linspace(-np.pi / 2, 0.0, n_cap + 1)[1:]     # excludes the pole
    top_angles = np.linspace(0.0, np.pi / 2, n_cap + 1)[:-1]
    centres = np.vstack([p0 + (r0 * np.sin(bottom_angles))[:, None] * axis,
                         p1 + (r1 * np.sin(top_angles))[:, None] * axis])
    radii = np.concatenate([r0 * np.cos(bottom_angles), r1 * np.cos(top_angles)])
    return rings(centres, radii, axis, n_around=n_around, bottom=p0 - r0 * axis, top=p1 + r1 * axis)


def ellipsoid(centre: npt.ArrayLike, semi_axes: npt.ArrayLike, *, rotation: npt.ArrayLike | None = None,
              n_around: int = 16, n_rings: int = 9) -> Mesh:
    """An ellipsoid with semi-axes ``(a, b, c)`` along the (rotated) x, y, z axes.

    The poles ``centre +/- c z`` are vertices, so the extent along z is exact.
    """
    semi = np.asarray(semi_axes, dtype=np.float64)
    polar = np.linspace(-np.pi / 2, np.pi / 2, n_rings + 2)[1:-1]
    centres = np.column_stack([np.zeros(n_rings), np.zeros(n_rings), np.sin(polar)])
    vertices, faces = rings(centres, np.cos(polar), np.array([0.0, 0.0, 1.0]), n_around=n_around,
                            bottom=np.array([0.0, 0.0, -1.0]), top=np.array([0.0, 0.0, 1.0]))
    vertices = vertices * semi
    if rotation is not None:
        vertices = vertices @ np.asarray(rotation, dtype=np.float64).T
    return vertices + np.asarray(centre, dtype=np.float64), faces


def icosphere(subdivisions: int = 2) -> Mesh:
    """A unit icosphere (20 * 4**subdivisions faces), outward winding."""
    t = (1.0 + 5.0 ** 0.5) / 2.0
    vertices = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
                         [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=np.float64)
    vertices /= np.linalg.norm(vertices, axis=1, keepdims=True)
    faces = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                      [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                      [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int64)
    for _ in range(subdivisions):
        edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        edges.sort(axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        midpoints = vertices[unique[:, 0]] + vertices[unique[:, 1]]
        midpoints /= np.linalg.norm(midpoints, axis=1, keepdims=True)
        mid = inverse.reshape(3, -1).T + len(vertices)  # (F, 3): midpoints of edges 01, 12, 20
        a, b, c = faces.T
        m01, m12, m20 = mid.T
        faces = np.concatenate([np.column_stack([a, m01, m20]), np.column_stack([b, m12, m01]),
                                np.column_stack([c, m20, m12]), np.column_stack([m01, m12, m20])])
        vertices = np.vstack([vertices, midpoints])
    return vertices, faces.astype(np.int32)


def signed_volume(mesh: Mesh) -> float:
    """Signed volume of a closed mesh (positive for outward winding), divergence theorem."""
    vertices, faces = mesh
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def recentre_on_footprint(mesh: Mesh) -> Mesh:
    """Shift a mesh so that its footprint (xy bounding box) is centred on the origin and its base is at z = 0."""
    vertices, faces = mesh
    lo = vertices.min(axis=0)
    hi = vertices.max(axis=0)
    shift = np.array([-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2]])
    return vertices + shift, faces
