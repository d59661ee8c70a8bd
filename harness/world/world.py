"""The :class:`World`: a scenario case as triangle meshes with materials and time-dependent poses.

:func:`build_world` turns a validated :class:`~railcert.harness.scenario.model.WorldSpec`
into a :class:`World`:

1. the alignment (:mod:`railcert.harness.world.alignment`) and the track bed
   (:mod:`railcert.harness.world.track_geometry`);
2. stations every 0.5 m (finer on curves below 31 m radius so the chord error
   stays under 1 mm) over the *section* ``[start_s_m - SECTION_BEHIND_M,
   start_s_m + section_m]``; the rails, ballast and ground are swept along
   them, the sleepers placed at ``k * sleeper_spacing_m``;
3. the ground and terrain, then masts, signals, platforms and trees;
4. the scenario's objects, in file order.

Object ids
----------
``object_id`` is the index into :attr:`World.objects` and into the lookup
tables: the static world first, in a fixed order -- ``ground``, ``ballast``,
``sleepers``, ``rail_left``, ``rail_left_head``, ``rail_right``,
``rail_right_head``, then ``mast_<k>`` (along the track), ``signal_<k>``,
``platform_<k>``, ``tree_<k>_trunk``/``tree_<k>_crown`` -- and then the
scenario objects in the order of the scenario file, then the objects of ``world.scene`` by name
(:mod:`railcert.harness.world.scene_import`).  Ids are deterministic:
they depend only on the spec and the section, never on hashing or dict order.
Look scenario objects up by name (:meth:`World.object_id`): their ids shift
when the section contains more or fewer masts or trees.

Determinism
-----------
All randomness comes from the ``rng`` passed in, split with
``Generator.spawn`` into independent streams for the ballast roughness, the
terrain, the trees and each object (in that order), so one part's draws never
shift another's.  The same spec and generator state give the same vertex
arrays, bit for bit, in any process (the tests compare hashes across
interpreters with different ``PYTHONHASHSEED``).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Callable, Mapping

import numpy as np
import numpy.typing as npt

from railcert.harness.frames import invert_pose, mount_pose_rad
from railcert.harness.scenario.model import SensorSpec, WeatherSpec, WorldSpec
from railcert.harness.scenario.mounts import believed_pose, calibrated_pose
from railcert.harness.scene import MeshInstance, SemanticClass  # SemanticClass: core, re-exported here
from railcert.harness.sensor_model import IMAGE, find_sensor_model
from railcert.harness.world.alignment import Alignment
from railcert.harness.world.materials import (AMBIENT_TEMPERATURE_K, Material, linear_to_srgb8, load_texture_energy,
                                              material)
from railcert.harness.world.objects import build_object
from railcert.harness.world.primitives import Part
from railcert.harness.world.scene_import import SCENE_KIND, scene_objects
from railcert.harness.world.static_cache import static_key, static_parts
from railcert.harness.world.rails import GAUGE_DEPTH_M
from railcert.harness.world.surface import TrackSurface
from railcert.harness.world.terrain import GROUND_WIDTH_M, Terrain, build_ground
from railcert.harness.world.track_geometry import TrackBed, build_ballast, build_rails, build_sleepers
from railcert.harness.world.trackside import build_masts, build_platforms, build_signals, build_trees

__all__ = ["SemanticClass", "SEMANTIC_CLASS_OF_KIND", "SceneObject", "TrainTrajectory", "World", "build_world",
           "DEFAULT_SECTION_M", "SECTION_BEHIND_M", "STATION_M"]

#: Default length of the section built ahead of the train.
DEFAULT_SECTION_M = 300.0
#: Track built behind the train's start (a rotating LiDAR sees behind too).
SECTION_BEHIND_M = 20.0
#: Spacing of the sweep stations on straights and gentle curves.
STATION_M = 0.5
#: Largest chord error (sagitta) allowed between stations on curves.
_CHORD_TOLERANCE_M = 0.001


#: Semantic class of every kind of scene object (static parts and scenario kinds).
SEMANTIC_CLASS_OF_KIND: dict[str, SemanticClass] = {
    "ground": SemanticClass.GROUND,
    "ballast": SemanticClass.BALLAST,
    "sleeper": SemanticClass.SLEEPER,
    "rail": SemanticClass.RAIL,
    "rail_head": SemanticClass.RAIL,
    "mast": SemanticClass.MAST,
    "signal": SemanticClass.SIGNAL,
    "platform": SemanticClass.PLATFORM,
    "tree_trunk": SemanticClass.VEGETATION,
    "tree_crown": SemanticClass.VEGETATION,
    "person": SemanticClass.PERSON,
    "car": SemanticClass.VEHICLE,
    "animal": SemanticClass.ANIMAL,
    "box": SemanticClass.OBSTACLE,
    "rock": SemanticClass.OBSTACLE,
    "fallen_tree": SemanticClass.OBSTACLE,
}


@dataclass(frozen=True, eq=False)
class SceneObject:
    """One mesh of the world.

    Attributes
    ----------
    object_id : int
        Index in :attr:`World.objects` and the lookup tables.
    name : str
        ``"rail_left"``, ``"mast_3"`` or the scenario object's name.
    kind : str
        Static part kind (``"rail"``, ``"tree_crown"``) or scenario kind (``"person"``).
    semantic_class : SemanticClass
    vertices : ndarray of shape (V, 3), float64
        World frame if static, object frame if moving (read-only).
    faces : ndarray of shape (F, 3), int32 (read-only)
    material : Material
    pose_at : callable or None
        ``pose_at(times (N,)) -> (N, 4, 4)`` ``T_world_object``; None for static objects.
    uv : ndarray of shape (V, 2), float64, or None
        Per-vertex texture coordinates (read-only), for the kinds in
        :data:`railcert.harness.catalog.UV_OBJECT_KINDS`; None for meshes without them.
    geometry_key : str or None
        For a static part of a world whose ballast comes from a shared stream (``build_world(...,
        ballast_rng=...)``): the SHA-256 key of every input its geometry was built from
        (:mod:`railcert.harness.world.static_cache`), equal only for equal vertices and faces.  Handed
        to the engines as :attr:`railcert.harness.scene.MeshInstance.geometry_key`; None elsewhere.
    """

    object_id: int
    name: str
    kind: str
    semantic_class: SemanticClass
    vertices: np.ndarray
    faces: np.ndarray
    material: Material
    pose_at: Callable[[np.ndarray], np.ndarray] | None = None
    uv: np.ndarray | None = None
    geometry_key: str | None = None

    @property
    def is_moving(self) -> bool:
        return self.pose_at is not None

    def vertices_at(self, time_s: float) -> np.ndarray:
        """World-frame vertices at ``time_s`` (the stored ones for a static object), ndarray of shape (V, 3)."""
        if self.pose_at is None:
            return self.vertices
        pose = self.pose_at(np.array([float(time_s)]))[0]
        return self.vertices @ pose[:3, :3].T + pose[:3, 3]


@dataclass(frozen=True, eq=False)
class TrainTrajectory:
    """P_zero (thesis §3) moving along the centreline: ``s(t) = start_s_m + speed_mps * t``.

    The pose is the track frame at ``s(t)`` (:meth:`Alignment.frame_at`):
    origin at top-of-rail height centred between the rails, x along the
    tangent, rolled with the cant and pitched with the gradient.
    """

    alignment: Alignment
    start_s_m: float
    speed_mps: float

    def s_at(self, times: npt.ArrayLike) -> np.ndarray:
        """Arc length of P_zero at ``times``, ndarray of shape (N,)."""
        if not (type(times) is np.ndarray and times.ndim == 1 and times.dtype == np.float64):
            times = np.atleast_1d(np.asarray(times, dtype=np.float64)).ravel()  # (a frame's block times are already)
        return self.start_s_m + self.speed_mps * times

    def __call__(self, times) -> np.ndarray:
        """``T_world_train`` at ``times``, ndarray of shape (N, 4, 4)."""
        return self.alignment.poses_at(self.s_at(times))  # frame_at of the 1-D arc lengths, bit for bit


@dataclass(frozen=True, eq=False)
class World:
    """A built scenario case.

    Attributes
    ----------
    spec : WorldSpec
        What it was built from (weather, failures, loop settings live there).
    track : Alignment
        The centreline: ``track.frame_at(s)``, ``track.project(points)`` ...
    bed : TrackBed
        Gauge, rail profile, sleeper and ballast dimensions.
    surface : TrackSurface
        Supporting-surface heights (object placement, clearance checks).
    terrain : Terrain
    objects : tuple of SceneObject
        ``objects[k].object_id == k``.
    section_s_m : (float, float)
        Arc-length range of the built track geometry.
    train : TrainTrajectory
    """

    spec: WorldSpec
    track: Alignment
    bed: TrackBed
    surface: TrackSurface
    terrain: Terrain
    objects: tuple[SceneObject, ...]
    section_s_m: tuple[float, float]
    train: TrainTrajectory

    # --- track ---------------------------------------------------------------------

    @property
    def gauge_m(self) -> float:
        """Track gauge (inner head faces, 14 mm below the running surface)."""
        return self.bed.gauge_m

    @property
    def loading_gauge(self) -> str:
        """The track's loading gauge name (:data:`railcert.harness.catalog.LOADING_GAUGES`)."""
        return self.spec.track.loading_gauge

    def rail_points_m(self, s_m: npt.ArrayLike, *, at: str = "crown") -> np.ndarray:
        """Ground-truth rail lines: points on both rails at arc lengths ``s_m``.

        Parameters
        ----------
        s_m : array_like of shape (N,)
        at : {"crown", "gauge_face"}
            ``"crown"``: the top of each rail head on its axis; ``"gauge_face"``:
            the inner head face 14 mm below the running surface (where the
            gauge is measured).

        Returns
        -------
        ndarray of shape (2, N, 3)
            Left rail, then right rail, world frame.
        """
        if at == "crown":
            lateral, height = self.bed.rail_axis_m, 0.0
        elif at == "gauge_face":
            lateral, height = self.bed.gauge_m / 2.0, -GAUGE_DEPTH_M
        else:
            raise ValueError(f"at={at!r}: allowed 'crown', 'gauge_face'")
        return np.stack([self.track.track_point(s_m, lateral, height), self.track.track_point(s_m, -lateral, height)])

    # --- what sensors read (railcert.harness.scene.Scene) ----------------------------

    @property
    def weather(self) -> WeatherSpec | None:
        """The case's weather (``world.weather``), None when the scenario gives none."""
        return self.spec.weather

    @property
    def ambient_temperature_k(self) -> float:
        """Temperature of unheated materials, K (:data:`~railcert.harness.world.materials.AMBIENT_TEMPERATURE_K`)."""
        return AMBIENT_TEMPERATURE_K

    def material(self, name: str) -> Material:
        """The catalogue material called ``name`` (:func:`railcert.harness.world.materials.material`)."""
        return material(name)

    def texture_energy(self, path: str, colorspace: str) -> np.ndarray:
        """Linear energy (H, W) of an image texture (:func:`railcert.harness.world.materials.load_texture_energy`)."""
        return load_texture_energy(path, colorspace)

    # --- poses -------------------------------------------------------------------

    def train_pose_at(self, times: npt.ArrayLike) -> np.ndarray:
        """``T_world_train`` at ``times``, ndarray of shape (N, 4, 4)."""
        return self.train(times)

    def mount_pose(self, sensor_name: str) -> np.ndarray:
        """``T_train_sensor`` of sensor ``sensor_name`` (its MountSpec, or its ``mount_from_calibration``), (4, 4).

        Raises
        ------
        KeyError
            No sensor of that name; the message lists the sensors.
        """
        try:
            sensor = self.spec.sensor(sensor_name)
        except KeyError:
            names = ", ".join(s.name for s in self.spec.sensors) or "(none)"
            raise KeyError(f"sensor {sensor_name!r} is not in this world; sensors: {names}") from None
        from_calibration = sensor.options.get("mount_from_calibration")
        if isinstance(from_calibration, Mapping):
            # a calibration file's base frame is the train frame (railcert.harness.scenario.mounts)
            return calibrated_pose(from_calibration)
        if from_calibration:
            # an OSDaR23 camera on its real train: the data set's base frame is the train frame
            # (x forward, y left, z up, origin on the rail plane: its poly3d rails lie at z = 0)
            return _calibrated_mount(sensor)
        mount = sensor.mount
        # the schema converted the file's degrees once (railcert.harness.scenario.model); no round trip here
        return mount_pose_rad(x_m=mount.x_m, y_m=mount.y_m, z_m=mount.z_m, roll_rad=mount.roll_rad,
                              pitch_rad=mount.pitch_rad, yaw_rad=mount.yaw_rad)

    def detector_mount_pose(self, sensor_name: str) -> np.ndarray:
        """``T_train_sensor`` the detector believes sensor ``sensor_name`` has, ndarray of shape (4, 4).

        The sensor's ``detector_mount`` (:func:`railcert.harness.scenario.mounts.believed_pose`: the true
        mount plus an error, or an estimated mount from a calibration file); without it, :meth:`mount_pose`.
        """
        true_pose = self.mount_pose(sensor_name)
        return believed_pose(true_pose, self.spec.sensor(sensor_name).options.get("detector_mount"))

    def detector_mount_belief(self, sensor_name: str) -> np.ndarray | None:
        """``T_true^-1 @ T_believed`` (4, 4) of sensor ``sensor_name``'s ``detector_mount``; None without one.

        What a frame's poses are right-multiplied with to carry the believed mount
        (:class:`railcert.sensors.failures.FailurePlan`'s ``mount_belief``).
        """
        if self.spec.sensor(sensor_name).options.get("detector_mount") is None:
            return None
        return invert_pose(self.mount_pose(sensor_name)) @ self.detector_mount_pose(sensor_name)

    def sensor_pose_at(self, sensor_name: str, times: npt.ArrayLike) -> np.ndarray:
        """``T_world_sensor = T_world_train(t) @ T_train_sensor``, ndarray of shape (N, 4, 4).

        ``T_train_sensor`` is :meth:`mount_pose`, built once per world and sensor (the simulation asks for
        every frame; a mount from a calibration file is read once).
        """
        mount = self._mount_poses.get(sensor_name)
        if mount is None:
            mount = self.mount_pose(sensor_name).copy()
            mount.flags.writeable = False
            self._mount_poses[sensor_name] = mount
        return self.train_pose_at(times) @ mount

    @cached_property
    def _mount_poses(self) -> dict[str, np.ndarray]:
        """:meth:`mount_pose` by sensor name, as :meth:`sensor_pose_at` has needed them (read-only)."""
        return {}

    # --- lookups -------------------------------------------------------------------

    @cached_property
    def _ids_by_name(self) -> dict[str, int]:
        return {obj.name: obj.object_id for obj in self.objects}

    def object_id(self, name: str) -> int:
        """Id of the object called ``name``."""
        try:
            return self._ids_by_name[name]
        except KeyError:
            raise KeyError(f"no object named {name!r}; objects: {', '.join(self._ids_by_name)}") from None

    def object(self, name: str) -> SceneObject:
        """The object called ``name``."""
        return self.objects[self.object_id(name)]

    @property
    def reflectivity_by_object(self) -> np.ndarray:
        """Base reflectivity at 905 nm per object id, ndarray of shape (K,) float64."""
        return np.array([obj.material.reflectivity for obj in self.objects], dtype=np.float64)

    @property
    def semantic_class_by_object(self) -> np.ndarray:
        """Semantic class per object id, ndarray of shape (K,) uint8."""
        return np.array([int(obj.semantic_class) for obj in self.objects], dtype=np.uint8)

    @property
    def rgb_by_object(self) -> np.ndarray:
        """Colour per object id as 8-bit sRGB, ndarray of shape (K, 3) uint8."""
        return linear_to_srgb8(np.array([obj.material.rgb_linear for obj in self.objects], dtype=np.float64)
                               .reshape(-1, 3))

    @property
    def mirror_by_object(self) -> np.ndarray:
        """Mirror flag per object id, ndarray of shape (K,) bool."""
        return np.array([obj.material.mirror for obj in self.objects], dtype=bool)

    @property
    def texcoords_by_object(self) -> tuple:
        """Per object id, ``(faces (F, 3), uv (V, 2))`` of a mesh with texture coordinates, else None.

        What :func:`railcert.sensors.optics.reflectivity_at_hits` needs (``texcoords=``)
        to sample image textures at each hit's interpolated ``(u, v)``.
        """
        return tuple(None if obj.uv is None else (obj.faces, obj.uv) for obj in self.objects)

    @property
    def triangle_count(self) -> int:
        return int(sum(len(obj.faces) for obj in self.objects))

    def object_table(self) -> list[dict]:
        """One row per object id: ``object_id``, ``name``, ``kind``, ``semantic_class`` (label),
        ``semantic_class_id``, ``material``, ``reflectivity``, ``moving``, ``vertices``, ``triangles``."""
        return [{"object_id": obj.object_id, "name": obj.name, "kind": obj.kind,
                 "semantic_class": obj.semantic_class.label, "semantic_class_id": int(obj.semantic_class),
                 "material": obj.material.name, "reflectivity": obj.material.reflectivity,
                 "moving": obj.is_moving, "vertices": int(len(obj.vertices)), "triangles": int(len(obj.faces))}
                for obj in self.objects]

    def digest(self) -> str:
        """SHA-256 over every object's id, name, kind, class, material (and texture), vertex/face/uv bytes (hex).

        Two builds of the same case give the same digest in any process; the
        audit manifest can record it.
        """
        sha = hashlib.sha256()
        for obj in self.objects:
            m = obj.material
            sha.update(f"{obj.object_id}|{obj.name}|{obj.kind}|{int(obj.semantic_class)}|{m.name}|{m.reflectivity!r}|"
                       f"{m.rgb_linear!r}|{m.mirror}|{m.emissivity!r}|{m.temperature_k!r}|{obj.is_moving}|"
                       f"{obj.vertices.shape}|{obj.faces.shape}".encode())
            sha.update(np.ascontiguousarray(obj.vertices, dtype="<f8").tobytes())
            sha.update(np.ascontiguousarray(obj.faces, dtype="<i4").tobytes())
            if obj.uv is not None:
                sha.update(np.ascontiguousarray(obj.uv, dtype="<f8").tobytes())
            if m.texture is not None:
                # an image texture by its file's content, not its (machine-dependent) path
                texture = {k: (hashlib.sha256(Path(v).read_bytes()).hexdigest() if k == "file" else v)
                           for k, v in m.texture.items()}
                sha.update(repr(sorted(texture.items())).encode())
        return sha.hexdigest()

    def to_mesh_instances(self) -> list[MeshInstance]:
        """The world as :class:`~railcert.harness.scene.MeshInstance` objects (one per object id), for the engines."""
        return [MeshInstance(object_id=obj.object_id, vertices=obj.vertices, faces=obj.faces, motion=obj.pose_at,
                             geometry_key=obj.geometry_key)
                for obj in self.objects]


