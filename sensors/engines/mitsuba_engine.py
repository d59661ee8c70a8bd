"""Mitsuba 3 ray engine (Embree through ``llvm_ad_rgb`` on CPU, OptiX through ``cuda_ad_rgb`` on GPU).

The default engine (docs/ARCHITECTURE.md, "Engines and scene sources"): with
``coherent=True`` and rays in scan-line order Mitsuba's LLVM variant drives
Embree's packet traversal and is the fastest caster railcert has on a CPU.

How it is used, and why:

* A scene's static instances are ONE :class:`mitsuba.Mesh`, their vertices
  and faces one after the other, loaded with ``load_dict(..., optimize=False)``
  (the mesh as built, no optimisation pass of Mitsuba's): a hit's ``prim_index`` is
  its face among all of them, mapped to the instance's object id and to its
  face within the instance through per-face tables.  One shape, not one per
  instance, because ``dr.freeze`` traverses every shape of a scene at each
  replay of a fused sensor kernel (25-35 us a shape: about 3 ms a frame on
  track_trees' 92); the hits are those of a mesh per instance, bit for bit
  (the same triangles in the same order: checked on random rays and on every
  range sensor's frames).
* Everything per ray happens in ONE Dr.Jit kernel with the trace: the
  face-to-object lookup, the face-normal gather from a table computed once
  in numpy, orienting it against the ray, masking misses (``prim_index`` and
  ``prim_uv`` hold garbage there) and interleaving the outputs so numpy gets
  C-contiguous (N, 3) arrays without a transpose.  The full ``cast`` then
  costs about what the bare trace does.  ``pi.compute_surface_interaction``
  would give normals too, but builds shading frames, partials and texture
  coordinates: 112 ms instead of ~4 ms for 256k rays.
* A campaign's static world (instances with a ``geometry_key``) is one
  scene per worker process, kept between cases; each case builds a scene of
  its own objects only (a few thousand triangles: ~5 ms instead of ~170 ms
  for the whole world) and its rays are traced through both, the second up
  to the first's hit, while the case's own part is small
  (:data:`MAX_OWN_FRACTION`; issue 15: benchmarks/README.md).
* :meth:`MitsubaEngine.fused_trace` lends the static trace to sensor kernels
  that generate their rays and post-process the hits in the same Dr.Jit
  kernels (:mod:`railcert.sensors.lidar.velodyne_fast`, issue 15);
  ``fused=False`` withholds it, so those sensors take their general path.
* The LLVM variants need a working libLLVM: Dr.Jit is pointed at LLVM 19 via
  ``DRJIT_LIBLLVM_PATH`` (set here when unset and a libLLVM 19 is found);
  the system LLVM 15 crashes on meshes.
"""

from __future__ import annotations

import ctypes.util
import functools
import glob
import os
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from railcert.harness.frames import invert_pose
from railcert.harness.memo import BoundedMemo

from .base import (EngineBackend, EngineError, MeshInstance, RayEngineBase, _StaticResult,
                   face_normals, ray_times, shared_origin)

__all__ = ["MitsubaEngine", "FusedTrace", "find_libllvm", "configure_libllvm", "mitsuba_status", "MITSUBA_VARIANTS",
           "MITSUBA", "MAX_SHARED_SCENES", "MAX_OWN_FRACTION", "clear_shared_scenes", "trace_groups", "hits_groups",
           "trace_blocks"]

#: Variants this engine runs on, in order of preference (GPU first).
MITSUBA_VARIANTS: tuple[str, ...] = ("cuda_ad_rgb", "llvm_ad_rgb")

#: Where a libLLVM 19 is looked for when ``DRJIT_LIBLLVM_PATH`` is unset
#: (Debian/Ubuntu ``libllvm19`` first).  Older system LLVMs (15) crash
#: Dr.Jit on meshes, so they are deliberately not searched.
_LIBLLVM_GLOBS: tuple[str, ...] = (
    "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1",
    "/usr/lib/x86_64-linux-gnu/libLLVM.so.19*",
    "/usr/lib/x86_64-linux-gnu/libLLVM-19.so*",
    "/usr/lib/llvm-19/lib/libLLVM.so.19*",
    "/usr/lib/llvm-19/lib/libLLVM-19.so*",
    "/usr/lib64/libLLVM.so.19*",
    "/usr/lib64/libLLVM-19.so*",
    "/usr/local/lib/libLLVM.so.19*",
)


def find_libllvm() -> str | None:
    """Path of a libLLVM 19 shared library, or None (see ``_LIBLLVM_GLOBS``)."""
    for pattern in _LIBLLVM_GLOBS:
        for path in sorted(glob.glob(pattern)):
            if os.path.isfile(path):
                return path
    return None


def configure_libllvm() -> str | None:
    """Make sure Dr.Jit will load a usable libLLVM; return its path or None.

    A ``DRJIT_LIBLLVM_PATH`` set by the user is respected as it is.  Otherwise
    it is set to :func:`find_libllvm`'s answer.  It must happen before Dr.Jit
    initialises its LLVM backend (on first use, not at import).
    """
    current = os.environ.get("DRJIT_LIBLLVM_PATH")
    if current:
        return current
    path = find_libllvm()
    if path is not None:
        os.environ["DRJIT_LIBLLVM_PATH"] = path
    return path


