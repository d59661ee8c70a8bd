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
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from railcert.harness.errors import RailcertError
from railcert.harness.scenario.model import WeatherSpec

__all__ = ["Scene", "SceneMaterial", "SceneObjectLike", "SceneTrack", "SceneError", "ObjectEntry",
           "normalise_object_table", "SceneOptics"]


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

    def to_mesh_instances(self) -> list:
        """The scene as :class:`railcert.sensors.engines.MeshInstance` objects for the ray engines."""
        ...

    def material(self, name: str) -> SceneMaterial:
        """The catalogue material called ``name`` (e.g. ``"snow"`` for the flakes' albedo)."""
        ...

    def texture_energy(self, path: str, colorspace: str) -> np.ndarray:
        """Linear energy (H, W) float of the image texture file ``path`` decoded in ``colorspace``."""
        ...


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
