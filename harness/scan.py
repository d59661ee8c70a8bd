"""One case, one sensor, one frame: the world built and scanned as ``railcert scan`` does it.

The random streams of a case are named, so adding a sensor or a frame never
shifts another's draws:

* ``world`` -- geometry (ballast roughness, terrain, trees, rocks);
* ``sensor/<name>/bias`` -- a LiDAR's per-laser distance bias, drawn once per
  sensor instance (thesis eq. 6.2);
* ``sensor/<name>/noise@<t>`` -- the per-ray noise of the frame starting at
  ``t`` seconds (for frame ``k`` of a depth camera's frame sequence, ``t`` is
  its time ``start + k / rate_hz``, so the frame is a pure function of the case
  and ``k``);
* ``sensor/<name>/speckle`` -- a structured-light camera's projected pattern.

Sensor failures (``world.failures``, :mod:`railcert.sensors.failures`):
:func:`scan_case_delivered` scans the frame as the detector receives it -- simulated
from the drifted pose, with dead lasers, blinding and interference applied,
and not delivered at all when the sensor is dead or the frame dropped (a
frozen sensor delivers its last good frame again) -- exactly as
``railcert.harness.runner.run_case`` does, and says which failures it applied;
``failures=False`` gives the clean frame.  :func:`scan_case` itself simulates
the clean frame.

Time slicing (thesis §6.5.2): ``scan_case(..., time_slice=(k, n))`` simulates
the ``k``-th of ``n`` slices of the scan interval -- a LiDAR's rotation (its
firing sequences, or the Ibeo's mirror steps) or a depth camera's sequence of
``n_frames`` frames -- and :func:`merge_scan_slices` merges the slices,
computed in any processes or on any hosts, into exactly the single pass.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import weakref
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from railcert.harness.errors import RailcertError
from railcert.harness.expand import Case, ballast_rng
from railcert.harness.fileio import atomic_write_bytes
from railcert.harness.scenario import ScenarioSpec
from railcert.harness.scenario.model import FailureSpec, SensorSpec
from railcert.harness.scene import ObjectEntry, SceneOptics
from railcert.harness.sensor_model import DEPTH_IMAGE, POINT_CLOUD, SensorModel
from railcert.harness.world.world import World, build_world
from railcert.sensors import optics
from railcert.sensors.depth import kinect
from railcert.sensors.depth.frame import DepthFrame, DepthSequence, merge_sequences, simulate_frames
from railcert.sensors.engines import Engine, make_engine
from railcert.sensors.failures import CONTENT_MODES, FailurePlan
from railcert.sensors.lidar import LidarFrame, draw_laser_bias, merge_frames
from railcert.sensors.range import FrameRequest
from railcert.sensors.rig import sensor_model_of

__all__ = ["ScanError", "build_case_world", "scan_case", "scan_case_batch", "merge_scan_slices", "frame_noise_stream",
           "lidar_materials", "scene_optics", "DeliveredScan", "scan_case_delivered", "describe_failure",
           "annotate_scan_outputs", "FAILURES_METADATA_KEY", "check_sliced_scan", "delivered_slices"]

PoseFn = Callable[[np.ndarray], np.ndarray]
#: The family whose sensor instance projects one fixed speckle pattern (``sensor/<name>/speckle``), thesis §6.3.4.
STRUCTURED_LIGHT_FAMILY = "structured-light"


class ScanError(RailcertError, ValueError):
    """A bad time slice or frame count for :func:`scan_case`, or slices that do not merge; the message names it."""


def frame_noise_stream(sensor_name: str, start_time_s: float) -> str:
    """The name of the per-frame noise stream of ``sensor_name``'s frame starting at ``start_time_s`` s."""
    return f"sensor/{sensor_name}/noise@{float(start_time_s)!r}"