def _cuda_driver_present() -> bool:
    # Asking Dr.Jit for CUDA is safe, but checking for the driver library
    # first keeps machines without one from even trying to initialise CUDA.
    return ctypes.util.find_library("cuda") is not None


@functools.cache
def mitsuba_status() -> tuple[str | None, str]:
    """Which Mitsuba variant this machine can run, and why.

    Returns
    -------
    variant : str or None
        "cuda_ad_rgb" when a GPU is usable, else "llvm_ad_rgb" when a
        libLLVM 19 (or a user-set ``DRJIT_LIBLLVM_PATH``) is there, else None.
    reason : str
        One line saying what was found (why it is None, when it is).
    """
    llvm_path = configure_libllvm()
    try:
        import drjit as dr
        import mitsuba as mi
    except Exception as exc:  # ImportError, or a broken binary wheel
        return None, f"mitsuba cannot be imported ({type(exc).__name__}: {exc})"
    variants = set(mi.variants())
    try:
        if "cuda_ad_rgb" in variants and _cuda_driver_present() and dr.has_backend(dr.JitBackend.CUDA):
            return "cuda_ad_rgb", "mitsuba cuda_ad_rgb (GPU)"
    except Exception:  # a half-installed driver must not take the engine down
        pass
    if "llvm_ad_rgb" not in variants:
        return None, f"mitsuba has no llvm_ad_rgb variant (has {sorted(variants)})"
    if llvm_path is None:
        return None, (
            "mitsuba needs libLLVM 19 for its CPU variant: DRJIT_LIBLLVM_PATH is unset and no "
            "libLLVM.so.19* was found (apt install libllvm19)"
        )
    try:
        if not dr.has_backend(dr.JitBackend.LLVM):
            return None, f"Dr.Jit could not load its LLVM backend from DRJIT_LIBLLVM_PATH={llvm_path}"
    except Exception as exc:
        return None, f"Dr.Jit LLVM backend failed ({type(exc).__name__}: {exc}) with {llvm_path}"
    return "llvm_ad_rgb", f"mitsuba llvm_ad_rgb (CPU, {llvm_path})"


def _variant_usable(variant: str) -> tuple[bool, str]:
    """Whether an explicitly requested variant can run (when it is not the preferred one)."""
    import drjit as dr
    import mitsuba as mi

    if variant not in mi.variants():
        return False, f"this mitsuba build has no {variant} variant"
    if variant.startswith("cuda"):
        ok = _cuda_driver_present() and dr.has_backend(dr.JitBackend.CUDA)
        return ok, "" if ok else "no usable CUDA GPU"
    path = configure_libllvm()
    if path is None:
        return False, "DRJIT_LIBLLVM_PATH is unset and no libLLVM.so.19* was found (apt install libllvm19)"
    ok = dr.has_backend(dr.JitBackend.LLVM)
    return ok, "" if ok else f"Dr.Jit could not load its LLVM backend from {path}"


@dataclass(frozen=True, eq=False)
class FusedTrace:
    """The static trace, lent to a sensor kernel fused around it (:meth:`MitsubaEngine.fused_trace`).

    Attributes
    ----------
    dr : module
        ``drjit``.
    m : module
        The engine's Mitsuba variant module (``mitsuba.llvm_ad_rgb``): its array types.
    groups : tuple of _SceneGroup
        Without moving instances, the engine's static scenes and their tables, which a sensor kernel frozen
        with ``dr.freeze`` passes to ``trace_groups`` as inputs, so its replays trace this engine's scenes;
        empty with moving instances (``block_scenes`` holds them then).
    trace_groups : callable or None
        :func:`trace_groups` where ``groups`` is not empty: ``trace_groups(dr, m, groups, ray) -> (t,
        object_id)``, ``m.Float`` and ``m.Int32`` arrays of the rays' first hits (``inf`` / ``-1`` on a
        miss), traced coherently (rays in scan-line order) and mapped to object ids as
        :meth:`MitsubaEngine.cast` does; lazy (evaluated in the caller's kernel).
    hits_groups : callable or None
        :func:`hits_groups` where ``groups`` is not empty: ``hits`` without moving instances, pure in its
        arguments (``hits_groups(dr, m, groups, ray, active=None)``), for a kernel frozen with ``dr.freeze``.
    block_scenes : tuple
        With moving instances, ``(static groups, movers)``: the engine's static scenes (as ``groups``
        would hold them) and a :class:`_Mover` per moving instance, for a kernel that poses the moving
        instances once per block of rays (a scanning LiDAR's simulation blocks); empty without them.
    trace_blocks : callable or None
        :func:`trace_blocks` where ``block_scenes`` is not empty: ``trace_blocks(dr, m, block_scenes,
        tables, ray, pose_index) -> (t, object_id)``, each ray's hit with every moving instance posed by
        row ``pose_index`` of its table, bit for bit :meth:`MitsubaEngine.cast`'s hits at those rows' times
        (the same kernels: :meth:`MitsubaEngine._nearest_dr`), pure in its arguments (frozen with
        ``dr.freeze``: the poses change from frame to frame, the recording does not).
    block_tables : callable or None
        ``block_tables(times_s (T,)) -> tuple`` where ``block_scenes`` is not empty: per moving instance,
        its ``m.Float`` table of 15 floats per time (:meth:`MitsubaEngine._mover_table`), the ``tables``
        of :func:`trace_blocks`.
    hits : callable or None
        ``hits(ray: m.Ray3f, time_s: float, active=None) -> (t, object_id, normal)``: the rays' first hits
        with their normals, exactly :meth:`MitsubaEngine.cast`'s ``t_hit``, ``object_id`` and ``normal``
        for the same rays cast coherently at the one time ``time_s`` (moving instances placed at it), as
        Dr.Jit arrays (``m.Float``, ``m.Int32``, ``m.Vector3f``; lazy on a static scene): for a sensor that
        makes its rays in Dr.Jit (the depth map, :func:`railcert.sensors.depth.depthmap.render_depth_map`;
        the ToF camera and the Kinect).  ``active`` (``m.Bool``): only these lanes are traced, the others
        are misses (the Kinect's projector rays of its in-range pixels, without compacting them).
    """

    dr: Any
    m: Any
    groups: tuple = ()
    trace_groups: Callable[..., tuple[Any, Any]] | None = None
    hits: Callable[..., tuple[Any, Any, Any]] | None = None
    hits_groups: Callable[..., tuple[Any, Any, Any]] | None = None
    block_scenes: tuple = ()
    trace_blocks: Callable[..., tuple[Any, Any]] | None = None
    block_tables: Callable[[np.ndarray], tuple] | None = None


