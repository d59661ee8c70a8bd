"""Albedo textures of the camera renderer in Dr.Jit: exact ports of the world's procedural textures, and image textures."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from railcert.harness import catalog
from railcert.harness.scene import Scene
from railcert.sensors.range.streams import float64_of_uint53_dr, int64_of_integral_float64_dr

from .frame import RenderError
from .mitsuba_scene import CameraScene, camera_scene
from .shading import TEX_KINDS, ShadingTables, shading_tables

__all__ = ["AlbedoTextures", "albedo_texture_factor"]

_IMAGE = TEX_KINDS[catalog.IMAGE_TEXTURE_KIND]


class AlbedoTextures:
    """Albedo textures in Dr.Jit: exact ports of the procedural textures of
    :mod:`railcert.harness.world.materials` (same integer hash, same float64 arithmetic) and bilinear image textures."""

    def __init__(self, cs: CameraScene, mats: ShadingTables) -> None:
        dr, m = cs.dr, cs.m
        self.cs, self.dr, self.m = cs, dr, m
        self.tex_kind = m.Int32(mats.tex_kind)
        self.tex_kinds_present = sorted(set(int(v) for v in mats.tex_kind if v))
        self.tex_scale = m.Float64(mats.tex_scale)
        self.tex_amp = m.Float(mats.tex_amplitude.astype(np.float32))
        self.tex_salt = m.UInt64(mats.tex_salt.ravel())
        self.images = mats.images
        if _IMAGE in self.tex_kinds_present:
            self._build_image_tables()

    def _hash01(self, cx, cy, cz, salted):
        """Exact port of railcert.harness.world.materials._hash01 for one cell (Int64 cells, UInt64 salted seed)."""
        dr, m = self.dr, self.m
        u = lambda c: dr.reinterpret_array(m.UInt64, c)  # noqa: E731
        h = u(cx) * m.UInt64(0x8DA6B343) + u(cy) * m.UInt64(0xD8163841) + u(cz) * m.UInt64(0xCB1AB31F)
        h = h ^ salted
        h = (h ^ (h >> 30)) * m.UInt64(0xBF58476D1CE4E5B9)
        h = (h ^ (h >> 27)) * m.UInt64(0x94D049BB133111EB)
        h = h ^ (h >> 31)
        return float64_of_uint53_dr(m, h >> 11) * (1.0 / float(1 << 53))

    def _procedural(self, kind: int, p, oid):
        """Modulation n in [-1, 1] of texture ``kind`` at Float64 points ``p`` (3-tuple) for objects ``oid``.

        The cells' float64 -> int64 conversions and the hash's uint64 -> float64 go through int32
        conversions (``streams.int64_of_integral_float64_dr``, ``float64_of_uint53_dr``: the same values; the
        portable AVX2 target has no instruction for either): a cell is a floor of a world coordinate over the
        texture's scale, far below 2**63.
        """
        dr, m = self.dr, self.m

        def cell_index(c):
            return int64_of_integral_float64_dr(dr, m, c)

        scale = dr.gather(m.Float64, self.tex_scale, oid)
        q = [c / scale for c in p]
        salts = [dr.gather(m.UInt64, self.tex_salt, m.UInt32(oid) * 4 + s) for s in range(4)]
        base = [dr.floor(c) for c in q]
        if kind == 1:
            cells = [cell_index(b) for b in base]
            return m.Float(2.0 * self._hash01(*cells, salts[0]) - 1.0)
        if kind == 2:
            total = dr.zeros(m.Float64, dr.width(q[0]))
            norm = 0.0
            for octave in range(3):
                f = 2.0 ** octave
                qo = [c * f for c in q]
                bo = [dr.floor(c) for c in qo]
                fr = [c - b for c, b in zip(qo, bo)]
                w = [c * c * (3.0 - 2.0 * c) for c in fr]
                value = dr.zeros(m.Float64, dr.width(q[0]))
                for corner in range(8):
                    bits = [(corner >> 0) & 1, (corner >> 1) & 1, (corner >> 2) & 1]
                    weight = 1.0
                    for axis in range(3):
                        weight = weight * (w[axis] if bits[axis] else 1.0 - w[axis])
                    cells = [cell_index(bo[axis] + bits[axis]) for axis in range(3)]
                    value = value + weight * self._hash01(*cells, salts[octave])
                total = total + (0.5 ** octave) * value
                norm += 0.5 ** octave
            return m.Float(2.0 * total / norm - 1.0)
        best = dr.full(m.Float64, dr.inf, dr.width(q[0]))
        for dx in (-1.0, 0.0, 1.0):
            for dy in (-1.0, 0.0, 1.0):
                for dz in (-1.0, 0.0, 1.0):
                    cell = [base[0] + dx, base[1] + dy, base[2] + dz]
                    ci = [cell_index(c) for c in cell]
                    fx = cell[0] + self._hash01(*ci, salts[1])
                    fy = cell[1] + self._hash01(*ci, salts[2])
                    fz = cell[2] + self._hash01(*ci, salts[3])
                    dist = dr.sqrt(dr.square(q[0] - fx) + dr.square(q[1] - fy) + dr.square(q[2] - fz))
                    best = dr.minimum(best, dist)
        return m.Float(1.0 - 2.0 * dr.clip(best, 0.0, 1.0))

    def _build_image_tables(self):
        m = self.m
        offsets, widths, heights, su, sv, chunks = [], [], [], [], [], []
        total = 0
        for entry in self.images:
            if entry is None:
                offsets.append(0), widths.append(1), heights.append(1), su.append(1.0), sv.append(1.0)
                continue
            energy, a, b = entry
            offsets.append(total), widths.append(energy.shape[1]), heights.append(energy.shape[0])
            su.append(a), sv.append(b)
            chunks.append(energy.ravel())
            total += energy.size
        self.img_data = m.Float(np.concatenate(chunks) if chunks else np.zeros(1, np.float32))
        self.img_offset = m.UInt32(np.array(offsets, np.uint32))
        self.img_w = m.Int32(np.array(widths, np.int32))
        self.img_h = m.Int32(np.array(heights, np.int32))
        self.img_su = m.Float(np.array(su, np.float32))
        self.img_sv = m.Float(np.array(sv, np.float32))

    def _image_energy(self, oid, face, bary, moving_index):
        """Bilinear, wrapped sample of the object's image texture at the hit's texture coordinates."""
        dr, m = self.dr, self.m
        static_uv, moving_uv = self.cs.uv_tables()
        uvs = [dr.gather(m.Float, static_uv, face * 6 + j) for j in range(6)]
        for j, table in enumerate(moving_uv):
            here = moving_index == j
            for c in range(6):
                uvs[c] = dr.select(here, dr.gather(m.Float, table, face * 6 + c, here), uvs[c])
        b1, b2 = bary.x, bary.y
        b0 = 1.0 - b1 - b2
        tu = (b0 * uvs[0] + b1 * uvs[2] + b2 * uvs[4]) * dr.gather(m.Float, self.img_su, oid)
        tv = (b0 * uvs[1] + b1 * uvs[3] + b2 * uvs[5]) * dr.gather(m.Float, self.img_sv, oid)
        w = dr.gather(m.Int32, self.img_w, oid)
        h = dr.gather(m.Int32, self.img_h, oid)
        off = dr.gather(m.UInt32, self.img_offset, oid)
        x = tu * m.Float(w) - 0.5
        y = (1.0 - tv) * m.Float(h) - 0.5
        x0, y0 = dr.floor(x), dr.floor(y)
        fx, fy = x - x0, y - y0

        def wrap(i, n):
            r = i % n
            return dr.select(r < 0, r + n, r)

        xi0, yi0 = wrap(m.Int32(x0), w), wrap(m.Int32(y0), h)
        xi1, yi1 = wrap(xi0 + 1, w), wrap(yi0 + 1, h)

        def tex(xi, yi):
            return dr.gather(m.Float, self.img_data, off + m.UInt32(yi * w + xi))

        return ((1 - fx) * (1 - fy) * tex(xi0, yi0) + fx * (1 - fy) * tex(xi1, yi0)
                + (1 - fx) * fy * tex(xi0, yi1) + fx * fy * tex(xi1, yi1))

    def factor(self, p: Any, oid: Any, hit: Any, face: Any, bary: Any, moving_index: Any) -> Any:
        """Per-lane multiplier ``(1 + a n)`` (procedural) or ``e(uv)`` (image) of the albedo; 1 without texture.

        Dr.Jit arrays per lane: hit points ``p`` (Point3f, m), object ids, hit mask, face index, barycentric
        coordinates and the moving-object index (-1: static); returns a Float.
        """
        dr, m = self.dr, self.m
        n_lanes = dr.width(oid)
        factor = dr.full(m.Float, 1.0, n_lanes)
        if not self.tex_kinds_present:
            return factor
        kind = dr.select(hit, dr.gather(m.Int32, self.tex_kind, oid, hit), 0)
        dr.eval(kind, p, oid, face, bary, moving_index)
        for k in self.tex_kinds_present:
            idx = dr.compress(kind == k)
            if dr.width(idx) == 0:
                continue
            o = dr.gather(m.Int32, oid, idx)
            if k == _IMAGE:
                val = self._image_energy(o, dr.gather(m.UInt32, face, idx), dr.gather(m.Point2f, bary, idx),
                                         dr.gather(m.Int32, moving_index, idx))
            else:
                pts = [m.Float64(dr.gather(m.Float, c, idx)) for c in (p.x, p.y, p.z)]
                val = 1.0 + dr.gather(m.Float, self.tex_amp, o) * self._procedural(k, pts, o)
            dr.scatter(factor, val, idx)
        return factor


def albedo_texture_factor(world: Scene, object_ids: ArrayLike, points_m: ArrayLike, *,
                          scene: CameraScene | None = None) -> np.ndarray:
    """The renderer's albedo multiplier ``1 + a n(p / scale)`` of procedural textures at world points.

    The same Dr.Jit code the renderer runs on every sample; exposed to check it
    against :meth:`railcert.harness.world.materials.Material.reflectivity_at` (which
    gives ``clip(rho (1 + a n), 0, 1)`` for the 905 nm reflectivity ``rho``).

    Parameters
    ----------
    world : Scene
    object_ids : array_like of shape (N,), int
        Objects whose materials apply (ids of ``world``).
    points_m : array_like of shape (N, 3)
        World points (taken in float32, as hit points are).
    scene : CameraScene or None, keyword-only

    Returns
    -------
    ndarray of shape (N,), float32
        1 for objects without a texture.

    Raises
    ------
    RenderError
        An object has an image texture (it needs texture coordinates, not points).
    """
    cs = camera_scene(world) if scene is None else scene
    ids = np.asarray(object_ids, dtype=np.int32).ravel()
    pts = np.asarray(points_m, dtype=np.float32).reshape(-1, 3)
    if len(ids) != len(pts):
        raise RenderError(f"object_ids ({len(ids)}) and points_m ({len(pts)}) must have the same length")
    mats = shading_tables(world, modality="grey", wet=False, textures=True)
    if np.any(mats.tex_kind[ids] == _IMAGE):
        raise RenderError("image textures are sampled at texture coordinates, not at world points")
    tex = AlbedoTextures(cs, mats)
    m, dr = cs.m, cs.dr
    p = m.Point3f(*(m.Float(np.ascontiguousarray(pts[:, j])) for j in range(3)))
    oid = m.Int32(ids)
    n = len(ids)
    out = tex.factor(p, oid, dr.full(m.Bool, True, n), dr.zeros(m.UInt32, n), dr.zeros(m.Point2f, n),
                     dr.full(m.Int32, -1, n))
    return out.numpy().astype(np.float32)

