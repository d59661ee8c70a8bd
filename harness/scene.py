"""What a sensor reads of a built world: the :class:`Scene` protocol (core; docs/ARCHITECTURE.md "Layers").

Sensors receive a scene and their spec, never the world builder
(:mod:`railcert.harness.world`) or the scenario model.  The protocols here
name exactly what the camera (render, ground truth, precipitation, sky,
glare, lamps) reads; :class:`railcert.harness.world.world.World` satisfies
them structurally, without importing them.  A test double or another world
builder satisfies them the same way.

Frames and units as everywhere (docs/ARCHITECTURE.md "Frames and units"):
world frame REP 103 (x forward, y left, z up), metres, seconds, kelvin;
poses are 4x4 homogeneous ``T_world_x`` matrices.

Range sensors (the Velodyne, the Ibeo, the ToF and the structured-light
camera) read their hits in :class:`SceneOptics`, the per-object optical table
beside the engine's meshes (reflectivity, semantic class, colour, mirrors,
materials, texture coordinates and the :class:`ObjectEntry` rows carried with
every frame); :mod:`railcert.harness.scan` builds it once per world.

The ray engines (:mod:`railcert.sensors.engines`) take the scene's meshes as
:class:`MeshInstance` objects (vertices, faces and the pose over time of each
object id, :meth:`Scene.to_mesh_instances`).  The type is core so that a world
builder hands meshes to an engine without importing the sensors;
:mod:`railcert.sensors.engines` re-exports it with the input errors it raises
(:class:`EngineError`, :class:`RayInputError`).
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from railcert.harness.errors import RailcertError
from railcert.harness.scenario.model import WeatherSpec

__all__ = ["SemanticClass", "Scene", "SceneMaterial", "SceneObjectLike", "SceneTrack", "SceneError", "ObjectEntry",
           "normalise_object_table", "SceneOptics", "EngineError", "RayInputError", "MeshInstance"]


class SemanticClass(enum.IntEnum):
    """Ground-truth classes of scene objects: the ONE definition (values are stable, stored in files)."""

    UNKNOWN = 0
    GROUND = 1
    BALLAST = 2
    SLEEPER = 3
    RAIL = 4
    MAST = 5
    SIGNAL = 6
    PLATFORM = 7
    VEGETATION = 8
    PERSON = 9
    VEHICLE = 10
    ANIMAL = 11
    OBSTACLE = 12  #: box, rock, fallen tree: inanimate obstacles on or near the track

    @property
    def label(self) -> str:
        """Lower-case name (``"rail"``)."""
        return self.name.lower()


class SceneMaterial(Protocol):
    """The optical properties of one material the camera shades with.

    ``rgb_linear`` linear albedo in (0, 1) per channel; ``emissivity`` 8-14 µm;
    ``temperature_k`` surface temperature (the scene's ambient one unless heated);
    ``texture`` None or the material's texture mapping (``kind`` and its keys).
    """

    @property
    def name(self) -> str: ...

    @property
    def rgb_linear(self) -> Sequence[float]: ...

    @property
    def mirror(self) -> bool: ...

    @property
    def emissivity(self) -> float: ...

    @property
    def temperature_k(self) -> float: ...

    @property
    def texture(self) -> Mapping[str, Any] | None: ...


class SceneObjectLike(Protocol):
    """One mesh of a scene: ``vertices`` (V, 3) m (world frame if static, object frame if moving),
    ``faces`` (F, 3) int, optional per-vertex ``uv`` (V, 2), and ``pose_at(times (N,)) -> (N, 4, 4)``
    ``T_world_object`` (None for static objects)."""

    @property
    def object_id(self) -> int: ...

    @property
    def vertices(self) -> np.ndarray: ...

    @property
    def faces(self) -> np.ndarray: ...

    @property
    def uv(self) -> np.ndarray | None: ...

    @property
    def material(self) -> SceneMaterial: ...

    @property
    def pose_at(self) -> Callable[[np.ndarray], np.ndarray] | None: ...

    @property
    def is_moving(self) -> bool: ...


class SceneTrack(Protocol):
    """The track centreline: arc length ``s`` (m) along it, lateral offset (m, left positive), height (m)."""

    def project(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(s_m (N,), lateral_m (N,))`` of world points (N, 3) on the centreline."""
        ...

    def track_point(self, s_m: np.ndarray, lateral_m: float, height_m: float = 0.0) -> np.ndarray:
        """World points (N, 3) at arc lengths ``s_m`` (N,), offset in the track frame."""
        ...


@runtime_checkable
class Scene(Protocol):
    """A built world as the camera reads it.

    Attributes
    ----------
    objects : sequence of SceneObjectLike
        ``objects[k].object_id == k``.
    track : SceneTrack
    section_s_m : (float, float)
        Arc-length range of the built track geometry, m.
    weather : WeatherSpec or None
        The case's weather (None: clear).
    ambient_temperature_k : float
        Temperature of unheated materials, K: surfaces at it take the energy balance in thermal frames.
    semantic_class_by_object : ndarray of shape (K,), uint8
    """

    @property
    def objects(self) -> Sequence[SceneObjectLike]: ...

    @property
    def track(self) -> SceneTrack: ...

    @property
    def section_s_m(self) -> tuple[float, float]: ...

    @property
    def weather(self) -> WeatherSpec | None: ...

    @property
    def ambient_temperature_k(self) -> float: ...

    @property
    def semantic_class_by_object(self) -> np.ndarray: ...

    def train_pose_at(self, times: np.ndarray) -> np.ndarray:
        """``T_world_train`` at ``times`` (N,) s, ndarray of shape (N, 4, 4)."""
        ...

    def rail_points_m(self, s_m: np.ndarray, *, at: str = "crown") -> np.ndarray:
        """Left then right rail line points at arc lengths ``s_m`` (N,), ndarray of shape (2, N, 3), m."""
        ...

    def to_mesh_instances(self) -> list[MeshInstance]:
        """The scene as :class:`MeshInstance` objects (one per object id) for the ray engines."""
        ...

    def material(self, name: str) -> SceneMaterial:
        """The catalogue material called ``name`` (e.g. ``"snow"`` for the flakes' albedo)."""
        ...

    def texture_energy(self, path: str, colorspace: str) -> np.ndarray:
        """Linear energy (H, W) float of the image texture file ``path`` decoded in ``colorspace``."""
        ...


# --- ray engines: the meshes a scene hands them ------------------------------------------------

#: Largest accepted deviation of ``R^T R`` from the identity for a mesh pose's
#: rotation block (poses are rigid; a scaled pose would break distances).
_RIGID_TOLERANCE = 1e-5


class EngineError(RailcertError):
    """A ray engine cannot be made or used as asked.

    Raised for an unknown engine name, an engine that is not usable on this
    machine (the message says why), duplicate object ids and invalid inputs.
    Messages name the offending value and the allowed set.
    """


class RayInputError(EngineError, ValueError):
    """Rays, times or meshes passed to an engine are malformed."""


@dataclass(frozen=True)
class MeshInstance:
    """One triangle mesh in the scene, static or rigidly moving.

    Parameters
    ----------
    object_id : int
        Identifier reported in :attr:`railcert.sensors.engines.Hits.object_id`;
        ``>= 0`` and unique per instance within one engine.
    vertices : ndarray of shape (V, 3), float
        Vertex positions in metres: in the world frame if ``motion`` is None,
        else in the object's own frame.
    faces : ndarray of shape (F, 3), int32
        Vertex indices of each triangle (other integer dtypes are converted).
        Triangle ``k`` is reported as ``primitive_id == k``.
    motion : callable or None
        ``motion(times)`` with ``times`` an ndarray of shape (N,) float64 in
        seconds returns ndarray of shape (N, 4, 4) float64, the rigid pose
        ``T_world_object`` at those times.  It must be vectorised (engines
        call it once per cast with every ray's time) and pure.  None for a
        static instance.
    geometry_key : str or None
        A name of this static instance's geometry that two instances share
        only when their vertices and faces are equal (the world builder's
        SHA-256 keys of its inputs:
        :attr:`railcert.harness.world.world.SceneObject.geometry_key`).  An
        engine may keep the acceleration structure of the keyed instances,
        by their keys and object ids, for later engines of the same process
        (the Mitsuba engine does); None: built with every engine.
    """

    object_id: int
    vertices: np.ndarray
    faces: np.ndarray
    motion: Callable[[np.ndarray], np.ndarray] | None = None
    geometry_key: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.object_id, bool) or not isinstance(self.object_id, (int, np.integer)):
            raise RayInputError(f"MeshInstance.object_id must be an int >= 0, got {self.object_id!r}")
        if self.object_id < 0 or self.object_id > np.iinfo(np.int32).max:
            raise RayInputError(
                f"MeshInstance.object_id must be in [0, {np.iinfo(np.int32).max}], got {self.object_id}"
            )
        vertices = np.asarray(self.vertices)
        if not np.issubdtype(vertices.dtype, np.floating):
            vertices = vertices.astype(np.float64)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise RayInputError(
                f"MeshInstance {self.object_id}: vertices must have shape (V, 3), got {vertices.shape}"
            )
        if not np.all(np.isfinite(vertices)):
            raise RayInputError(f"MeshInstance {self.object_id}: vertices contain NaN or inf")
        faces = np.asarray(self.faces)
        if faces.size == 0:
            faces = faces.reshape(0, 3)
        if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
            raise RayInputError(
                f"MeshInstance {self.object_id}: faces must be integers of shape (F, 3), "
                f"got {faces.dtype} {faces.shape}"
            )
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise RayInputError(
                f"MeshInstance {self.object_id}: face indices must lie in [0, {len(vertices) - 1}], "
                f"got [{faces.min()}, {faces.max()}]"
            )
        if self.motion is not None and not callable(self.motion):
            raise RayInputError(
                f"MeshInstance {self.object_id}: motion must be callable or None, got {type(self.motion).__name__}"
            )
        if self.geometry_key is not None and (not isinstance(self.geometry_key, str) or self.motion is not None):
            raise RayInputError(
                f"MeshInstance {self.object_id}: geometry_key={self.geometry_key!r} must be a str on a static "
                "instance, or None"
            )
        # Frozen dataclass: normalise the arrays once here so engines need no checks.
        object.__setattr__(self, "object_id", int(self.object_id))
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "faces", np.ascontiguousarray(faces, dtype=np.int32))

    @property
    def is_moving(self) -> bool:
        """True when the instance has a motion (its vertices are in its own frame)."""
        return self.motion is not None

    def poses(self, times: np.ndarray) -> np.ndarray:
        """Evaluate and check ``motion`` at ``times``.

        Parameters
        ----------
        times : ndarray of shape (M,), float64
            Times in seconds.

        Returns
        -------
        ndarray of shape (M, 4, 4), float64
            ``T_world_object`` at each time.
        """
        if self.motion is None:
            raise RayInputError(f"MeshInstance {self.object_id} is static and has no poses")
        poses = np.asarray(self.motion(times), dtype=np.float64)
        if poses.shape != (len(times), 4, 4):
            raise RayInputError(
                f"MeshInstance {self.object_id}: motion(times of shape {times.shape}) must return shape "
                f"({len(times)}, 4, 4), got {poses.shape}"
            )
        # Cheap rigidity check on a few poses: the ray transform uses the rigid
        # inverse, and a scaled pose would silently change distances.
        sample = poses[np.linspace(0, len(poses) - 1, min(len(poses), 8)).astype(np.intp)]
        rotation = sample[:, :3, :3]
        gram = np.einsum("nji,njk->nik", rotation, rotation)
        error = float(np.abs(gram - np.eye(3)).max()) if len(sample) else 0.0
        bottom_ok = np.allclose(sample[:, 3], [0.0, 0.0, 0.0, 1.0])
        if not (error <= _RIGID_TOLERANCE and bottom_ok):
            raise RayInputError(
                f"MeshInstance {self.object_id}: motion must return rigid poses (orthonormal rotation, "
                f"last row [0, 0, 0, 1]); |R^T R - I| = {error:.3g} > {_RIGID_TOLERANCE:g}"
            )
        return poses