# --- building -------------------------------------------------------------------------

def _calibrated_mount(sensor: SensorSpec) -> np.ndarray:
    """``T_train_sensor`` of a camera mounted where its calibration puts it, ndarray of shape (4, 4).

    Read through the camera model's descriptor in the core registry
    (:func:`railcert.harness.sensor_model.find_sensor_model`): its spec carries
    the pose in the calibration's base frame (``mount_in_calibration_frame``,
    16 floats), and the world builder imports no sensor module.

    Raises
    ------
    ValueError
        The sensor's model is not a registered camera (the schema allows
        ``mount_from_calibration`` on ``osdar23:<stream>`` cameras only).
    """
    model = find_sensor_model(sensor.model) if isinstance(sensor.model, str) else None
    if model is None or model.frame_kind != IMAGE:
        raise ValueError(f"sensor {sensor.name!r}: mount_from_calibration needs a calibrated camera model, "
                         f"got {sensor.model!r}")
    return np.array(model.spec_for(sensor).mount_in_calibration_frame, dtype=np.float64).reshape(4, 4)


def _read_only(array: np.ndarray, dtype) -> np.ndarray:
    out = np.ascontiguousarray(array, dtype=dtype)
    if out is array:
        out = out.copy()
    out.flags.writeable = False
    return out