@dataclass(frozen=True, eq=False)
class _Mover:
    """One moving instance as a frozen kernel reads it: its own scene (its mesh in its own frame), its object id
    and its bounding sphere's radius (opaque Dr.Jit scalars: a replay with another engine's movers reads
    theirs).  ``radius_sq`` is the float32 of the radius squared in float64, as the culling compares it."""

    scene: Any
    object_id: Any
    radius: Any
    radius_sq: Any


@dataclass(frozen=True, eq=False)
class _SceneGroup:
    """One Mitsuba scene of static instances and the tables its traces gather from (Dr.Jit arrays).

    The instances are one Mitsuba mesh (:meth:`MitsubaEngine._group`), their faces one after the other, so a
    hit's ``prim_index`` is its face among all of them.  Per face (F,): ``face_object_id``, its instance's
    object id, and ``face_first``, its instance's first face; ``normals``: the flat (3F,) face normals;
    ``box_min`` and ``box_max``: the corners of a box holding every vertex
    (padded), which a later scene's trace culls rays with (:func:`_beyond`), as opaque ``Point3f`` (Dr.Jit
    variables, not a ``BoundingBox3f``: a frozen kernel takes them as inputs, where it would key a
    ``BoundingBox3f`` by its ``id`` and bake its values into the recording).
    """

    scene: Any
    face_object_id: Any
    face_first: Any
    normals: Any
    box_min: Any
    box_max: Any


#: Scenes of keyed static instances (:attr:`railcert.harness.scene.MeshInstance.geometry_key`) this process
#: keeps: a campaign's worker builds its static world's acceleration structure once (issue 15).
MAX_SHARED_SCENES = 2

#: The most triangles a case's own static instances may have, as a fraction of the keyed ones, for the keyed
#: scene to be kept: every ray through the own scene's box is traced twice.  Measured (issue 15,
#: benchmarks/README.md): a person beside the kept branch-line world (1.3 %) costs 1.03-1.09x per LiDAR
#: rotation (0.90-1.10x when the two engines' frames take turns: within the noise) and saves the world's
#: ~170 ms build per case; trees along it (5-11 %, in a box along the whole track) cost 1.08-1.09x per frame of
#: the Velodyne and the ToF camera, as much as the build saves over a case's ~100 frames.
MAX_OWN_FRACTION = 0.05
_SHARED_GROUPS = BoundedMemo(MAX_SHARED_SCENES)  # (variant, keys and ids) -> _SceneGroup


def clear_shared_scenes() -> None:
    """Forget the kept scenes of keyed instances (tests; a process done with a campaign)."""
    _SHARED_GROUPS.clear()


def _object_ids(dr: Any, m: Any, pi: Any, valid: Any, group: _SceneGroup) -> Any:
    """The object id of a static trace's hits in ``group`` (``-1`` on a miss): one gather per hit."""
    return dr.select(valid, dr.gather(m.Int32, group.face_object_id, pi.prim_index, valid), m.Int32(-1))


def _beyond(m: Any, ray: Any, t_now: Any, group: _SceneGroup) -> tuple[Any, Any]:
    """``ray`` searching only up to ``t_now`` (the nearest hit so far) for a later scene's trace, and the
    lanes to trace: those whose ray meets ``group``'s bounding box before ``t_now`` (the others never
    reach Embree; the box is padded and rounded outwards, so no hit is culled)."""
    traced = m.Ray3f(ray.o, ray.d)
    traced.maxt = t_now
    meets, box_near, box_far = m.BoundingBox3f(group.box_min, group.box_max).ray_intersect(traced)
    return traced, meets & (box_far >= 0) & (box_near <= t_now)


