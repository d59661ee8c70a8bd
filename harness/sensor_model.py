"""Sensor models as descriptors on the one plug-in registry.

A :class:`SensorModel` is everything railcert needs to know of one scenario
sensor model, declared once in the sensor's own folder: the schema fragment
of its options, its data-sheet rates and laser count, the builder of its
frozen spec, its ``simulate`` function, how a frame is sliced in time and
merged, which calibration file it reads, and whether campaigns run obstacle
detectors on its frames.  The scenario schema, the sensor rig
(:mod:`railcert.sensors.rig`), the catalog's model tuples and the runner's
preflight are derived from the registered descriptors.

railcert's own models are entry points of the group ``railcert.sensor_models``
in its ``pyproject.toml`` (``sensors/lidar/models.py``, ``sensors/depth/models.py``,
``sensors/camera/models.py``); a third-party distribution adds a model the
same way (docs/ARCHITECTURE.md, "Recipe: add a sensor").

A model with ``variants`` answers to ``<name>:<variant>`` (``osdar23:rgb_center``).

The functions of a descriptor (``build_spec``, ``simulate``, ``slice_bounds``,
``merge``, ``calibration_file``) may be given as ``"module:function"``
references (:class:`DeferredFunction`), imported on their first call: a
descriptor is loaded whenever a scenario file names its model, so its module
imports only what the schema needs (option fields, data-sheet rates, laser
count), and ``railcert validate`` does not pay for the simulation stack.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping

from railcert.harness.registry import DeferredFunction, Registry, RegistryError

if TYPE_CHECKING:  # annotations only: the scenario package imports this module while it loads
    from railcert.harness.scenario.model import SensorSpec
    from railcert.harness.scenario.schema import Field
    from railcert.harness.scenario.validators import Validator

__all__ = ["SensorModel", "SENSOR_MODELS", "FRAME_KINDS", "POINT_CLOUD", "DEPTH_IMAGE", "IMAGE",
           "find_sensor_model", "sensor_models", "model_names", "VARIANT_SEPARATOR", "DeferredFunction", "RIG_OPTIONS"]

#: What a model's frames are: point clouds (LidarFrame), depth images (DepthFrame), images (CameraFrame).
POINT_CLOUD, DEPTH_IMAGE, IMAGE = "point_cloud", "depth_image", "image"
FRAME_KINDS = (POINT_CLOUD, DEPTH_IMAGE, IMAGE)
#: Between a model's name and its variant in a scenario's model name (``osdar23:rgb_center``).
VARIANT_SEPARATOR = ":"
#: Sensor keys the rig reads (the world builder: where the sensor is, where the detector believes it is), never
#: a model's spec: :meth:`SensorModel.spec_for` leaves them out (:mod:`railcert.harness.scenario.mounts`).
RIG_OPTIONS = ("mount_from_calibration", "detector_mount")
#: The descriptor fields that may name their function as a ``"module:function"`` reference.
_FUNCTION_FIELDS = ("build_spec", "simulate", "simulate_batch", "slice_bounds", "merge", "calibration_file")


@dataclass(frozen=True)
class SensorModel:
    """One scenario sensor model: its schema fragment, data sheet and simulation.

    Attributes
    ----------
    name : str
        The scenario's model name (``velodyne-hdl64e-s2``); with ``variants``, the prefix of
        ``<name>:<variant>``.
    family : str
        Models simulated by the same code (``rotating-lidar``, ``line-lidar``, ``tof``,
        ``structured-light``, ``camera``).
    frame_kind : str
        One of :data:`FRAME_KINDS`.
    build_spec : callable or str
        ``build_spec(options, model, noise) -> spec``: the model's frozen spec from the validated
        options (``rate_hz`` included when the scenario gives it), the scenario's model name and
        whether noise is on.
    options : mapping of str to Field
        Schema fragment: the keys a sensor of this model takes beyond ``model``, ``mount``,
        ``rate_hz`` and ``noise``, with their types, units and ranges.
    validators : tuple of callable
        Record validators of the fragment (:mod:`railcert.harness.scenario.validators`), e.g. a
        calibration file's reader.
    rate_hz : tuple of float
        Data-sheet frame rates in Hz: ``(min, max)``, or three or more discrete rates.
    lasers : int or None
        Lasers (rows) of a LiDAR; None for sensors without lasers.
    variants : tuple of str
        The ``<variant>`` names of ``<name>:<variant>``; empty: the model answers to ``name`` alone.
    variant_what : str
        What messages call a variant (``stream``).
    simulate : callable, str or None
        The family's pure simulation, ``simulate(spec, engine, pose_fn, ...) -> frame``.
    simulate_batch : callable, str or None
        ``simulate_batch(spec, engine, pose_fn, *, scene, requests) -> [frame]``: ``simulate`` of each of
        several whole frames of one sensor instance, byte for byte, in fewer launches (None: ``simulate``
        one by one; :func:`railcert.harness.scan.scan_case_batch`).
    slice_bounds : callable, str or None
        ``slice_bounds(spec, n_slices) -> [(start, stop)]``: a frame's time slices (None: one slice).
    merge : callable, str or None
        Joins the frames of a frame's slices into the frame (None: not sliced).
    calibration_file : callable, str or None
        ``calibration_file(sensor) -> Path``: the file a scenario sensor's model reads (None:
        data-sheet values alone).
    campaign_detects : bool
        Campaigns run the obstacle detectors on this model's frames.
    title : str
        How messages name a sensor of the model (default: ``name``).
    list_order : int
        Where the model is listed among the others in messages and the catalog's views (ties: by name);
        railcert's own are listed by family, as the thesis presents them (§6.3.1-6.3.4, then the cameras).

    Each function field also takes a ``"module:function"`` reference, kept as a
    :class:`DeferredFunction` that imports the module on its first call.
    """

    name: str
    family: str
    frame_kind: str
    build_spec: Callable[..., Any] | str
    options: Mapping[str, Field] = field(default_factory=dict)
    validators: tuple[Validator, ...] = ()
    rate_hz: tuple[float, ...] = (0.1, 60.0)
    lasers: int | None = None
    variants: tuple[str, ...] = ()
    variant_what: str = "variant"
    simulate: Callable[..., Any] | str | None = None
    simulate_batch: Callable[..., Any] | str | None = None
    slice_bounds: Callable[..., Any] | str | None = None
    merge: Callable[..., Any] | str | None = None
    calibration_file: Callable[[SensorSpec], Path] | str | None = None
    campaign_detects: bool = False
    title: str = ""
    list_order: int = 1000

    def __post_init__(self) -> None:
        for name in _FUNCTION_FIELDS:
            value = getattr(self, name)
            if isinstance(value, str):
                object.__setattr__(self, name, DeferredFunction(value, where=f"sensor model {self.name!r}: {name}"))
        if self.frame_kind not in FRAME_KINDS:
            raise ValueError(f"sensor model {self.name!r}: frame_kind={self.frame_kind!r} is not one of "
                             f"{', '.join(FRAME_KINDS)}")
        if len(self.rate_hz) < 2 or (len(self.rate_hz) == 2 and not self.rate_hz[0] < self.rate_hz[1]):
            raise ValueError(f"sensor model {self.name!r}: rate_hz={self.rate_hz!r} is (min, max) with "
                             "min < max, or three or more discrete rates")

    @property
    def what(self) -> str:
        """How messages name the model (its ``title``, else its name)."""
        return self.title or self.name

    def spec_for(self, sensor: SensorSpec) -> Any:
        """The model's frozen spec of a validated scenario sensor (its options but :data:`RIG_OPTIONS`, rate and
        noise)."""
        options = {key: value for key, value in sensor.options.items() if key not in RIG_OPTIONS}
        if sensor.rate_hz is not None:
            options["rate_hz"] = sensor.rate_hz
        return self.build_spec(options, sensor.model, sensor.noise)


#: Every sensor model a scenario may name; the built-ins are entry points of railcert's own pyproject.toml.
SENSOR_MODELS: Registry[SensorModel] = Registry("sensor model", "railcert.sensor_models")

#: scenario model name -> its descriptor, for names already resolved (validation resolves the same names
#: for every case of a campaign, and listing the entry points reads every distribution's metadata)
_RESOLVED: dict[str, SensorModel] = {}


def find_sensor_model(model_name: str) -> SensorModel | None:
    """The descriptor a scenario model name (``kinect-v1``, ``osdar23:rgb_center``) stands for, or None.

    Raises
    ------
    railcert.harness.registry.RegistryError
        The name's entry point is declared but fails to load (named with its distribution).
    """
    found = _RESOLVED.get(model_name)
    if found is not None:
        return found
    if model_name in SENSOR_MODELS:
        found = SENSOR_MODELS.get(model_name)
    else:
        base, separator, variant = model_name.partition(VARIANT_SEPARATOR)
        if separator and base in SENSOR_MODELS and variant in SENSOR_MODELS.get(base).variants:
            found = SENSOR_MODELS.get(base)
    if found is not None:
        _RESOLVED[model_name] = found
    return found


def sensor_models() -> tuple[SensorModel, ...]:
    """Every registered descriptor, in list order (loads every entry point of the group)."""
    return tuple(sorted((SENSOR_MODELS.get(name) for name in SENSOR_MODELS.names()),
                        key=lambda model: (model.list_order, model.name)))


def model_names(*, family: str | None = None, frame_kind: str | None = None,
                campaign_detects: bool | None = None) -> tuple[str, ...]:
    """Names of the registered models without variants that match every given criterion, in list order."""
    return tuple(model.name for model in sensor_models() if not model.variants
                 and (family is None or model.family == family)
                 and (frame_kind is None or model.frame_kind == frame_kind)
                 and (campaign_detects is None or model.campaign_detects == campaign_detects))