def _stations(alignment: Alignment, s_lo: float, s_hi: float) -> np.ndarray:
    kappa_lo, kappa_hi = alignment.curvature_range_1pm(s_lo, s_hi)
    kappa = max(abs(kappa_lo), abs(kappa_hi))
    step = STATION_M
    if kappa > 0.0:
        step = min(step, math.sqrt(8.0 * _CHORD_TOLERANCE_M / kappa))  # sagitta = step^2 kappa / 8
    n = max(1, math.ceil((s_hi - s_lo) / step - 1e-9))
    return np.linspace(s_lo, s_hi, n + 1)


def _unrandom_parts(spec: WorldSpec, alignment: Alignment, bed: TrackBed, terrain: Terrain, surface: TrackSurface,
                    section_s_m: tuple[float, float], stations: np.ndarray, frames: np.ndarray,
                    toes: tuple[np.ndarray, np.ndarray]) -> tuple[tuple[Part, ...], str]:
    """Ground, sleepers, rails, masts, signals and platforms: the parts no random stream draws for, in id order,
    and their cache key.

    Built once per process for their inputs (:mod:`railcert.harness.world.static_cache`): the key holds the
    track, the trackside, the drawn terrain, the section's stations and sweep frames and the ballast toes the
    ground meets (exact, the roughness leaves them alone), so a hit is what building them would give.
    """
    (s_lo, s_hi), (toe_left, toe_right) = section_s_m, toes
    key = static_key(spec.track, spec.trackside, terrain.kind, terrain.amplitude_m, terrain.wavelength_m,
                     terrain.wave_vectors, terrain.phases, terrain.weights, s_lo, s_hi, stations, frames, toe_left,
                     toe_right)

    def build() -> list[Part]:
        width_left, width_right = _ground_widths(spec, alignment, bed, s_lo, s_hi)
        return [
            build_ground(alignment.heading_rad(stations), toe_left, toe_right, terrain, width_left_m=width_left,
                         width_right_m=width_right),
            build_sleepers(bed, alignment, s_lo, s_hi),
            *build_rails(bed, frames),
            *build_masts(spec.trackside.masts, alignment, surface, s_lo, s_hi),
            *build_signals(spec.trackside.signals, alignment, surface),
            *build_platforms(spec.trackside.platforms, alignment, surface, s_lo, s_hi, STATION_M),
        ]

    return static_parts(key, build), key


