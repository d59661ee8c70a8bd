"""The depth cameras a scenario names: the SwissRanger SR4000 time-of-flight camera and the Kinect v1.

One :class:`~railcert.harness.sensor_model.SensorModel` per model name,
registered through railcert's ``railcert.sensor_models`` entry points: the
schema fragment of its options (thesis §6.3.3-6.3.4), the data-sheet frame
rate (:data:`railcert.sensors.depth.tof_model.MODELS`,
:data:`railcert.sensors.depth.kinect_model.MAX_RATE_HZ`), the spec builder and the
family's ``simulate``.  A depth scan is sliced by frames of its sequence
(:func:`railcert.sensors.depth.frame.frame_slice_bounds`, merged by
:func:`~railcert.sensors.depth.frame.merge_sequences`).

A descriptor is loaded whenever a scenario file names its model, so this module
imports the schema and the specs' own modules (data sheets, option checks) and
names the simulation as ``"module:function"`` references, imported when a
frame is first simulated (:class:`~railcert.harness.sensor_model.DeferredFunction`).
"""

from __future__ import annotations

from typing import Any

from railcert.harness.scenario.schema import Enum, Field, Float, Int
from railcert.harness.sensor_model import DEPTH_IMAGE, SensorModel
from railcert.sensors.depth import kinect_model, tof_model

__all__ = ["TOF_SR4000", "KINECT_V1", "TOF_OPTIONS", "STRUCTURED_LIGHT_OPTIONS"]

#: Lowest frame rate a depth camera is run at (a scenario's rate_hz), Hz.
_MIN_RATE_HZ = 0.1
#: A depth scan's frames: sliced and merged by frames of its sequence, whatever the camera.
_SLICE_BOUNDS = "railcert.sensors.depth.frame:frame_slice_bounds"
_MERGE = "railcert.sensors.depth.frame:merge_sequences"

#: Options of the time-of-flight camera (thesis §6.3.3; sources in sensors/depth/tof.py).
TOF_OPTIONS = {
    "width_px": Field(Int(min=1, max=4096)),
    "height_px": Field(Int(min=1, max=4096)),
    "fov_h_deg": Field(Float(min=1.0, max=170.0, unit="deg")),
    "fov_v_deg": Field(Float(min=1.0, max=170.0, unit="deg")),
    "modulation_frequency_hz": Field(Float(min=1e5, max=1e9, unit="Hz")),
    "backfolding": Field(Enum(tof_model.BACKFOLDING_MODES, what="back-folding model")),
    "max_distance_m": Field(Float(min=0.1, max=1000.0, unit="m")),
    "noise_model": Field(Enum(tof_model.NOISE_MODELS, what="noise model")),
    "sigma_m": Field(Float(min=0.0, max=1.0, unit="m")),
    "amplitude_threshold": Field(Float(min=0.0, max=1.0)),
}

#: Options of the structured-light camera (thesis §6.3.4; sources in sensors/depth/kinect.py).
STRUCTURED_LIGHT_OPTIONS = {
    "baseline_m": Field(Float(min=0.01, max=1.0, unit="m")),
    "disparity_step_px": Field(Float(min=0.0, max=1.0, min_exclusive=True, unit="px")),
    "min_distance_m": Field(Float(min=0.0, max=100.0, unit="m")),
    "max_distance_m": Field(Float(min=0.1, max=100.0, unit="m")),
    "window_px": Field(Int(min=1, max=31)),
    "fill_radius_px": Field(Float(min=0.0, max=50.0, unit="px")),
    "sigma_disparity_px": Field(Float(min=0.0, max=10.0, unit="px")),
}


def _tof_spec(options: dict[str, Any], model: str, noise: bool) -> tof_model.TofSpec:
    return tof_model.TofSpec.from_options(options, model=model, noise=noise)


def _kinect_spec(options: dict[str, Any], model: str, noise: bool) -> kinect_model.KinectSpec:
    return kinect_model.KinectSpec.from_options(options, model=model, noise=noise)


TOF_SR4000 = SensorModel(
    name=tof_model.DEFAULT_MODEL, family="tof", frame_kind=DEPTH_IMAGE, build_spec=_tof_spec, options=TOF_OPTIONS,
    rate_hz=(_MIN_RATE_HZ, tof_model.MODELS[tof_model.DEFAULT_MODEL].max_rate_hz),
    simulate="railcert.sensors.depth.tof:simulate", slice_bounds=_SLICE_BOUNDS, merge=_MERGE, list_order=30)

KINECT_V1 = SensorModel(
    name=kinect_model.MODEL, family="structured-light", frame_kind=DEPTH_IMAGE, build_spec=_kinect_spec,
    options=STRUCTURED_LIGHT_OPTIONS, rate_hz=(_MIN_RATE_HZ, kinect_model.MAX_RATE_HZ),
    simulate="railcert.sensors.depth.kinect:simulate", slice_bounds=_SLICE_BOUNDS, merge=_MERGE, list_order=40)