def trace_groups(dr: Any, m: Any, groups: tuple, ray: Any) -> tuple[Any, Any]:
    """The nearest hit of ``ray`` over static scene ``groups``: lazy ``(t, object id)`` (``inf`` / ``-1``: a miss).

    The fused sensor kernels' trace (:attr:`FusedTrace.trace_groups`, without moving instances), pure in its
    arguments: everything it reads is in ``groups`` or ``ray``, so under ``dr.freeze`` a replay with
    another engine's groups traces that engine's scenes.  Only t and the object id: the sensor kernel
    needs no normal, primitive or uv (not even traced).  The second group (the case's own instances,
    see :meth:`MitsubaEngine._static_hits`) is traced up to the first's hit and wins only where strictly
    nearer.
    """
    first = groups[0]
    pi = first.scene.ray_intersect_preliminary(ray, coherent=True)
    oid = _object_ids(dr, m, pi, pi.is_valid(), first)
    state = (pi.t, oid)
    for group in groups[1:]:
        traced, active = _beyond(m, ray, state[0], group)

        def nearer_hit(traced, t_now, oid_now, group=group):
            hit = group.scene.ray_intersect_preliminary(traced, coherent=True)
            nearer = hit.is_valid() & (hit.t < t_now)
            oid_hit = _object_ids(dr, m, hit, nearer, group)
            return dr.select(nearer, hit.t, t_now), dr.select(nearer, oid_hit, oid_now)

        # symbolic: a packet of rays none of which meets the box jumps over the trace (a masked trace still
        # calls Embree per packet: ~0.3 ms per 133k rays)
        state = dr.if_stmt((traced, *state), active, nearer_hit, lambda traced, *now: now, mode="symbolic")
    return state


def _mover_ray(dr: Any, m: Any, mover: _Mover, table: Any, pose: Any, world: Any, t_now: Any,
               lanes: Any = None) -> tuple[Any, Any, list]:
    """``world`` rays in moving instance ``mover``'s frame at their rows ``pose`` of ``table``, searching up to
    ``t_now``; the lanes whose ray meets its bounding sphere before ``t_now`` (and ``lanes``), and the rows
    of the inverse rotation (lazy Dr.Jit).  ``table``: 15 floats per row, ``[R_inv | t_inv]`` (12) and the
    sphere's centre in the world (3) (:meth:`MitsubaEngine._mover_table`)."""
    g = [dr.gather(m.Float, table, pose * 15 + j) for j in range(15)]
    rows = [m.Vector3f(g[4 * i], g[4 * i + 1], g[4 * i + 2]) for i in range(3)]
    w = m.Vector3f(g[12], g[13], g[14]) - world.o
    b = dr.dot(w, world.d)
    active = (dr.squared_norm(w) - b * b <= mover.radius_sq) & (b >= -mover.radius) & (b - mover.radius < t_now)
    if lanes is not None:
        active &= lanes
    ray = m.Ray3f(
        m.Point3f(*(dr.dot(rows[i], world.o) + g[4 * i + 3] for i in range(3))),
        m.Vector3f(*(dr.dot(rows[i], world.d) for i in range(3))),
    )
    ray.maxt = t_now
    return ray, active, rows


def trace_blocks(dr: Any, m: Any, block_scenes: tuple, tables: tuple, ray: Any, pose: Any) -> tuple[Any, Any]:
    """The nearest hit of ``ray`` over the static scenes and the moving instances, each ray's movers posed by
    row ``pose`` of their ``tables``: lazy ``(t, object id)`` (:attr:`FusedTrace.trace_blocks`).

    The static groups as :func:`trace_groups` traces them, then each mover as
    :meth:`MitsubaEngine._nearest_dr` merges it (a hit wins where strictly nearer), in one kernel.
    """
    groups, movers = block_scenes
    if groups:
        t, oid = trace_groups(dr, m, groups, ray)
    else:
        t, oid = dr.full(m.Float, np.inf, dr.width(ray.d)), dr.full(m.Int32, -1, dr.width(ray.d))
    for mover, table in zip(movers, tables):
        traced, active, _rows = _mover_ray(dr, m, mover, table, pose, ray, t)
        pi = mover.scene.ray_intersect_preliminary(traced, coherent=True, active=active)
        valid = active & pi.is_valid() & (pi.t < t)
        t, oid = dr.select(valid, pi.t, t), dr.select(valid, mover.object_id, oid)
    return t, oid


def _scene_hit(dr: Any, m: Any, scene: Any, ray: Any, coherent: bool, normals: Any, group: _SceneGroup | None = None,
               moving_id: int = 0, active: Any = None) -> tuple:
    """Trace ``ray`` through one scene and map ids, gather and orient normals, mask misses (lazy Dr.Jit).

    ``normals`` is the flat (3F,) face-normal table of the structure;
    ``group`` (a static group) maps a hit face to its object id and its face
    within its instance, else every hit is ``moving_id``, face = prim.
    ``active`` (``m.Bool``, optional): the lanes to trace, the others a miss.
    Returns the lazy arrays ``(t, valid, object_id, prim, uv, normal)``.
    """
    if active is None:
        pi = scene.ray_intersect_preliminary(ray, coherent=coherent)
        valid = pi.is_valid()
    else:
        pi = scene.ray_intersect_preliminary(ray, coherent=coherent, active=active)  # inactive lanes: t = inf
        valid = pi.is_valid() & active
    face = pi.prim_index
    if group is None:
        oid = dr.select(valid, m.Int32(moving_id), m.Int32(-1))
        prim = face
    else:  # the face among the group's, and within its instance
        oid = _object_ids(dr, m, pi, valid, group)
        prim = face - dr.gather(m.UInt32, group.face_first, face, valid)
    f3 = face * 3
    n = m.Vector3f(*(dr.gather(m.Float, normals, f3 + k, valid) for k in range(3)))
    n = dr.select(dr.dot(n, ray.d) > 0, -n, n)  # against the ray
    # On a miss prim_index and prim_uv hold garbage: mask them.
    prim_out = dr.select(valid, m.Int32(prim), m.Int32(-1))
    uv = dr.select(valid, pi.prim_uv, m.Point2f(0.0))
    return pi.t, valid, oid, prim_out, uv, n