def _ballast(track, bed: TrackBed, frames: np.ndarray, shared_rng: np.random.Generator | None,
             own_rng: np.random.Generator) -> tuple[Part, np.ndarray, np.ndarray, str | None]:
    """The ballast, its toes and its cache key (None: drawn from the case's own stream, not cached).

    With ``shared_rng`` (a fresh generator of the campaign's ballast stream) the ballast is built once per
    process for the track, the sweep frames and the generator's state: a hit is the part building it would
    give, and the generator is only drawn from on a miss.
    """
    if shared_rng is None:
        part, toe_left, toe_right = build_ballast(bed, frames, own_rng)
        return part, toe_left, toe_right, None
    key = static_key("ballast", track, frames, shared_rng.bit_generator.state)
    (part,) = static_parts(key, lambda: [build_ballast(bed, frames, shared_rng)[0]])
    grid = part.vertices.reshape(len(frames), -1, 3)  # build_ballast's toes: the outermost columns
    return part, grid[:, 0].copy(), grid[:, -1].copy(), key


def _ground_widths(spec: WorldSpec, alignment: Alignment, bed: TrackBed, s_lo: float, s_hi: float):
    need = GROUND_WIDTH_M
    trackside = spec.trackside
    if trackside.trees is not None:
        need = max(need, trackside.trees.max_lateral_m + 5.0 - bed.toe_lateral_m)
    if trackside.masts is not None:
        need = max(need, abs(trackside.masts.lateral_m) + 5.0 - bed.toe_lateral_m)
    for signal in trackside.signals:
        need = max(need, abs(signal.lateral_m) + 5.0 - bed.toe_lateral_m)
    kappa_lo, kappa_hi = alignment.curvature_range_1pm(s_lo, s_hi)
    # The left side is the inside of left curves (kappa > 0): stay within 80 % of the radius.
    left = need if kappa_hi <= 0.0 else min(need, 0.8 / kappa_hi - bed.toe_lateral_m)
    right = need if kappa_lo >= 0.0 else min(need, 0.8 / -kappa_lo - bed.toe_lateral_m)
    return max(left, 1.0), max(right, 1.0)


