"""The depth cameras a scenario names: the SwissRanger SR4000 time-of-flight camera and the Kinect v1.

One :class:`~railcert.harness.sensor_model.SensorModel` per model name,
registered through railcert's ``railcert.sensor_models`` entry points: the
schema fragment of its options (thesis §6.3.3-6.3.4), the data-sheet frame
rate (:data:`railcert.sensors.depth.tof.MODELS`,
:data:`railcert.sensors.depth.kinect.MAX_RATE_HZ`), the spec builder and the
family's ``simulate``.  A depth scan is sliced by frames of its sequence
(:func:`railcert.sensors.depth.frame.frame_slice_bounds`, merged by
:func:`~railcert.sensors.depth.frame.merge_sequences`).
"""

from __future__ import annotations

from typing import Any

from railcert.harness.scenario.schema import Enum, Field, Float, Int
from railcert.harness.sensor_model import DEPTH_IMAGE, SensorModel
from railcert.sensors.depth import kinect, tof
from railcert.sensors.depth.frame import frame_slice_bounds, merge_sequences

__all__ = ["TOF_SR4000", "KINECT_V1", "TOF_OPTIONS", "STRUCTURED_LIGHT_OPTIONS"]

#: Lowest frame rate a depth camera is run at (a scenario's rate_hz), Hz.
_MIN_RATE_HZ = 0.1

#: Options of the time-of-flight camera (thesis §6.3.3; sources in sensors/depth/tof.py).
TOF_OPTIONS = {
    "width_px": Field(Int(min=1, max=4096)),
    "height_px": Field(Int(min=1, max=4096)),
    "fov_h_deg": Field(Float(min=1.0, max=170.0, unit="deg")),
    "fov_v_deg": Field(Float(min=1.0, max=170.0, unit="deg")),
    "modulation_frequency_hz": Field(Float(min=1e5, max=1e9, unit="Hz")),
    "backfolding": Field(Enum(tof.BACKFOLDING_MODES, what="back-folding model")),
    "max_distance_m": Field(Float(min=0.1, max=1000.0, unit="m")),
    "noise_model": Field(Enum(tof.NOISE_MODELS, what="noise model")),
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


def _tof_spec(options: dict[str, Any], model: str, noise: bool) -> tof.TofSpec:
    return tof.TofSpec.from_options(options, model=model, noise=noise)


def _kinect_spec(options: dict[str, Any], model: str, noise: bool) -> kinect.KinectSpec:
    return kinect.KinectSpec.from_options(options, model=model, noise=noise)


TOF_SR4000 = SensorModel(
    name=tof.DEFAULT_MODEL, family="tof", frame_kind=DEPTH_IMAGE, build_spec=_tof_spec, options=TOF_OPTIONS,
    rate_hz=(_MIN_RATE_HZ, tof.MODELS[tof.DEFAULT_MODEL].max_rate_hz),
    simulate=tof.simulate, slice_bounds=frame_slice_bounds, merge=merge_sequences, list_order=30)

KINECT_V1 = SensorModel(
    name=kinect.MODEL, family="structured-light", frame_kind=DEPTH_IMAGE, build_spec=_kinect_spec,
    options=STRUCTURED_LIGHT_OPTIONS, rate_hz=(_MIN_RATE_HZ, kinect.MAX_RATE_HZ),
    simulate=kinect.simulate, slice_bounds=frame_slice_bounds, merge=merge_sequences, list_order=40)
