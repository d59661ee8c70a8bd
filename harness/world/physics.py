"""Blender rigid-body physics for a scenario object (thesis §6.4.2): ``motion: {kind: blender_physics, ...}``.

"Blender also offers a physics engine ... objects could be simulated falling onto the track" (thesis §6.4.2):
a rock or a tree falling onto the track, a barrier knocked over.  :func:`physics_pose` bakes the fall once in
the Blender worker (:mod:`railcert.harness.blender.physics_requests`, Bullet) and returns a
:class:`~railcert.harness.world.keyframes.KeyframedPose` that every sensor samples like any other motion
(a LiDAR at its blocks' pose times).

Set-up
------
* The body is the object's own mesh, centred on its bounding-box centre ``c`` (Blender turns a rigid body
  about its origin).  It starts at rest at its placement (the pose it would stand at on the surface) raised
  by ``drop_height_m`` and tilted by ``tilt_deg`` about ``c``; it is held there until ``start_s``.
* Colliders: every static part of the world (ground, ballast, sleepers, rails, masts, platforms, ...)
  cut to the triangles with a vertex within ``collider_radius_m`` (x and y) of the start, as passive
  triangle meshes; gravity 9.80665 m/s² down the world's -z.
* Baked frames: ``bake_hz`` per second (10 solver substeps each) over ``bake_s`` seconds after the release.

Sampling
--------
Between baked frames the translation is linear and the rotation spherical-linear; before the release and
after the bake the pose is held (:class:`~railcert.harness.world.keyframes.KeyframedPose`).  At the default
100 Hz a body falling at 10 m/s moves 10 cm between frames, so a LiDAR block sees the path to within
the chord of one step.

Convergence
-----------
A bake whose body still moves over its last half second (more than 1 cm/s, or 1 deg/s), or that ends more
than 1 m below the lowest collider vertex (it fell through the ground), raises :class:`PhysicsError` with
the measured numbers: the case is ``crashed`` with that reason.

Cache
-----
A bake is a pure function of its payload and Blender's version; it is stored as
``<cache_root>/blender/physics/<sha256>.npz`` (:func:`railcert.harness.fileio.cache_root`:
``$RAILCERT_CACHE_DIR``, else the XDG user cache) and memoised in the process, so only the first case that
needs a bake starts Blender.
"""

from __future__ import annotations

import importlib.metadata
import io
import math
from collections.abc import Sequence

import numpy as np

from railcert.harness.blender.client import BlenderWorker, shared_worker
from railcert.harness.catalog import PHYSICS_SHAPES
from railcert.harness.errors import RailcertError
from railcert.harness.fileio import atomic_write_bytes, cache_root
from railcert.harness.frames import rotation_rpy
from railcert.harness.scenario.model import BlenderPhysicsMotion
from railcert.harness.world.keyframes import KeyframedPose
from railcert.harness.world.primitives import Part
from railcert.harness.world.static_cache import static_key

__all__ = ["PhysicsError", "physics_pose", "bake_body", "collider_meshes", "SHAPES", "SETTLED_MPS",
           "SETTLED_DEG_S", "FELL_THROUGH_M"]

#: Collision shapes of the scenario language (catalog.PHYSICS_SHAPES) and Blender's names for them.
SHAPES = {name: name.upper() for name in PHYSICS_SHAPES}
#: A body is settled when, over the last :data:`_SETTLE_WINDOW_S` of the bake, it moves slower than this.
SETTLED_MPS = 0.01
#: ... and turns slower than this.
SETTLED_DEG_S = 1.0
#: A body that ends this far below the lowest collider vertex fell through the ground.
FELL_THROUGH_M = 1.0
_SETTLE_WINDOW_S = 0.5
_SUBSTEPS = 10
_SOLVER_ITERATIONS = 20
#: Bump when the payload or the reply changes meaning (old cache entries are then never read).
_FORMAT = "railcert-physics-1"

_MEMO: dict[str, np.ndarray] = {}


class PhysicsError(RailcertError):
    """A rigid-body bake did not converge (still moving, or fell through the ground); the message says which."""


def _blender_version() -> str:
    return importlib.metadata.version("bpy")


def collider_meshes(parts: Sequence[Part], centre_xy: np.ndarray, radius_m: float) -> list[dict]:
    """The static parts' triangles with a vertex within ``radius_m`` (x and y) of ``centre_xy``, as colliders.

    Returns
    -------
    list of dict
        ``{"name", "vertices" (V, 3), "faces" (F, 3)}`` per part that has such triangles, vertices compacted.
    """
    out = []
    for part in parts:
        vertices, faces = np.asarray(part.vertices, dtype=np.float64), np.asarray(part.faces, dtype=np.int64)
        near = np.all(np.abs(vertices[:, :2] - centre_xy) <= radius_m, axis=1)
        kept = faces[near[faces].any(axis=1)]
        if not len(kept):
            continue
        used, inverse = np.unique(kept, return_inverse=True)
        out.append({"name": part.name, "vertices": vertices[used], "faces": inverse.reshape(-1, 3)})
    return out