# --- range sensors: the per-object optical table ------------------------------------------------


class SceneError(RailcertError, ValueError):
    """A scene table of the wrong shape, type or length; the message names the table, its shape and the rule."""


@dataclass(frozen=True)
class ObjectEntry:
    """One row of the object table carried with a frame (id -> name, kind, class).

    Attributes
    ----------
    object_id : int
    name : str
    kind : str
        What the object is in the world (``"rail"``, ``"person"`` ...); free text.
    semantic_class : int or str
    """

    object_id: int
    name: str = ""
    kind: str = ""
    semantic_class: int | str = -1

    def to_json(self) -> dict[str, Any]:
        """The row as a JSON-ready dict (the Parquet writer's ``object_table`` metadata)."""
        return {"object_id": self.object_id, "name": self.name, "kind": self.kind, "semantic_class": self.semantic_class}


def _entry_of_mapping_value(key: Any, value: Any) -> ObjectEntry:
    if isinstance(value, ObjectEntry):
        return value
    if isinstance(value, Mapping):
        unknown = sorted(set(value) - {"name", "kind", "semantic_class", "object_id"})
        if unknown:
            raise ValueError(
                f"object_table[{key!r}] has unknown key(s) {unknown}; allowed: ['name', 'kind', 'semantic_class']"
            )
        return ObjectEntry(int(key), **{k: v for k, v in value.items() if k != "object_id"})
    if isinstance(value, Sequence) and not isinstance(value, str) and len(value) == 3:
        return ObjectEntry(int(key), *value)
    raise ValueError(
        f"object_table[{key!r}] must be an ObjectEntry, a mapping or a (name, kind, semantic_class) tuple, got {value!r}"
    )