def build_case_world(spec: ScenarioSpec, case: Case, *, section_m: float | None = None) -> World:
    """The :class:`~railcert.harness.world.world.World` of a case (geometry from the case's ``world`` stream, the
    ballast from the campaign's: :data:`railcert.harness.expand.BALLAST_STREAM`), as a campaign builds it."""
    resolved = spec.resolve(case.axis_indices)
    return build_world(resolved.world, rng=case.rng("world"), section_m=section_m, ballast_rng=ballast_rng(spec.seed))


def lidar_materials(world: World) -> list | None:
    """Materials whose texture modulates range-sensor reflectivity (thesis §6.3.6), or None for none.

    Only textures a scenario declares (``material: {texture: ...}`` on an
    object) count.  The procedural textures of the built-in ground and ballast
    materials are there for cameras; evaluated on every LiDAR hit they cost
    about five times the whole frame, and the built-in reflectivities are
    rounded library values to begin with.  Mirrors (§6.3.5) need no material
    list: ``world.mirror_by_object`` carries them.
    """
    declared = {obj.name for obj in world.spec.objects if obj.material.texture is not None}
    if not declared:
        return None
    return [obj.material if obj.name in declared or obj.material.texture is None
            else dataclasses.replace(obj.material, texture=None) for obj in world.objects]


