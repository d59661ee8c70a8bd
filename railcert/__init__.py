"""railcert: scenario tests and certification evidence for obstacle detection on autonomous trains.

The public face is small; everything else is reached through the layer
packages (``railcert.harness``, ``railcert.sensors``, ``railcert.detectors``,
``railcert.reports``), see ``docs/ARCHITECTURE.md``::

    import railcert
    spec = railcert.load_scenario("scenarios/person_on_track.yaml")
    for case in railcert.expand(spec):
        world = spec.resolve(case.axis_indices).world

Names are imported on first use, so ``import railcert`` (and ``railcert
--version``) stays cheap.
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the registry module is core, but importing it here would cost every start-up
    from railcert.harness.registry import Registry

__version__ = "0.1.0"

#: numpy's dispatch targets beyond AVX2, as ``NPY_DISABLE_CPU_FEATURES`` names them (numpy >= 2.4).
#: numpy reads the variable once, when it is imported; setting it here, before railcert imports numpy,
#: makes this process run numpy's AVX2 kernels on an AVX-512 host too, so results have the same bytes
#: on both (the determinism contract, ``railcert.harness.determinism``).  A value the environment
#: already sets is kept.
NUMPY_AVX512_TARGETS = ("X86_V4", "AVX512_ICL", "AVX512_SPR")
if "numpy" not in sys.modules:
    os.environ.setdefault("NPY_DISABLE_CPU_FEATURES", " ".join(NUMPY_AVX512_TARGETS))

#: public name -> module that defines it
_EXPORTS = {
    # load, expand, run
    "load_scenario": "railcert.harness.scenario",
    "expand": "railcert.harness.expand",
    "resolve_case": "railcert.harness.expand",
    "run_campaign": "railcert.harness.campaign",
    "stream_rng": "railcert.harness.expand",
    # the spec types
    "ScenarioSpec": "railcert.harness.scenario",
    "Case": "railcert.harness.expand",
    "ResolvedCase": "railcert.harness.expand",
    "WorldSpec": "railcert.harness.scenario.model",
    "SensorSpec": "railcert.harness.scenario.model",
    "WeatherSpec": "railcert.harness.scenario.model",
    # the frame types
    "LidarFrame": "railcert.sensors.lidar.frame",
    "DepthFrame": "railcert.sensors.depth.frame",
    "CameraFrame": "railcert.sensors.camera.frame",
    "Detection": "railcert.detectors.api",
    # the errors
    "ExpansionError": "railcert.harness.errors",
    "IncludeError": "railcert.harness.errors",
    "Issue": "railcert.harness.errors",
    "Loc": "railcert.harness.errors",
    "ParameterError": "railcert.harness.errors",
    "RailcertError": "railcert.harness.errors",
    "ScenarioError": "railcert.harness.errors",
    "ScenarioSyntaxError": "railcert.harness.errors",
    "SchemaError": "railcert.harness.errors",
}

#: plug-in kind -> "module:registry" (docs/ARCHITECTURE.md, "Plug-ins: one registry")
PLUGIN_REGISTRIES = {
    "detector": "railcert.detectors.api:DETECTORS",
    "track_detector": "railcert.detectors.track:TRACK_DETECTORS",
    "policy": "railcert.harness.loop.policy:POLICIES",
    "sensor_model": "railcert.harness.sensor_model:SENSOR_MODELS",
    "weather_kind": "railcert.harness.weather_kind:WEATHER_KINDS",
    "engine": "railcert.sensors.engines:ENGINES",
    "executor": "railcert.harness.executors:EXECUTORS",
    "report_section": "railcert.reports.sections:REPORT_SECTIONS",
}

__all__ = sorted([*_EXPORTS, "register", "registry"]) + ["__version__"]


def registry(kind: str) -> Registry[Any]:
    """The plug-in registry of ``kind`` (a key of :data:`PLUGIN_REGISTRIES`).

    Raises
    ------
    ValueError
        Unknown kind; the message lists the kinds.
    """
    target = PLUGIN_REGISTRIES.get(kind)
    if target is None:
        raise ValueError(f"kind={kind!r} is not a plug-in kind; kinds: {', '.join(PLUGIN_REGISTRIES)}")
    module, _, attribute = target.partition(":")
    return getattr(importlib.import_module(module), attribute)


def register(kind: str, name: str, obj: object = None) -> object:
    """Register a plug-in in code: ``railcert.register("detector", "mine", detect)`` (or as a decorator).

    Plug-ins registered in code exist in this process only; ``railcert run`` runs its cases in worker
    processes, which find plug-ins through their distribution's entry points (the recipes in
    ``docs/ARCHITECTURE.md``).
    """
    return registry(kind).register(name, obj)


def __getattr__(name: str) -> object:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'railcert' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