def normalise_object_table(table: Any) -> tuple[ObjectEntry, ...]:
    """Bring an object table into one form: a tuple of :class:`ObjectEntry` sorted by id.

    Parameters
    ----------
    table : None, sequence of ObjectEntry or dict, or mapping
        A mapping may map ``object_id -> dict(name=, kind=, semantic_class=)``
        or ``object_id -> (name, kind, semantic_class)``.

    Returns
    -------
    tuple of ObjectEntry

    Raises
    ------
    ValueError
        Duplicate ids or entries of an unknown shape (the message names the entry).
    """
    if table is None:
        return ()
    entries = []
    if isinstance(table, Mapping):
        entries = [_entry_of_mapping_value(key, value) for key, value in table.items()]
    else:
        for index, value in enumerate(table):
            if isinstance(value, ObjectEntry):
                entries.append(value)
            elif isinstance(value, Mapping):
                entries.append(ObjectEntry(**value))
            else:
                raise ValueError(f"object_table[{index}] must be an ObjectEntry or a mapping, got {value!r}")
    entries.sort(key=lambda e: e.object_id)
    ids = [e.object_id for e in entries]
    if len(set(ids)) != len(ids):
        raise ValueError(f"object_table has duplicate object ids: {sorted({i for i in ids if ids.count(i) > 1})}")
    return tuple(entries)