#: Materials of the static parts by track bed (``track.bed``, thesis §5.1): grass grows over the ballast
#: of little-used lines; snow covers bed, sleepers and ground, but not the rail heads the trains keep clear.
_BED_MATERIALS = {
    "gravel": {},
    "grass": {"ballast": "grass"},
    "snow": {"ballast": "snow", "sleeper": "snow", "ground": "snow"},
}
_RAIL_HEAD_MATERIALS = {"dry": "rail_head", "wet": "rail_head_wet"}


def _track_material(kind: str, default, track, weather=None):
    """The material of a static part under the track's bed, its rail-head condition and lying snow.

    Snowfall with ``ground_cover`` (``world.weather: {kind: snow, ...}``, the
    default) covers the bed as ``track.bed: snow`` does: the LiDAR's ground
    reflectivity and the camera's view change with it (issue 7).
    """
    if kind == "rail_head":
        return material(_RAIL_HEAD_MATERIALS[track.rail_heads])
    bed = "snow" if weather is not None and weather.kind == "snow" and weather.ground_cover else track.bed
    name = _BED_MATERIALS[bed].get(kind)
    return default if name is None else material(name)


def build_world(spec: WorldSpec, *, rng: np.random.Generator, section_m: float | None = None,
                ballast_rng: np.random.Generator | None = None) -> World:
    """Build the world of one scenario case.

    Parameters
    ----------
    spec : WorldSpec
        The validated case.
    rng : numpy.random.Generator
        The case's world stream; spawned into independent child streams (the
        caller's generator advances by the spawn only).
    ballast_rng : numpy.random.Generator or None
        A fresh generator of the campaign's ballast stream
        (:data:`railcert.harness.expand.BALLAST_STREAM`, as the runner and
        :func:`railcert.harness.scan.build_case_world` pass it): the ballast's
        stone-scale roughness is drawn from it, so every case of a campaign on
        the same track section has the same ballast, and the whole static
        world (ground, ballast, sleepers, rails, trackside) is built once per
        process and carries :attr:`SceneObject.geometry_key`, with which the
        engines keep its acceleration structure (issue 15).  None: the
        roughness is drawn from ``rng``'s first child, and no part has a key.
    section_m : float or None
        Length of track geometry ahead of the train's start; None: 300 m, or
        what is left of the track if that is shorter (at least 1 m).  The
        section also reaches :data:`SECTION_BEHIND_M` behind the start (on the
        straight extension if that is before ``s = 0``).

    Returns
    -------
    World

    Raises
    ------
    ValueError
        Invalid geometry or object fields; messages name the field, the value
        and the allowed set or range.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    track = spec.track
    alignment = Alignment.from_track(track)
    bed = TrackBed.from_track(track)
    start = float(spec.train.start_s_m)
    speed = float(spec.train.speed_mps)
    if not (math.isfinite(start) and math.isfinite(speed)):
        raise ValueError(f"train.start_s_m={spec.train.start_s_m!r}, train.speed_mps={spec.train.speed_mps!r}: "
                         "must be finite")
    if section_m is None:
        remaining = alignment.length_m - start
        section = DEFAULT_SECTION_M if remaining <= 0.0 else max(1.0, min(DEFAULT_SECTION_M, remaining))
    else:
        section = float(section_m)
        if not (math.isfinite(section) and section > 0.0):
            raise ValueError(f"section_m={section_m!r}: must be a positive length in metres")
    s_lo, s_hi = start - SECTION_BEHIND_M, start + section

    own_ballast_rng, terrain_rng, tree_rng, object_rng = rng.spawn(4)
    terrain = Terrain.from_spec(spec.terrain, terrain_rng)
    surface = TrackSurface(alignment, bed, terrain, spec.trackside.platforms)

    stations = _stations(alignment, s_lo, s_hi)
    frames = alignment.frame_at(stations)
    ballast, toe_left, toe_right, ballast_key = _ballast(track, bed, frames, ballast_rng, own_ballast_rng)
    (ground, *fixed), fixed_key = _unrandom_parts(spec, alignment, bed, terrain, surface, (s_lo, s_hi), stations,
                                                  frames, (toe_left, toe_right))
    trees = build_trees(spec.trackside.trees, alignment, surface, s_lo, s_hi, tree_rng)
    parts: list[Part] = [ground, ballast, *fixed, *trees]
    # The static parts' keys, only where the ballast is shared: then they are one static world, the same
    # for every case that has it (a key on the fixed parts alone would split off the ballast per case).
    keys: list[str | None] = [None] * len(parts)
    if ballast_key is not None:
        keys[:2 + len(fixed)] = [f"{fixed_key}#0", ballast_key, *(f"{fixed_key}#{i + 1}" for i in range(len(fixed)))]
    objects: list[SceneObject] = []
    for part, key in zip(parts, keys):
        objects.append(SceneObject(object_id=len(objects), name=part.name, kind=part.kind,
                                   semantic_class=SEMANTIC_CLASS_OF_KIND[part.kind],
                                   vertices=_read_only(part.vertices, np.float64),
                                   faces=_read_only(part.faces, np.int32),
                                   material=_track_material(part.kind, part.material, track, spec.weather),
                                   geometry_key=key))
    object_rngs = object_rng.spawn(len(spec.objects)) if spec.objects else []
    for index, (object_spec, child) in enumerate(zip(spec.objects, object_rngs)):
        built = build_object(object_spec, index=index, alignment=alignment, surface=surface, rng=child,
                             colliders=parts)
        if built.pose_at is None:
            pose = built.initial_pose
            vertices = built.vertices @ pose[:3, :3].T + pose[:3, 3]
        else:
            vertices = built.vertices
        objects.append(SceneObject(object_id=len(objects), name=built.name, kind=built.kind,
                                   semantic_class=SEMANTIC_CLASS_OF_KIND[built.kind],
                                   vertices=_read_only(vertices, np.float64), faces=_read_only(built.faces, np.int32),
                                   material=built.material, pose_at=built.pose_at,
                                   uv=None if built.uv is None else _read_only(built.uv, np.float64)))
    if spec.scene is not None:
        for imported in scene_objects(spec.scene, alignment):
            objects.append(SceneObject(object_id=len(objects), name=imported.name, kind=SCENE_KIND,
                                       semantic_class=imported.semantic_class,
                                       vertices=_read_only(imported.vertices, np.float64),
                                       faces=_read_only(imported.faces, np.int32), material=imported.material,
                                       pose_at=imported.pose_at))
    names = [obj.name for obj in objects]
    if len(set(names)) != len(names):
        duplicate = next(name for name in names if names.count(name) > 1)
        raise ValueError(f"objects: name {duplicate!r} is used twice (names of scenario objects must differ from "
                         "each other and from the static parts: ground, ballast, sleepers, rail_*, mast_*, ...)")
    return World(spec=spec, track=alignment, bed=bed, surface=surface, terrain=terrain, objects=tuple(objects),
                 section_s_m=(s_lo, s_hi), train=TrainTrajectory(alignment, start, speed))