def _settled_or_raise(matrices: np.ndarray, hz: float, floor_z: float, where: str) -> None:
    window = max(1, min(int(round(_SETTLE_WINDOW_S * hz)), len(matrices) - 1))
    end, before = matrices[-1], matrices[-1 - window]
    seconds = window / hz
    speed = float(np.linalg.norm(end[:3, 3] - before[:3, 3])) / seconds
    cos = (np.trace(end[:3, :3] @ before[:3, :3].T) - 1.0) / 2.0
    turn = math.degrees(math.acos(min(1.0, max(-1.0, cos)))) / seconds
    if end[2, 3] < floor_z - FELL_THROUGH_M:
        raise PhysicsError(f"{where}: the body fell through the ground: it ends at z={end[2, 3]:.3f} m, more than "
                           f"{FELL_THROUGH_M:g} m below the lowest collider (z={floor_z:.3f} m); widen "
                           "collider_radius_m so the ground under its path collides, or lower drop_height_m")
    if speed > SETTLED_MPS or turn > SETTLED_DEG_S:
        raise PhysicsError(f"{where}: the bake did not converge: over its last {seconds:g} s the body still moves "
                           f"at {speed:.3g} m/s and turns at {turn:.3g} deg/s (settled: below {SETTLED_MPS:g} m/s "
                           f"and {SETTLED_DEG_S:g} deg/s); raise bake_s, or check that colliders lie under it")


def bake_body(body: dict, colliders: list[dict], *, hz: float, bake_s: float,
              worker: BlenderWorker | None = None) -> np.ndarray:
    """The body's baked ``matrix_world`` (K, 4, 4) at frames ``k / hz``, k = 0 .. ceil(bake_s * hz), cached.

    ``body`` and ``colliders`` as :func:`railcert.harness.blender.physics_requests.bake` takes them.
    """
    frames = int(math.ceil(bake_s * hz - 1e-9))
    key = static_key(_FORMAT, _blender_version(), float(hz), frames, _SUBSTEPS, _SOLVER_ITERATIONS,
                     *(body[k] for k in sorted(body)),
                     *(c[k] for c in colliders for k in ("name", "vertices", "faces")))
    if key in _MEMO:
        return _MEMO[key]
    path = cache_root() / "blender" / "physics" / f"{key}.npz"
    if path.is_file():
        with np.load(path) as stored:
            matrices = stored["matrix_world"]
    else:
        reply = (worker or shared_worker()).request(
            "physics.bake", body=body, colliders=colliders, fps=float(hz), frames=frames,
            substeps_per_frame=_SUBSTEPS, solver_iterations=_SOLVER_ITERATIONS)
        matrices = np.asarray(reply["matrix_world"], dtype=np.float64)
        buffer = io.BytesIO()
        np.savez(buffer, matrix_world=matrices)
        atomic_write_bytes(path, buffer.getvalue())
    matrices.flags.writeable = False
    _MEMO[key] = matrices
    return matrices


def physics_pose(motion: BlenderPhysicsMotion, *, vertices: np.ndarray, faces: np.ndarray, start_pose: np.ndarray,
                 parts: Sequence[Part], where: str, worker: BlenderWorker | None = None) -> KeyframedPose:
    """``pose_at`` of an object under ``motion`` (module docstring).

    Parameters
    ----------
    motion : BlenderPhysicsMotion
    vertices : ndarray of shape (V, 3)
        The object's mesh in its own frame.
    faces : ndarray of shape (F, 3)
    start_pose : ndarray of shape (4, 4)
        ``T_world_object`` where the object would stand at its placement.
    parts : sequence of Part
        The world's static parts (the colliders are cut from them).
    where : str
        The object's place in the file, for messages (``"objects[2]"``).

    Raises
    ------
    PhysicsError
        The bake did not converge.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    lift = np.eye(4)
    lift[2, 3] = motion.drop_height_m
    to_centre, tilt = np.eye(4), np.eye(4)
    to_centre[:3, 3] = centre
    tilt[:3, :3] = rotation_rpy(*motion.tilt_rad)
    body_start = lift @ start_pose @ to_centre @ tilt
    colliders = collider_meshes(parts, body_start[:2, 3], motion.collider_radius_m)
    if not colliders:
        raise PhysicsError(f"{where}.motion: no static part lies within collider_radius_m="
                           f"{motion.collider_radius_m:g} of the start; the body would fall forever")
    body = {"vertices": vertices - centre, "faces": np.asarray(faces, dtype=np.int64), "matrix_world": body_start,
            "mass_kg": float(motion.mass_kg), "shape": SHAPES[motion.shape], "friction": float(motion.friction),
            "restitution": float(motion.restitution)}
    baked = bake_body(body, colliders, hz=motion.bake_hz, bake_s=motion.bake_s, worker=worker)
    floor_z = min(float(c["vertices"][:, 2].min()) for c in colliders)
    _settled_or_raise(baked, motion.bake_hz, floor_z, f"{where}.motion")
    from_centre = np.eye(4)
    from_centre[:3, 3] = -centre
    times = motion.start_s + np.arange(len(baked)) / motion.bake_hz
    return KeyframedPose(times, baked @ from_centre)