def static_hits(dr: Any, m: Any, groups: tuple, ray: Any, coherent: bool = True, active: Any = None) -> tuple:
    """The nearest hit of ``ray`` over static scene ``groups``: lazy ``(t, id, prim, uv, normal)``.

    One group: its trace.  Two (the shared static world, then the case's own instances): the second is
    traced up to the first's hit and wins only where strictly nearer, so an exact tie of distances
    between the two scenes goes to the static world (in one scene Embree's traversal order decides).
    ``active``: only these lanes are traced (:func:`_scene_hit`).  Pure in its arguments, as
    :func:`trace_groups`: a sensor kernel frozen with ``dr.freeze`` passes ``groups`` in as inputs.
    """
    first = groups[0]
    t, _valid, oid, prim, uv, n = _scene_hit(dr, m, first.scene, ray, coherent, first.normals, first, active=active)
    state = (t, oid, prim, uv, n)
    for group in groups[1:]:
        traced, meets = _beyond(m, ray, state[0], group)
        active_here = meets if active is None else meets & active

        def nearer_hit(traced, *now, group=group):
            t, valid, oid, prim, uv, n = _scene_hit(dr, m, group.scene, traced, coherent, group.normals, group)
            nearer = valid & (t < now[0])
            return tuple(dr.select(nearer, new, old) for new, old in zip((t, oid, prim, uv, n), now))

        # symbolic: a packet of rays none of which meets the box jumps over the trace (see trace_groups)
        state = dr.if_stmt((traced, *state), active_here, nearer_hit, lambda traced, *now: now, mode="symbolic")
    return state


def hits_groups(dr: Any, m: Any, groups: tuple, ray: Any, active: Any = None) -> tuple[Any, Any, Any]:
    """:attr:`FusedTrace.hits` over static scene ``groups``, pure in its arguments: lazy ``(t, object id,
    normal)`` of ``ray`` traced coherently (:func:`static_hits`)."""
    t, oid, _prim, _uv, n = static_hits(dr, m, groups, ray, True, active)
    return t, oid, n


@contextmanager
def _variant_scope(mi, variant: str):
    """Run with ``variant`` active, restoring the caller's variant afterwards.

    ``mi.traverse`` and ``mi.load_dict`` follow the global variant.  Mitsuba
    3.9.1's ``variant_context`` cannot restore "no variant" (TypeError on
    exit), so when none was set this one simply stays set.
    """
    current = mi.variant()
    if current == variant:
        yield
    elif current is None:
        mi.set_variant(variant)
        yield
    else:
        with mi.variant_context(variant):
            yield


