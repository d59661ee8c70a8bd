"""Open3D ray engine (``open3d.t.geometry.RaycastingScene``, Embree underneath).

The fallback engine (docs/ARCHITECTURE.md, "Engines and scene sources"): about a quarter
of Mitsuba's speed on coherent rays (no coherent path), but it needs no
libLLVM.  ``open3d`` is imported only when an engine is made, because it
loads a TBB that breaks a later ``import bpy``.

``cast_rays`` returns ``t_hit``, ``geometry_ids``, ``primitive_ids``,
``primitive_uvs`` and ``primitive_normals``; geometry ids (the return values
of ``add_triangles``) are mapped to object ids through a table, misses carry
``INVALID_ID`` (2**32 - 1).  The normals are the unit face normals of the
triangle's winding, so they are oriented against the ray afterwards.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence

import numpy as np

from .base import EngineBackend, EngineError, MeshInstance, RayEngineBase, _StaticResult

__all__ = ["Open3DEngine", "open3d_status", "OPEN3D"]


def open3d_status() -> tuple[bool, str]:
    """Whether open3d can be imported, without importing it (see the module docstring)."""
    if importlib.util.find_spec("open3d") is None:
        return False, "open3d is not installed"
    return True, "open3d RaycastingScene (CPU)"


class Open3DEngine(RayEngineBase):
    """Ray engine on Open3D's ``RaycastingScene``.

    Parameters
    ----------
    meshes : sequence of MeshInstance
        Static instances go into one scene; each moving instance gets its own
        scene in its own frame.  The BVHs are built here (Open3D builds them
        lazily on the first query, so one warm-up ray forces it).
    nthreads : int
        Threads per cast; 0 lets Open3D use every core.
    coherent : bool or "auto"
        Accepted for interface symmetry with :class:`MitsubaEngine`; Open3D
        has no coherent path, so it changes nothing.
    """

    name = "open3d"

    def __init__(self, meshes: Sequence[MeshInstance], *, nthreads: int = 0, coherent: bool | str = "auto") -> None:
        super().__init__(meshes, coherent=coherent)
        ok, reason = open3d_status()
        if not ok:
            raise EngineError(f"the open3d engine is not usable: {reason}")
        if not isinstance(nthreads, (int, np.integer)) or nthreads < 0:
            raise EngineError(f"nthreads must be an int >= 0 (0 = all cores), got {nthreads!r}")
        import open3d as o3d

        self._o3d = o3d
        self._nthreads = int(nthreads)
        self._scene, gids = self._build(self._static)
        if int(o3d.t.geometry.RaycastingScene.INVALID_ID) != 2**32 - 1:
            raise EngineError("open3d RaycastingScene.INVALID_ID is not 2**32 - 1; this engine relies on it")
        # geometry id -> object id, plus a trailing -1 read by misses (id -1).
        self._object_id = np.full(max(gids, default=-1) + 2, -1, dtype=np.int32)
        self._object_id[gids] = self._static_ids
        self._moving_scenes, self._moving_object_id = [], []
        for inst in self._moving:
            scene, (gid,) = self._build([inst])
            table = np.full(gid + 2, -1, dtype=np.int32)
            table[gid] = inst.object_id
            self._moving_scenes.append(scene)
            self._moving_object_id.append(table)

    def _build(self, instances):
        o3d = self._o3d
        scene = o3d.t.geometry.RaycastingScene(nthreads=self._nthreads)
        gids = []
        for inst in instances:
            vertices = o3d.core.Tensor(np.ascontiguousarray(inst.vertices, dtype=np.float32))
            faces = o3d.core.Tensor(inst.faces.astype(np.uint32))
            gids.append(int(scene.add_triangles(vertices, faces)))
        # Force the BVH build now, so casts never pay for it.
        scene.cast_rays(o3d.core.Tensor(np.array([[0, 0, 0, 0, 0, 1]], dtype=np.float32)))
        return scene, gids

    def _rays(self, o: np.ndarray, d: np.ndarray):
        return self._o3d.core.Tensor.from_numpy(np.concatenate([o, d], axis=1))

    def _query(self, scene, o, d, id_table) -> _StaticResult:
        out = scene.cast_rays(self._rays(o, d), nthreads=self._nthreads)
        # Misses already read inf / INVALID_ID / zeros.  INVALID_ID (2**32 - 1)
        # viewed as int32 is -1, the contract's miss value, and np.take reads
        # the table's trailing -1 for it: no masking needed.  Copies: the
        # arrays are updated in place later.
        t = out["t_hit"].numpy().copy()
        prim = out["primitive_ids"].numpy().view(np.int32).copy()
        uv = out["primitive_uvs"].numpy().copy()
        normal = out["primitive_normals"].numpy().copy()
        object_id = np.take(id_table, out["geometry_ids"].numpy().view(np.int32))
        # Open3D's normals follow the triangle's winding: turn them against the ray.
        flip = np.einsum("ij,ij->i", normal, d) > 0
        np.negative(normal, out=normal, where=flip[:, None])
        return _StaticResult(t=t, object_id=object_id, prim=prim, uv=uv, normal=normal)

    def _cast_static(self, o, d, coherent) -> _StaticResult:
        return self._query(self._scene, o, d, self._object_id)

    def _cast_moving(self, k, o, d, coherent) -> _StaticResult:
        return self._query(self._moving_scenes[k], o, d, self._moving_object_id[k])

    def _cast_static_t(self, o, d, coherent) -> np.ndarray:
        return self._scene.cast_rays(self._rays(o, d), nthreads=self._nthreads)["t_hit"].numpy()


#: Open3D on the engine registry (``railcert.engines``): the fallback where Mitsuba is not usable.
OPEN3D = EngineBackend("open3d", ("coherent", "nthreads"), open3d_status, Open3DEngine)
