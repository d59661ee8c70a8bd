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
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from railcert.harness.scenario.model import WeatherSpec

__all__ = ["Scene", "SceneMaterial", "SceneObjectLike", "SceneTrack"]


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
