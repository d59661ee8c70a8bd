"""The steps every range sensor composes its ``simulate`` of (thesis §6.3-§6.4).

rays -> :func:`sensor_poses` -> :func:`cast_rays` (mirrors, §6.3.5) ->
:func:`check_object_ids` -> :func:`hit_reflectivity` (materials and
textures, §6.3.6) -> :func:`weather_model_for` / :func:`apply_weather_to_rays`
(the LiDARs' fog, rain and snow) -> :func:`instance_bias` (eq. 6.2's
per-laser bias) -> the sensor's own noise and frame.

Each step takes the sensor's error type (``error=``), so a caller catches the
sensor's error whatever step refused its input.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from railcert.harness.scene import SceneOptics
from railcert.sensors import optics
from railcert.sensors.engines.base import Engine, Hits
from railcert.sensors.weather import (
    DetectionRule,
    WeatherModel,
    WeatherReturns,
    apply_weather,
    draw_key,
    is_stochastic,
    optics_for,
    weather_model,
)

from .errors import RangeSensorError
from .request import FrameRequest

__all__ = ["sensor_poses", "Cast", "cast_rays", "fused_trace", "fused_hits", "check_object_ids", "hit_reflectivity",
           "instance_bias", "weather_model_for", "apply_weather_to_rays", "mirror_ids_of_returns", "require_generator"]


def sensor_poses(sensor_pose_fn: Callable[[np.ndarray], np.ndarray], times_s: np.ndarray, *,
                 single_ok: bool = False, error: type[Exception] = RangeSensorError) -> np.ndarray:
    """``T_world_sensor`` at ``times_s`` (B,) from the sensor's pose function, checked: ndarray (B, 4, 4) float64.

    With ``single_ok`` a single ``(4, 4)`` is accepted for one time (the ToF camera's documented contract).
    """
    poses = np.asarray(sensor_pose_fn(times_s), dtype=np.float64)
    n = len(times_s)
    if single_ok and n == 1 and poses.shape == (4, 4):
        poses = poses[None]
    if poses.shape != (n, 4, 4):
        raise error(f"sensor_pose_fn(times of shape ({n},)) must return shape ({n}, 4, 4), got {poses.shape}")
    if not np.isfinite(poses).all():
        raise error("sensor_pose_fn returned non-finite poses")
    return poses


@dataclass(frozen=True, eq=False)
class Cast:
    """The rays as cast, through mirrors where the scene has them.

    Attributes
    ----------
    hits : Hits
        Hit of each ray's final segment (the first non-mirror surface, or a miss).
    path_m : ndarray of shape (N,), float32
        Total path length (``hits.t_hit`` without mirrors), ``inf`` on a miss.
    final_origins, final_directions : ndarray of shape (N, 3)
        Each ray's final segment (the rays themselves without mirrors).
    trace : optics.MirrorTrace or None
        The mirror trace (``first_mirror_id``, ``bounces``); None without mirrors.
    """

    hits: Hits
    path_m: np.ndarray
    final_origins: np.ndarray
    final_directions: np.ndarray
    trace: optics.MirrorTrace | None


def cast_rays(engine: Engine, origins: np.ndarray, directions: np.ndarray, times_s: float | np.ndarray, *,
              mirrors: np.ndarray | None, max_bounces: int) -> Cast:
    """Cast unit rays in scan-line order (the engine's unit check and coherence guess skipped), mirrors traced.

    Parameters
    ----------
    origins, directions : ndarray of shape (N, 3), float32
        World rays, unit directions by construction.
    times_s : float or ndarray of shape (N,)
    mirrors : ndarray of shape (K,), bool, or None
        :attr:`SceneOptics.active_mirrors`; None: one plain cast.
    max_bounces : int
        Reflections allowed (:func:`railcert.sensors.optics.trace_with_mirrors`).
    """
    if mirrors is None:
        hits = engine.cast(origins, directions, times_s, check=False, coherent=True)
        return Cast(hits, hits.t_hit, origins, directions, None)
    trace = optics.trace_with_mirrors(engine, origins, directions, times_s, mirror_by_object=mirrors,
                                      max_bounces=max_bounces, coherent=True)
    return Cast(trace.hits, trace.path_length_m.astype(np.float32), trace.final_origins, trace.final_directions,
                trace)


def fused_trace(engine: Engine, scene: SceneOptics | None) -> Any:
    """The engine's fused trace for a frame made in Dr.Jit kernels around it, or None where the frame cannot be.

    The Mitsuba engine's :class:`~railcert.sensors.engines.mitsuba_engine.FusedTrace` (its
    ``fused_trace()``; other engines have none).  Mirrors (several segments per ray) and textured
    reflectivities (looked up at the hit point) take the sensor's numpy path through :func:`cast_rays`,
    and so do object ids outside the scene's tables (that path names the bad id, :func:`check_object_ids`).
    ``scene`` None: a frame that reads no scene tables and follows no mirrors (the depth map), only the hook.
    """
    hook = getattr(engine, "fused_trace", None)
    if hook is None:
        return None
    if scene is None:
        return hook()
    if scene.active_mirrors is not None or optics.has_texture(scene.materials):
        return None
    ids = tuple(engine.object_ids)  # a short tuple of ints: Python's min and max, no numpy call per frame
    if ids and (min(ids) < 0 or max(ids) >= scene.n_objects):
        return None
    return hook()


def fused_hits(engine: Engine, scene: SceneOptics | None) -> Any:
    """:func:`fused_trace` where it lends ``hits``, for the depth sensors that make their rays in the kernel."""
    fused = fused_trace(engine, scene)
    return fused if fused is not None and fused.hits is not None else None


def check_object_ids(object_ids: np.ndarray, k: int, *, misses: bool = False,
                     error: type[Exception] = RangeSensorError) -> None:
    """Every object id the engine reported lies in the scene's tables ``[0, K)`` (``-1``, a miss, with ``misses``)."""
    if not len(object_ids):
        return
    top = int(object_ids.max())
    low = int(object_ids.min())
    if top >= k or (low < 0 and not misses):
        bad = top if top >= k else low
        raise error(f"the engine reported object id {bad}, outside the lookups reflectivity_by_object etc. "
                    f"of length K = {k}")


def hit_reflectivity(cast: Cast, rays: np.ndarray, object_ids: np.ndarray, scene: SceneOptics) -> np.ndarray:
    """Reflectivity at the hit points of ``rays`` (N,) on textured materials (thesis §6.3.6), float32 (N,).

    Sampled on each ray's final segment (after mirrors), with the hits'
    barycentric coordinates for image textures; objects without a texture
    keep ``scene.reflectivity_by_object``.
    """
    points = np.take(cast.final_origins, rays, axis=0) + np.take(cast.hits.t_hit, rays)[:, None] * np.take(
        cast.final_directions, rays, axis=0)
    return optics.reflectivity_at_hits(object_ids, points, scene.materials, table=scene.reflectivity_by_object,
                                       primitive_ids=np.take(cast.hits.primitive_id, rays),
                                       barycentric_uv=np.take(cast.hits.uv, rays, axis=0), texcoords=scene.texcoords)


def require_generator(rng: Any, what: str, *, error: type[Exception] = RangeSensorError) -> np.random.Generator:
    """``rng`` if it is a :class:`numpy.random.Generator`; else the error says ``what`` needs it."""
    if not isinstance(rng, np.random.Generator):
        raise error(f"{what}: rng must be a numpy.random.Generator, got {type(rng).__name__}")
    return rng


def instance_bias(spec: Any, request: FrameRequest, draw: Callable[[Any, np.random.Generator], np.ndarray], *,
                  error: type[Exception] = RangeSensorError) -> np.ndarray:
    """The per-laser bias (L,) m of eq. 6.2 for this frame: the instance's draw, or zeros without noise.

    ``request.laser_bias_m`` (drawn once per sensor instance), else a draw
    ``draw(spec, request.rng_bias)``, else zeros when ``spec.sigma_bias_m`` is 0.
    Checks the frame's noise stream ``request.rng`` too when noise is on.
    """
    n = spec.num_lasers
    if not spec.noise:
        return np.zeros(n)
    require_generator(request.rng, "noise is on", error=error)
    if request.laser_bias_m is not None:
        bias = np.asarray(request.laser_bias_m, dtype=np.float64)
        if bias.shape != (n,):
            raise error(f"laser_bias_m must have shape ({n},), got {bias.shape}")
        return bias
    if request.rng_bias is not None:
        return draw(spec, request.rng_bias)
    if spec.sigma_bias_m == 0.0:
        return np.zeros(n)
    raise error("noise is on and sigma_bias_m > 0: pass laser_bias_m=draw_laser_bias(spec, rng_bias) "
                "(drawn once per sensor instance) or rng_bias=")


def weather_model_for(weather: Any, rng: Any, *, error: type[Exception] = RangeSensorError) -> WeatherModel | None:
    """The :mod:`railcert.sensors.weather` model of ``request.weather`` (None: no weather path), checked against ``rng``."""
    if weather is None:
        return None
    try:
        model = weather_model(weather)
    except ValueError as exc:
        raise error(f"weather: {exc}") from None
    if is_stochastic(model) and not isinstance(rng, np.random.Generator):
        raise error(f"weather {model.kind!r} draws its drops or flakes from rng: rng must be a "
                    f"numpy.random.Generator, got {type(rng).__name__}")
    return model


def apply_weather_to_rays(model: WeatherModel, spec: Any, ranges_m: np.ndarray, reflectivity: np.ndarray,
                          first_position: int, rng: np.random.Generator | None, *, echo: str,
                          ray_ids: np.ndarray | None = None, hard_detected: np.ndarray | None = None,
                          beam_end_m: np.ndarray | None = None) -> WeatherReturns:
    """Run :func:`railcert.sensors.weather.apply_weather` over a LiDAR's rays (N,), in firing order.

    ``ray_ids`` (the rays' firing positions in the full scan: their random
    streams) defaults to ``first_position + arange(N)``.  Rain and snow draw
    the weather key from ``rng`` here, after the caller's noise key.
    """
    key = None
    if is_stochastic(model):
        key = draw_key(rng)  # after the noise key: the stream contract of simulate's rng
        if ray_ids is None:
            ray_ids = first_position + np.arange(len(ranges_m), dtype=np.int64)
    return apply_weather(model, ranges_m=ranges_m, reflectivity=reflectivity, rule=DetectionRule.from_spec(spec),
                         optics=optics_for(spec), ray_ids=ray_ids, key=key, echo=echo, hard_detected=hard_detected,
                         beam_end_m=beam_end_m)


def mirror_ids_of_returns(ids: np.ndarray, hard: np.ndarray | None) -> np.ndarray:
    """First-mirror ids of the returns; -1 for weather returns (``hard`` False), which belong to no surface."""
    return ids if hard is None else np.where(hard, ids, np.int32(-1)).astype(ids.dtype)