class MitsubaEngine(RayEngineBase):
    """Ray engine on Mitsuba 3 (``scene.ray_intersect_preliminary``).

    Parameters
    ----------
    meshes : sequence of MeshInstance
        Static instances go into one scene (one Embree/OptiX BVH) built here,
        except those with a :attr:`~railcert.harness.scene.MeshInstance.geometry_key`
        (a campaign's static world): they go into a scene built by the first
        engine of the process with the same keys and ids and kept for the
        next ones (:data:`MAX_SHARED_SCENES`), and a ray's nearest hit is
        taken over both scenes (:meth:`_static_hits`), unless the unkeyed
        static instances have more than :data:`MAX_OWN_FRACTION` of the keyed
        ones' triangles (then one scene of all).  Each moving instance gets
        its own one-mesh scene in its own frame.
    variant : str or None
        "llvm_ad_rgb" or "cuda_ad_rgb"; None picks :func:`mitsuba_status`'s.
    coherent : bool or "auto"
        Passed to ``ray_intersect_preliminary(coherent=...)``.  True is ~2.5x
        faster on rays in scan-line order and ~3x slower on shuffled rays;
        "auto" decides per call from a sample of neighbouring rays.
    fused : bool
        Lend the trace to fused sensor kernels (:meth:`fused_trace`).  Default
        True; False makes every sensor take its general numpy path (the
        reference the fused kernels are tested against).

    Raises
    ------
    EngineError
        Mitsuba is not usable here, or ``variant`` is not one of
        :data:`MITSUBA_VARIANTS`.
    """

    name = "mitsuba"

    def __init__(
        self,
        meshes: Sequence[MeshInstance],
        *,
        variant: str | None = None,
        coherent: bool | str = "auto",
        fused: bool = True,
    ) -> None:
        super().__init__(meshes, coherent=coherent)
        if not isinstance(fused, bool):
            raise EngineError(f"fused={fused!r}: must be True or False (False: sensors take their general path)")
        self.fused = fused
        if variant is not None and variant not in MITSUBA_VARIANTS:
            raise EngineError(f"unknown mitsuba variant {variant!r}; allowed: {', '.join(MITSUBA_VARIANTS)}")
        usable, reason = mitsuba_status()
        if variant is None:
            if usable is None:
                raise EngineError(f"the mitsuba engine is not usable: {reason}")
            variant = usable
        elif variant != usable:
            ok, why = _variant_usable(variant)
            if not ok:
                raise EngineError(f"mitsuba variant {variant!r} is not usable here: {why}")
        import drjit as dr
        import mitsuba as mi

        self.variant = variant
        self._dr = dr
        self._mi = mi
        # The variant module itself: casting through it works whatever
        # variant other code (a camera renderer) has made global meanwhile.
        self._m = getattr(mi, variant)
        with _variant_scope(mi, variant):
            # Instances with a geometry key (a campaign's static world) go into one scene kept for later
            # engines of this process; the others (the case's objects) into a scene of this engine.
            keyed = [inst for inst in self._static if inst.geometry_key is not None]
            own = [inst for inst in self._static if inst.geometry_key is None]
            if keyed and own and (sum(len(inst.faces) for inst in own)
                                  > MAX_OWN_FRACTION * sum(len(inst.faces) for inst in keyed)):
                keyed, own = [], self._static  # one scene, as without keys: a second trace would cost more
            self._groups = ([self._shared_group(keyed)] if keyed else []) + ([self._group(own)] if own else [])
            self._moving_scenes = [
                mi.load_dict({"type": "scene", "m": self._mesh("m", inst.vertices, inst.faces)}, optimize=False)
                for inst in self._moving
            ]
        m = self._m
        self._dr_moving_normals = [m.Float(face_normals(i.vertices, i.faces).ravel()) for i in self._moving]
        self._movers = tuple(
            _Mover(scene, dr.opaque(m.Int32, int(object_id)), dr.opaque(m.Float, radius),
                   dr.opaque(m.Float, radius * radius))
            for scene, object_id, (_centre, radius) in zip(self._moving_scenes, self._moving_ids,
                                                           self._moving_spheres))

    def _group(self, instances: list[MeshInstance]) -> _SceneGroup:
        """One scene of static ``instances`` and its lookup tables (the variant is active).

        The instances go in as one Mitsuba mesh, their vertices and faces one after the other: ``dr.freeze``
        traverses every shape of a scene at each replay of a fused sensor kernel (25-35 us a shape,
        benchmarks/README.md), and the hits are a mesh per instance's, bit for bit (the same triangles in the
        same order: ``sensors/engines/tests/test_shared_scene.py``).  The lookups happen inside the Dr.Jit kernel
        that traces the rays: face -> object id, face -> its instance's first face, and face normals, as
        flat device arrays.
        """
        m = self._m
        n_vertices = np.cumsum([0] + [len(inst.vertices) for inst in instances])
        n_faces = np.cumsum([0] + [len(inst.faces) for inst in instances])
        vertices = np.concatenate([inst.vertices for inst in instances])
        faces = np.concatenate([inst.faces.astype(np.int64) + n_vertices[i] for i, inst in enumerate(instances)])
        scene = self._mi.load_dict({"type": "scene", "s0": self._mesh("s0", vertices, faces)}, optimize=False)
        normals = np.concatenate([face_normals(inst.vertices, inst.faces) for inst in instances])
        lo, hi = self._padded_box(vertices)
        return _SceneGroup(
            scene=scene,
            face_object_id=m.Int32(np.repeat(np.array([inst.object_id for inst in instances], dtype=np.int32),
                                             np.diff(n_faces))),
            face_first=m.UInt32(np.repeat(n_faces[:-1].astype(np.uint32), np.diff(n_faces))),
            normals=m.Float(normals.ravel()),
            # float32 corners rounded outwards: the box holds every vertex
            box_min=self._dr.opaque(m.Point3f, np.nextafter(lo.astype(np.float32), np.float32(-np.inf)).tolist()),
            box_max=self._dr.opaque(m.Point3f, np.nextafter(hi.astype(np.float32), np.float32(np.inf)).tolist()),
        )

    def _shared_group(self, instances: list[MeshInstance]) -> _SceneGroup:
        """The scene of the keyed ``instances``: built on this process's first engine with these keys and
        ids, then reused (:data:`MAX_SHARED_SCENES` kept, least recently used out)."""
        key = (self.variant, tuple((inst.geometry_key, inst.object_id) for inst in instances))
        return _SHARED_GROUPS.get_or_build(key, lambda: self._group(instances))

    def _mesh(self, name: str, vertices: np.ndarray, faces: np.ndarray):
        mesh = self._m.Mesh(name, len(vertices), len(faces), has_vertex_normals=False, has_vertex_texcoords=False)
        params = self._mi.traverse(mesh)
        params["vertex_positions"] = np.ascontiguousarray(vertices, dtype=np.float32).ravel()
        params["faces"] = faces.astype(np.uint32).ravel()
        params.update()
        return mesh

    def _ray(self, o: np.ndarray, d: np.ndarray):
        """Ray3f from (N, 3) float32 arrays (as :func:`~railcert.sensors.engines.base.check_rays` gives them).

        Interleaved (C-contiguous) arrays are copied as they are and de-interleaved by
        gathers inside the kernel; faster than building Point3f from a
        transposed (3, N) copy in numpy (3.7 ms instead of 5.4 ms for 256k rays).
        Arrays whose components are already contiguous (Fortran order) go in component by
        component, and one shared origin as one opaque point.
        """
        dr, m = self._dr, self._m
        i3 = dr.arange(m.UInt32, len(o)) * 3

        def components(v: np.ndarray) -> list:
            if v.flags.c_contiguous:  # interleaved rows: de-interleaved by gathers inside the kernel
                flat = m.Float(v.ravel())
                return [dr.gather(m.Float, flat, i3 + k) for k in range(3)]
            return [m.Float(v[:, k]) for k in range(3)]  # Fortran order (check_rays): each component contiguous

        one = shared_origin(o)
        # one origin for all (check_rays keeps it a broadcast): an opaque point, not N copies
        origin = dr.opaque(m.Point3f, one.tolist()) if one is not None else m.Point3f(*components(o))
        return m.Ray3f(origin, m.Vector3f(*components(d)))

    def _hit(self, scene, ray, coherent, normals, group=None, moving_id=0, active=None):
        """:func:`_scene_hit` with this engine's Dr.Jit and variant module."""
        return _scene_hit(self._dr, self._m, scene, ray, coherent, normals, group, moving_id, active)

    def _static_hits(self, ray, coherent, active=None):
        """:func:`static_hits` over this engine's scene groups."""
        return static_hits(self._dr, self._m, tuple(self._groups), ray, coherent, active)

    def _flat(self, t, oid, prim, uv, n) -> _StaticResult:
        """Evaluate lazy hits into a :class:`_StaticResult` (one kernel with the trace)."""
        dr = self._dr
        # order="F" interleaves (x0, y0, z0, x1, ...): C-contiguous (N, 3) for numpy.
        n_flat, uv_flat = dr.ravel(n, order="F"), dr.ravel(uv, order="F")
        dr.eval(t, oid, prim, n_flat, uv_flat)
        count = dr.width(t)
        # .numpy() views the kernel's fresh output buffers; nothing else holds them.
        return _StaticResult(
            t=t.numpy(),
            object_id=oid.numpy(),
            prim=prim.numpy(),
            uv=uv_flat.numpy().reshape(count, 2),
            normal=n_flat.numpy().reshape(count, 3),
        )

    def _cast_static(self, o, d, coherent) -> _StaticResult:
        return self._flat(*self._static_hits(self._ray(o, d), coherent))

    def _cast_moving(self, k, o, d, coherent) -> _StaticResult:
        # Used by the generic numpy path only (kept as a cross-check of _cast_scene in the tests).
        t, _valid, oid, prim, uv, n = self._hit(self._moving_scenes[k], self._ray(o, d), coherent,
                                                self._dr_moving_normals[k], moving_id=int(self._moving_ids[k]))
        return self._flat(t, oid, prim, uv, n)

    def _cast_scene(self, o, d, unique, inverse, coherent) -> _StaticResult:
        """Static scene and moving instances with all per-ray work in Dr.Jit (overrides the numpy path).

        The nearest-hit state (t, id, primitive, uv, normal) stays in Dr.Jit
        arrays from the static trace through one kernel per moving instance;
        numpy sees it once at the end.  Per moving instance and ray the kernel
        gathers the inverse pose at the ray's time from a per-time table,
        culls with the object's bounding sphere (culled lanes are inactive:
        Embree never sees them), transforms the ray into the object's frame,
        traces with ``maxt`` = the current nearest hit (so any hit is nearer),
        rotates the normal back and orients it.  numpy only evaluates
        ``motion`` at the distinct times.  One kernel per instance (rather
        than one for all) keeps the compiled kernel the same whatever the
        number of actors, so it is compiled once.
        """
        if not self._moving:  # nothing to fuse: the generic path is one static trace
            return super()._cast_scene(o, d, unique, inverse, coherent)
        dr = self._dr
        count = len(o)
        t, oid, prim, uv, n = self._nearest_dr(self._ray(o, d), count, unique, inverse, coherent)
        n_flat, uv_flat = dr.ravel(n, order="F"), dr.ravel(uv, order="F")
        dr.eval(n_flat, uv_flat)
        return _StaticResult(t=t.numpy(), object_id=oid.numpy(), prim=prim.numpy(),
                             uv=uv_flat.numpy().reshape(count, 2), normal=n_flat.numpy().reshape(count, 3))

    def _nearest_dr(self, world, count, unique, inverse, coherent, active=None):
        """The nearest hit over the static scene and every moving instance: Dr.Jit ``(t, id, prim, uv, normal)``.

        ``unique`` and ``inverse`` are :func:`railcert.sensors.engines.base._distinct_times`'s; the
        state is evaluated after each moving instance (see :meth:`_cast_scene`).  ``active``: only these
        lanes are traced, the others are misses.
        """
        dr, m = self._dr, self._m
        if self._groups:
            state = self._static_hits(world, coherent, active)
        else:
            state = (dr.full(m.Float, np.inf, count), dr.full(m.Int32, -1, count), dr.full(m.Int32, -1, count),
                     dr.zeros(m.Point2f, count), dr.zeros(m.Vector3f, count))
        if len(unique) == 1:
            pose = m.UInt32(0)
        elif inverse is None:
            pose = dr.arange(m.UInt32, count)
        else:
            pose = m.UInt32(inverse.astype(np.uint32))
        for k in range(len(self._moving)):
            state = self._merge_moving_dr(k, world, unique, pose, coherent, state, active)
            dr.eval(*state)
        return state

    def _mover_table(self, k: int, times: np.ndarray) -> Any:
        """Moving instance ``k``'s table at ``times`` (T,): 15 floats per time, the rows of ``[R_inv | t_inv]``
        (12) and its bounding sphere's centre in the world (3), as one ``m.Float`` (float32)."""
        poses = self._moving[k].poses(times)
        inv = invert_pose(poses)
        centre_l, _radius = self._moving_spheres[k]
        centre = np.einsum("nij,j->ni", poses[:, :3, :3], centre_l) + poses[:, :3, 3]
        return self._m.Float(np.concatenate([inv[:, :3, :].reshape(-1, 12), centre], axis=1).astype(np.float32).ravel())

    def _block_tables(self, times: np.ndarray) -> tuple:
        """:attr:`FusedTrace.block_tables`: every moving instance's :meth:`_mover_table` at ``times``."""
        times = np.ascontiguousarray(times, dtype=np.float64)
        return tuple(self._mover_table(k, times) for k in range(len(self._moving)))

    def _merge_moving_dr(self, k, world, unique, pose, coherent, state, lanes=None):
        dr, m = self._dr, self._m
        t_now, oid, prim, uv, n = state
        ray, active, rows = _mover_ray(dr, m, self._movers[k], self._mover_table(k, unique), pose, world, t_now, lanes)
        pi = self._moving_scenes[k].ray_intersect_preliminary(ray, coherent=coherent, active=active)
        valid = active & pi.is_valid() & (pi.t < t_now)
        f3 = pi.prim_index * 3
        n_obj = m.Vector3f(*(dr.gather(m.Float, self._dr_moving_normals[k], f3 + j, valid) for j in range(3)))
        # n_world = R n_obj = R_inv^T n_obj: a combination of the rows above.
        n_k = rows[0] * n_obj.x + rows[1] * n_obj.y + rows[2] * n_obj.z
        n_k = dr.select(dr.dot(n_k, world.d) > 0, -n_k, n_k)
        return (
            dr.select(valid, pi.t, t_now),
            dr.select(valid, self._movers[k].object_id, oid),
            dr.select(valid, m.Int32(pi.prim_index), prim),
            dr.select(valid, pi.prim_uv, uv),
            dr.select(valid, n_k, n),
        )

    def fused_trace(self) -> FusedTrace | None:
        """The trace for a sensor kernel fused around it, or None where that does not apply.

        None with ``fused=False``, on the CUDA variant (not validated against
        the general path), and for a scene without instances.  With moving
        instances ``trace_blocks`` takes their poses as tables (``block_tables``),
        placing each instance as :meth:`cast` does at those rows' times (the same
        kernels), for a kernel frozen once and replayed with each frame's poses.
        A subclass that changes what :meth:`cast` returns must override this
        too (None: its sensors take their general path through its ``cast``).
        """
        if not self.fused or not self.variant.startswith("llvm") or (not self._groups and not self._moving):
            return None
        moving = bool(self._moving)
        return FusedTrace(self._dr, self._m, groups=() if moving else tuple(self._groups),
                          trace_groups=None if moving else trace_groups, hits=self._fused_hits,
                          hits_groups=None if moving else hits_groups,
                          block_scenes=(tuple(self._groups), self._movers) if moving else (),
                          trace_blocks=trace_blocks if moving else None,
                          block_tables=self._block_tables if moving else None)

    def _fused_hits(self, ray, time_s: float, active=None):
        # cast()'s own steps for rays at one time (base.cast -> _cast_scene), without the numpy arrays
        t, oid, _prim, _uv, n = self._nearest_dr(ray, self._dr.width(ray.d), ray_times(time_s, 1), None, True,
                                                 active)
        return t, oid, n

    def _cast_static_t(self, o, d, coherent) -> np.ndarray:
        ray, t = self._ray(o, d), None
        for group in self._groups:
            if t is None:
                t = group.scene.ray_intersect_preliminary(ray, coherent=coherent).t
            else:
                traced, active = _beyond(self._m, ray, t, group)
                hit = group.scene.ray_intersect_preliminary(traced, coherent=coherent, active=active)
                t = self._dr.select(active & hit.is_valid() & (hit.t < t), hit.t, t)
        return t.numpy()


def _mitsuba_usable() -> tuple[bool, str]:
    variant, reason = mitsuba_status()
    return variant is not None, reason


#: Mitsuba on the engine registry (``railcert.engines``): the default where it is usable.
MITSUBA = EngineBackend("mitsuba", ("coherent", "variant", "fused"), _mitsuba_usable, MitsubaEngine)