#: Per-world inputs of the sensors (the scene's optical table, the instances' draws), computed once
#: per world and dropped with it: a campaign scans one world many times.
_WORLD_LOOKUPS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _read_only(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def _world_lookups(world: World) -> dict[str, Any]:
    """``{"scene": SceneOptics, "draws": {}, "specs": {}}`` of a world, built once (the draws filled by
    :func:`_instance_draw`, the sensors' model specs by :func:`scan_case`)."""
    cached = _WORLD_LOOKUPS.get(world)
    if cached is None:
        table = tuple(ObjectEntry(obj.object_id, obj.name, obj.kind, obj.semantic_class.label)
                      for obj in world.objects)
        materials = lidar_materials(world)
        scene = SceneOptics(
            reflectivity_by_object=_read_only(world.reflectivity_by_object),
            semantic_class_by_object=_read_only(world.semantic_class_by_object),
            rgb_by_object=_read_only(world.rgb_by_object), mirror_by_object=_read_only(world.mirror_by_object),
            object_table=table, materials=materials,
            texcoords=world.texcoords_by_object if optics.has_image_texture(materials) else None)
        cached = {"scene": scene, "draws": {}, "specs": {}}
        _WORLD_LOOKUPS[world] = cached
    return cached


def scene_optics(world: World) -> SceneOptics:
    """The :class:`~railcert.harness.scene.SceneOptics` the range sensors look a world's hits up in (built once)."""
    return _world_lookups(world)["scene"]


def _instance_draw(lookups: dict[str, Any], case: Case, sensor_name: str, what: str, model: Any) -> Any:
    """A sensor instance's fixed draw (a LiDAR's laser bias, a structured-light pattern), once per case and sensor.

    A pure function of the case's seed and the stream ``sensor/<name>/<what>``, so caching it changes nothing.
    """
    key = (case.seed, sensor_name, what)
    draw = lookups["draws"].get(key)
    if draw is None:
        rng = case.rng(f"sensor/{sensor_name}/{what}")
        draw = kinect.draw_speckle_map(model, rng) if what == "speckle" else _read_only(draw_laser_bias(model, rng))
        lookups["draws"][key] = draw
    return draw


def _range_model(sensor: Any) -> SensorModel:
    """The registered descriptor of a scenario sensor that :func:`scan_case` simulates (a point cloud or depth image).

    Raises
    ------
    ScanError
        The model's frames are neither point clouds nor depth images (a camera: ``railcert render``).
    railcert.sensors.rig.SensorNotSimulated
        The model is not registered.
    """
    descriptor = sensor_model_of(sensor)
    if descriptor.frame_kind not in (POINT_CLOUD, DEPTH_IMAGE) or descriptor.simulate is None:
        raise ScanError(f"sensor {sensor.name!r}: model {sensor.model!r} gives frames of kind "
                        f"{descriptor.frame_kind!r}; scan_case simulates range sensors ({POINT_CLOUD}, "
                        f"{DEPTH_IMAGE}): render a camera with railcert render")
    return descriptor


def _slice_of(time_slice: tuple[int, int] | None, bounds: Callable[[int], list[tuple[int, int]]],
              ) -> tuple[int, int] | None:
    """The scan units ``(first, last)`` of the ``k``-th of ``n`` slices ``time_slice = (k, n)``; None: the whole scan."""
    if time_slice is None:
        return None
    try:
        k, n = time_slice
    except (TypeError, ValueError):
        raise ScanError(f"time_slice={time_slice!r}: must be (k, n), the k-th (0-based) of n slices") from None
    slices = bounds(n)  # checks n against the scan's units, naming them
    if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < len(slices):
        raise ScanError(f"time_slice={time_slice!r}: k must be an int in [0, {len(slices) - 1}]")
    return slices[k]


def scan_case(spec: ScenarioSpec, case: Case, sensor_name: str, *, time_s: float = 0.0, engine: Engine | None = None,
              engine_name: str | None = None, world: World | None = None, time_slice: tuple[int, int] | None = None,
              n_frames: int = 1, pose_wrapper: Callable[[PoseFn], PoseFn] | None = None,
              ) -> LidarFrame | DepthFrame | DepthSequence:
    """Simulate the frame of ``sensor_name`` that starts at ``time_s`` in ``case`` (or a slice, or a sequence).

    Parameters
    ----------
    engine, engine_name : optional
        A built engine for ``world`` (reused across frames), or the name of the
        one to build (None: the default engine).
    world : optional
        The case's world, if already built.
    time_slice : (int, int), optional
        ``(k, n)``: the ``k``-th (0-based) of ``n`` contiguous slices of the
        scan interval (module docstring): a LiDAR's firing sequences
        (:func:`railcert.sensors.lidar.velodyne.slice_bounds`) or mirror steps
        (:func:`railcert.sensors.lidar.ibeo.slice_bounds`), a depth camera's frames
        (:func:`railcert.sensors.depth.frame.frame_slice_bounds`).
    n_frames : int
        Depth cameras: frames in the scan interval, at the sensor's
        ``rate_hz`` from ``time_s``.  LiDARs scan one rotation (1 only).
    pose_wrapper : callable, optional
        ``pose_wrapper(pose_fn) -> pose_fn``: the pose the sensor is simulated
        with, e.g. a drifting mount
        (:meth:`railcert.sensors.failures.FailurePlan.wrap_pose_fn`).

    Returns
    -------
    railcert.sensors.lidar.LidarFrame
        For rotating and line LiDARs (a slice frame with ``time_slice``).
    railcert.sensors.depth.frame.DepthFrame
        For depth cameras, one frame (``n_frames == 1``, no ``time_slice``).
    railcert.sensors.depth.frame.DepthSequence
        For depth cameras otherwise: frames ``first .. last - 1`` of the sequence.

    Raises
    ------
    RailcertError
        A bad ``time_slice`` or ``n_frames`` (:class:`ScanError`, or the sensor's
        own error for a slice count the scan cannot be split into); the
        message names the value and the allowed range.
    """
    sensor = _Scanned.of(spec, case, sensor_name, world, engine, engine_name, pose_wrapper)
    descriptor, model, engine, pose, world = sensor.descriptor, sensor.model, sensor.engine, sensor.pose, sensor.world
    lookups = sensor.lookups
    lidar = descriptor.frame_kind == POINT_CLOUD
    _check_n_frames(n_frames, lidar, sensor_name, sensor.spec.model)
    if lidar:
        request = sensor.request(time_s, part=_slice_of(time_slice, lambda n: descriptor.slice_bounds(model, n)))
        return descriptor.simulate(model, engine, pose, scene=lookups["scene"], request=request)
    request = sensor.request(time_s)
    if n_frames == 1 and time_slice is None:
        return descriptor.simulate(model, engine, pose, scene=lookups["scene"], request=request)
    # a depth camera is sliced by the frames of its sequence: slice_bounds(n_frames, n_slices)
    frames = _slice_of(time_slice, lambda n: descriptor.slice_bounds(n_frames, n))
    return simulate_frames(descriptor.simulate, model, engine, pose, scene=lookups["scene"], request=request,
                           n_frames=n_frames, frames=frames,
                           rng_for_frame=lambda k, t: case.rng(frame_noise_stream(sensor_name, t)))


def _check_n_frames(n_frames: Any, lidar: bool, sensor_name: str, model: str) -> None:
    if isinstance(n_frames, bool) or not isinstance(n_frames, int) or n_frames < 1 or (lidar and n_frames != 1):
        raise ScanError(f"n_frames={n_frames!r}: must be an int >= 1 for a depth camera and 1 for a LiDAR "
                        f"(sensor {sensor_name!r} is a {model})")


def scan_case_batch(spec: ScenarioSpec, case: Case, sensor_name: str, *, times_s: Sequence[float],
                    engine: Engine | None = None, engine_name: str | None = None, world: World | None = None,
                    pose_wrapper: Callable[[PoseFn], PoseFn] | None = None) -> list[LidarFrame | DepthFrame]:
    """:func:`scan_case` of the frames of ``sensor_name`` that start at each of ``times_s``, byte for byte.

    Where the sensor model simulates several frames at once (:attr:`SensorModel.simulate_batch
    <railcert.harness.sensor_model.SensorModel>`: the Velodynes' fused frames, one launch for all), it gets
    them together; otherwise each frame is simulated on its own.  Each frame has its own noise stream
    (``sensor/<name>/noise@<t>``), so a frame is the same in any batch (issue 15: an open-loop case's frames
    are known before the detector sees the first).  A batch evaluates every frame's block poses in one call
    of the pose function (:func:`railcert.sensors.lidar.scan.begin_scans`), so a ``pose_wrapper``'s pose
    function (:func:`scan_case`) must give each time's pose from that time alone, as the failure plans'
    drift does.

    Returns
    -------
    list of LidarFrame or DepthFrame
        In the order of ``times_s``.
    """
    sensor = _Scanned.of(spec, case, sensor_name, world, engine, engine_name, pose_wrapper)
    descriptor, scene = sensor.descriptor, sensor.lookups["scene"]
    requests = [sensor.request(t) for t in times_s]
    if descriptor.simulate_batch is not None and len(requests) > 1:
        return list(descriptor.simulate_batch(sensor.model, sensor.engine, sensor.pose, scene=scene,
                                              requests=requests))
    return [descriptor.simulate(sensor.model, sensor.engine, sensor.pose, scene=scene, request=request)
            for request in requests]


def _sensor_spec(lookups: dict[str, Any], sensor_name: str, descriptor: SensorModel, sensor: SensorSpec) -> Any:
    """The sensor's model spec (``descriptor.spec_for``), built and validated once per world and sensor: a
    frame's fixed cost (issue 15)."""
    model = lookups["specs"].get(sensor_name)
    if model is None:
        model = lookups["specs"][sensor_name] = descriptor.spec_for(sensor)
    return model


@dataclass(frozen=True, eq=False)
class _Scanned:
    """What :func:`scan_case` and :func:`scan_case_batch` scan: a case's sensor with its model, engine and pose."""

    world: World
    case: Case
    name: str
    spec: SensorSpec
    descriptor: SensorModel
    model: Any
    engine: Engine
    pose: PoseFn
    lookups: dict[str, Any]

    @classmethod
    def of(cls, spec: ScenarioSpec, case: Case, sensor_name: str, world: World | None, engine: Engine | None,
           engine_name: str | None, pose_wrapper: Callable[[PoseFn], PoseFn] | None) -> "_Scanned":
        if world is None:
            world = build_case_world(spec, case)
        sensor = world.spec.sensor(sensor_name)
        descriptor = _range_model(sensor)  # the sensor-model registry: simulate, slice_bounds
        lookups = _world_lookups(world)
        model = _sensor_spec(lookups, sensor_name, descriptor, sensor)
        if engine is None:
            engine = make_engine(engine_name, world.to_mesh_instances())

        def pose(times: np.ndarray) -> np.ndarray:
            return world.sensor_pose_at(sensor_name, times)

        if pose_wrapper is not None:
            pose = pose_wrapper(pose)
        return cls(world, case, sensor_name, sensor, descriptor, model, engine, pose, lookups)

    def request(self, time_s: float, part: tuple[int, int] | None = None) -> FrameRequest:
        """The frame's request: its noise stream and slice ``part`` (a LiDAR's scan units); for a LiDAR also the
        weather and the instance's bias, for a structured-light camera the instance's pattern.  Made in one
        construction (a frame's serial set-up, issue 15: each ``dataclasses.replace`` is another)."""
        world, case, name, model = self.world, self.case, self.name, self.model
        rng = case.rng(frame_noise_stream(name, time_s))
        if self.descriptor.frame_kind == POINT_CLOUD:
            # world.weather acts on every LiDAR return (railcert.sensors.weather): extinction, fog backscatter,
            # drops, flakes
            return FrameRequest(
                start_time_s=time_s, rng=rng, part=part,
                weather=world.spec.weather if world.spec.weather.kind != "clear" else None,
                laser_bias_m=_instance_draw(self.lookups, case, name, "bias", model) if model.noise else None)
        if self.descriptor.family == STRUCTURED_LIGHT_FAMILY:
            # the projected pattern belongs to the sensor instance: one map for all its frames
            return FrameRequest(start_time_s=time_s, rng=rng, part=part,
                                speckle_map=_instance_draw(self.lookups, case, name, "speckle", model))
        return FrameRequest(start_time_s=time_s, rng=rng, part=part)


def merge_scan_slices(parts: Iterable[LidarFrame | DepthSequence]) -> LidarFrame | DepthSequence:
    """Merge the slices of one scan interval from :func:`scan_case` (``time_slice=(k, n)``, any order).

    LiDAR frames merge with :func:`railcert.sensors.lidar.velodyne.merge_frames` (the
    Ibeo's too), depth-camera sequences with
    :func:`railcert.sensors.depth.frame.merge_sequences`; the result equals the single
    pass byte for byte.
    """
    parts = list(parts)
    if parts and all(isinstance(p, LidarFrame) for p in parts):
        return merge_frames(parts)
    if parts and all(isinstance(p, DepthSequence) for p in parts):
        return merge_sequences(parts)
    kinds = sorted({type(p).__name__ for p in parts}) or ["nothing"]
    raise ScanError(f"merge_scan_slices: the slices must be all LidarFrame or all DepthSequence, got "
                    f"{', '.join(kinds)}")


# --- the frame the detector receives: world.failures applied ------------------------------------

#: Where the output files of ``railcert scan`` record the failures applied (Parquet schema metadata key,
#: PLY ``comment`` and PCD ``#`` header lines, or the ``<file>.failures.json`` beside other formats).
FAILURES_METADATA_KEY = "railcert.failures"


def describe_failure(failure: FailureSpec) -> str:
    """One failure entry in words: ``"roof_lidar lasers_dead lasers=[0, 31] from 0 s for 2 s"``."""
    options = " ".join(f"{key}={list(value) if isinstance(value, tuple) else value!r}"
                       for key, value in failure.options.items())
    window = f"from {failure.start_s:g} s" + (f" for {failure.duration_s:g} s" if math.isfinite(failure.duration_s)
                                               else "")
    return " ".join(part for part in (failure.sensor, failure.mode, options, window) if part)


@dataclass(frozen=True)
class DeliveredScan:
    """What :func:`scan_case_delivered` found: the frame the detector receives and the failures behind it."""

    frame: Any                     #: LidarFrame or DepthFrame as delivered; None when nothing is delivered
    sensor: str
    time_s: float                  #: start of the scanned frame
    completed_at_s: float          #: when the sensor completes it (a LiDAR: one rotation later)
    applied: tuple[str, ...]       #: :func:`describe_failure` of each entry that acts on this frame
    inactive: tuple[str, ...]      #: the sensor's other entries (not active for this frame)
    failures: bool                 #: False: scanned with failures=False (--no-failures), the clean frame
    delivered_at_s: float | None = None  #: when the detector receives it (latency), None: not delivered
    repeated_from_s: float | None = None  #: a frozen sensor: start of the last good frame delivered again

    @property
    def delivered(self) -> bool:
        return self.frame is not None

    def note(self) -> str:
        """The one line ``railcert scan`` prints on stderr."""
        where = f"sensor {self.sensor}, frame at t = {self.time_s:g} s"
        if not self.failures:
            ignored = "; ".join(self.applied + self.inactive)
            return (f"failures: not applied (--no-failures), the clean frame ({where}); world.failures for this "
                    f"sensor: {ignored or 'none'}")
        if not self.applied:
            return f"failures: none applied ({where}){self._inactive_text()}"
        if self.frame is None:
            return (f"failures applied: {'; '.join(self.applied)} ({where}): the detector receives no frame, nothing "
                    f"is written; --no-failures writes the clean frame{self._inactive_text()}")
        extra = []
        if self.repeated_from_s is not None:
            extra.append(f"the frame of t = {self.repeated_from_s:g} s delivered again")
        if self.delivered_at_s is not None and self.delivered_at_s > self.completed_at_s:
            extra.append(f"delivered at t = {self.delivered_at_s:g} s")
        return (f"failures applied: {'; '.join(self.applied)} ({where}"
                f"{''.join(', ' + text for text in extra)}){self._inactive_text()}")

    def _inactive_text(self) -> str:
        return f"; not active for this frame: {'; '.join(self.inactive)}" if self.inactive else ""

    def metadata(self) -> dict:
        """What the output files record (JSON-ready; see :data:`FAILURES_METADATA_KEY`)."""
        return {"sensor": self.sensor, "frame_time_s": self.time_s, "failures_applied": list(self.applied),
                "failures_not_active": list(self.inactive), "failures_ignored": not self.failures,
                "delivered": self.delivered, "delivered_at_s": self.delivered_at_s,
                "repeated_from_s": self.repeated_from_s}


def _acts_on(failure, start_s: float, completed_s: float) -> bool:
    """Whether an entry acts on the frame: content modes anywhere in its interval, others at its completion."""
    if failure.mode in CONTENT_MODES:
        return failure.start_s <= completed_s and start_s < failure.end_s
    return failure.active_at(completed_s)


def _frame_failures(world: World, sensor_name: str,
                    time_s: float) -> tuple[FailurePlan, float, Callable[[float], float], dict[str, Any]]:
    """The sensor's failure plan, its frame period, its frames' completion time (of a start time), and the
    :class:`DeliveredScan` fields of the frame starting at ``time_s`` that do not depend on its content (the
    failures that act on it)."""
    plan = FailurePlan.for_sensor(world.spec, sensor_name)
    lidar = _range_model(world.spec.sensor(sensor_name)).frame_kind == POINT_CLOUD
    period = 1.0 / float(plan.model_spec.rate_hz)

    def completion(start: float) -> float:
        return start + period if lidar else start

    start = float(time_s)
    completed = completion(start)
    applied = tuple(describe_failure(f) for f in plan.failures if _acts_on(f, start, completed))
    inactive = tuple(describe_failure(f) for f in plan.failures if not _acts_on(f, start, completed))
    return plan, period, completion, dict(sensor=sensor_name, time_s=start, completed_at_s=completed,
                                          applied=applied, inactive=inactive)


def _clean_only(sensor_name: str, applied: tuple[str, ...]) -> ScanError:
    return ScanError(f"sensor {sensor_name!r}: failures ({'; '.join(applied)}) act on whole frames; a time slice "
                     "or a sequence of frames is scanned clean only (failures=False, railcert scan --no-failures)")


def check_sliced_scan(world: World, sensor_name: str, n_slices: int, *, time_s: float = 0.0, n_frames: int = 1,
                      failures: bool = True) -> None:
    """Refuse, before any slice is simulated, what :func:`scan_case_delivered` would refuse for each slice of
    ``n_slices`` (``time_slice=(k, n_slices)``): ``n_frames`` other than 1 for a LiDAR, a slice count the scan
    cannot be split into (the sensor's own ``slice_bounds`` message, naming the allowed range), or with
    ``failures`` a failure that acts on the frame (failures act on whole frames).

    Raises
    ------
    RailcertError
        :class:`ScanError`, or the sensor's own error for the slice count.
    """
    sensor = world.spec.sensor(sensor_name)
    descriptor = _range_model(sensor)
    _check_n_frames(n_frames, descriptor.frame_kind == POINT_CLOUD, sensor_name, sensor.model)
    if isinstance(n_slices, bool) or not isinstance(n_slices, int) or n_slices < 1:
        raise ScanError(f"n_slices={n_slices!r}: must be an int >= 1")
    model = _sensor_spec(_world_lookups(world), sensor_name, descriptor, sensor)
    if descriptor.frame_kind == POINT_CLOUD:
        descriptor.slice_bounds(model, n_slices)
    else:
        descriptor.slice_bounds(n_frames, n_slices)
    applied = _frame_failures(world, sensor_name, time_s)[3]["applied"]
    if failures and applied:
        raise _clean_only(sensor_name, applied)


def delivered_slices(parts: Iterable[DeliveredScan]) -> DeliveredScan:
    """The :class:`DeliveredScan` of a whole scan interval from those of its slices (:func:`scan_case_delivered`
    with ``time_slice=(k, n)`` for every k, any order): the slices' frames merged (:func:`merge_scan_slices`),
    which is exactly the single pass, and the slices' common fields, which are the single pass's.

    Raises
    ------
    ScanError
        The parts are not slices of one scan (their sensor, start, failures or delivery differ).
    """
    parts = list(parts)
    if not parts:
        raise ScanError("delivered_slices: no slices")
    first = parts[0]
    common = [dataclasses.replace(part, frame=None) for part in parts]
    if any(other != common[0] for other in common[1:]):
        raise ScanError("delivered_slices: the slices are not of one scan (sensor, start time, failures or delivery "
                        "differ)")
    return dataclasses.replace(first, frame=merge_scan_slices(part.frame for part in parts))


def scan_case_delivered(spec: ScenarioSpec, case: Case, sensor_name: str, *, time_s: float = 0.0,
                        failures: bool = True, engine: Engine | None = None, engine_name: str | None = None,
                        world: World | None = None, time_slice: tuple[int, int] | None = None,
                        n_frames: int = 1) -> DeliveredScan:
    """The frame of ``sensor_name`` starting at ``time_s`` as the detector receives it, with ``world.failures``.

    The failures act as in a campaign (``railcert.harness.runner.run_case``):
    the plan of the sensor (:meth:`railcert.sensors.failures.FailurePlan.for_sensor`)
    wraps the pose the frame is simulated with (``extrinsic_drift``),
    transforms the frame (``lasers_dead``, ``blinded``, ``interference``, with
    the frame's failure stream ``plan.frame_rng(case.seed, time_s)``) and
    decides its delivery at the completion time (``time_s`` plus one rotation
    for a LiDAR, ``time_s`` for a depth camera): ``dead`` and a dropped frame
    deliver nothing, ``latency`` delivers later, ``frozen`` delivers the last
    good frame -- the latest earlier frame of the sensor's rate that was
    neither dead nor frozen, simulated with its own failures.

    Parameters
    ----------
    failures : bool, keyword-only
        False: the clean frame (:func:`scan_case`), the failures only listed.
    engine, engine_name, world, time_slice, n_frames
        As :func:`scan_case`.  A time slice or a depth-camera sequence is
        scanned clean only: the failure plan acts on whole frames.

    Raises
    ------
    ScanError
        ``time_slice`` or ``n_frames > 1`` with failures to apply; the message says to use ``failures=False``.
    RailcertError
        What :func:`scan_case` and the failure plan raise.
    """
    if world is None:
        world = build_case_world(spec, case)
    plan, period, completion, common = _frame_failures(world, sensor_name, time_s)
    start, completed, applied = common["time_s"], common["completed_at_s"], common["applied"]
    if not failures or not applied:
        frame = scan_case(spec, case, sensor_name, time_s=start, engine=engine, engine_name=engine_name, world=world,
                          time_slice=time_slice, n_frames=n_frames)
        return DeliveredScan(frame=frame, failures=failures, delivered_at_s=completed, **common)
    if time_slice is not None or n_frames != 1:
        raise _clean_only(sensor_name, applied)
    if engine is None:
        engine = make_engine(engine_name, world.to_mesh_instances())

    def simulated(frame_start: float):
        frame = scan_case(spec, case, sensor_name, time_s=frame_start, engine=engine, world=world,
                          pose_wrapper=plan.wrap_pose_fn)
        return frame, plan.frame_rng(case.seed, frame_start)

    repeated_from = None
    if plan.needs_simulation(completed):
        frame, rng = simulated(start)
        deliveries = plan.deliver(frame, completed, rng)
    else:
        if plan.active("frozen", completed):
            # the last good frame: the latest earlier frame at the sensor's rate that was neither dead nor frozen
            steps = int(math.floor(start / period + 1e-9))
            for k in range(1, steps + 1):
                earlier = start - k * period
                if plan.needs_simulation(completion(earlier)):
                    good, good_rng = simulated(earlier)
                    plan.deliver(good, completion(earlier), good_rng)
                    repeated_from = earlier
                    break
        deliveries = plan.deliver(None, completed, plan.frame_rng(case.seed, start))
    if not deliveries:
        return DeliveredScan(frame=None, failures=True, **common)
    (delivery,) = deliveries
    return DeliveredScan(frame=delivery.frame, failures=True, delivered_at_s=float(delivery.time_s),
                         repeated_from_s=repeated_from if delivery.repeated else None, **common)


def annotate_scan_outputs(paths: Iterable[str | os.PathLike[str]], scan: DeliveredScan) -> list[Path]:
    """Record :meth:`DeliveredScan.metadata` in the files ``railcert scan`` wrote; returns the sidecars written.

    Parquet: schema metadata key :data:`FAILURES_METADATA_KEY` (JSON), beside
    ``railcert.lidar_frame``.  PLY: a ``comment railcert.failures <JSON>``
    header line; PCD: a ``# railcert.failures <JSON>`` line after the first
    (PCD headers allow ``#`` comments).  Any other format (EVD, PNG, NPZ): a
    ``<file>.failures.json`` beside it.  Files are replaced atomically.
    """
    text = json.dumps(scan.metadata(), sort_keys=True, ensure_ascii=True, allow_nan=False)
    sidecars = []
    for path in map(Path, paths):
        suffix = path.suffix.lower()
        if suffix == ".parquet":
            import pyarrow.parquet as pq  # optional heavy dependency: only for Parquet output

            table = pq.read_table(path)
            metadata = dict(table.schema.metadata or {})
            metadata[FAILURES_METADATA_KEY.encode("ascii")] = text.encode("ascii")
            sink = io.BytesIO()
            pq.write_table(table.replace_schema_metadata(metadata), sink, compression="zstd")
            atomic_write_bytes(path, sink.getvalue())
        elif suffix in (".ply", ".pcd"):
            data = path.read_bytes()
            first_end = data.index(b"\n") + 1
            line = (f"comment {FAILURES_METADATA_KEY} {text}\n" if suffix == ".ply"
                    else f"# {FAILURES_METADATA_KEY} {text}\n").encode("ascii")
            if suffix == ".ply":
                # after "ply" and the format line: PLY comments come after the format line
                first_end = data.index(b"\n", first_end) + 1
            atomic_write_bytes(path, data[:first_end] + line + data[first_end:])
        else:
            sidecar = path.with_name(path.name + ".failures.json")
            atomic_write_bytes(sidecar, (text + "\n").encode("ascii"))
            sidecars.append(sidecar)
    return sidecars