def _per_object(name: str, table: Any, k: int, shape_tail: tuple[int, ...], dtype: type, default: Any) -> np.ndarray:
    """A per-object table of shape ``(K, *shape_tail)`` in ``dtype``; ``default`` everywhere when None."""
    if table is None:
        return np.full((k,) + shape_tail, default, dtype=dtype)
    arr = np.asarray(table)
    if arr.shape[1:] != shape_tail or arr.ndim != 1 + len(shape_tail):
        raise SceneError(f"{name} must have shape (K{''.join(', ' + str(s) for s in shape_tail)}), got {arr.shape}")
    if arr.shape[0] != k:
        raise SceneError(f"{name} has {arr.shape[0]} rows, reflectivity_by_object has K = {k}")
    return arr.astype(dtype, copy=False)


@dataclass(frozen=True, eq=False)
class SceneOptics:
    """The per-object optical table of a scene, indexed by the engine's object ids ``0 .. K - 1``.

    Build one per world and pass it to every frame of every range sensor
    (``simulate(spec, engine, pose_fn, scene=..., request=...)``).  The tables
    are normalised on construction (dtypes below; defaults filled in), so a
    sensor reads them without copying.

    Attributes
    ----------
    reflectivity_by_object : ndarray of shape (K,), float32
        Diffuse reflectivity (0..1) at the sensor wavelength per object id.
    semantic_class_by_object : ndarray of shape (K,), int16
        Semantic class id per object id (default -1).
    rgb_by_object : ndarray of shape (K, 3), uint8
        Surface colour per object id (default 0).
    mirror_by_object : ndarray of shape (K,), bool, or None
        Totally reflecting objects (thesis §6.3.5, ``Material.mirror``); None: no mirrors.
    object_table : tuple of ObjectEntry
        Passed through to every frame (normalised with :func:`normalise_object_table`).
    materials : sequence of Material, or None
        Material per object id (length K); a textured one (thesis §6.3.6) takes
        its reflectivity at each hit point.  None: ``reflectivity_by_object`` alone.
    texcoords : sequence, or None
        Per object id ``(faces, uv)`` or None (``World.texcoords_by_object``),
        needed where a hit object has an image texture.

    Raises
    ------
    SceneError
        A table of the wrong shape or length (the message names it, its shape and K).
    """

    reflectivity_by_object: np.ndarray
    semantic_class_by_object: np.ndarray | None = None
    rgb_by_object: np.ndarray | None = None
    mirror_by_object: np.ndarray | None = None
    object_table: tuple[ObjectEntry, ...] = field(default=())
    materials: Sequence[Any] | None = None
    texcoords: Sequence[Any] | None = None

    def __post_init__(self) -> None:
        reflectivity = np.asarray(self.reflectivity_by_object, dtype=np.float32)
        if reflectivity.ndim != 1:
            raise SceneError(f"reflectivity_by_object must have shape (K,), got {reflectivity.shape}")
        k = reflectivity.shape[0]
        set_field = object.__setattr__  # a frozen dataclass normalises its own fields once
        set_field(self, "reflectivity_by_object", reflectivity)
        set_field(self, "semantic_class_by_object",
                  _per_object("semantic_class_by_object", self.semantic_class_by_object, k, (), np.int16, -1))
        set_field(self, "rgb_by_object", _per_object("rgb_by_object", self.rgb_by_object, k, (3,), np.uint8, 0))
        if self.mirror_by_object is not None:
            mirrors = np.asarray(self.mirror_by_object)
            if mirrors.shape != (k,) or mirrors.dtype != np.bool_:
                raise SceneError(f"mirror_by_object must be bool of shape ({k},), got {mirrors.dtype} {mirrors.shape}")
            set_field(self, "mirror_by_object", mirrors)
        if self.materials is not None and len(self.materials) != k:
            raise SceneError(f"materials has {len(self.materials)} entries, reflectivity_by_object has K = {k}")
        set_field(self, "object_table", normalise_object_table(self.object_table))

    @property
    def n_objects(self) -> int:
        """K, the number of object ids the tables cover."""
        return int(self.reflectivity_by_object.shape[0])

    @property
    def active_mirrors(self) -> np.ndarray | None:
        """``mirror_by_object`` when some object is a mirror, else None (a plain cast suffices)."""
        mirrors = self.mirror_by_object
        return mirrors if mirrors is not None and mirrors.any() else None
