"""The LiDAR sensor models a scenario names: Velodyne rotating LiDARs and the Ibeo LUX.

One :class:`~railcert.harness.sensor_model.SensorModel` per model name,
registered through railcert's ``railcert.sensor_models`` entry points: the
schema fragment of its options (thesis §6.3.1-6.3.2), the data-sheet rates and
laser counts (taken from :data:`railcert.sensors.lidar.velodyne_model.MODELS` and
:data:`railcert.sensors.lidar.ibeo_model.MODELS`), the spec builder, the family's
``simulate``, time slicing and merging.

A descriptor is loaded whenever a scenario file names its model, so this module
imports the schema and the specs' own modules (data sheets, option checks) and
names the simulation as ``"module:function"`` references, imported when a
frame is first simulated (:class:`~railcert.harness.sensor_model.DeferredFunction`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from railcert.harness.errors import RailcertError
from railcert.harness.scenario.model import SensorSpec
from railcert.harness.scenario.mounts import MOUNT_FROM_CALIBRATION
from railcert.harness.scenario.nodes import MapNode
from railcert.harness.scenario.schema import Bool, Checker, Enum, Field, Float, Int, Str, Vector
from railcert.harness.scenario.validators import one_of_numbers, path_exists
from railcert.harness.sensor_model import POINT_CLOUD, SensorModel
from railcert.sensors.lidar import ibeo_model, velodyne_model
from railcert.sensors.lidar.calibration import load_calibration
from railcert.sensors.range.spec import OVERLAP_MODELS

__all__ = ["VELODYNE_HDL64E_S2", "VELODYNE_HDL64E_S3", "VELODYNE_HDL32E", "VELODYNE_VLP16", "IBEO_LUX", "ROTATING_LIDAR_OPTIONS",
           "LINE_LIDAR_OPTIONS"]

#: Options of the rotating Velodyne LiDARs (thesis §6.3.1, eq. 6.1-6.2).
ROTATING_LIDAR_OPTIONS = {
    "calibration_file": Field(Str()),
    "max_range_m": Field(Float(min=1.0, max=500.0, unit="m")),
    "d_lower_m": Field(Float(min=0.0, max=500.0, unit="m")),
    "sigma_ray_m": Field(Float(min=0.0, max=1.0, unit="m")),
    "sigma_bias_m": Field(Float(min=0.0, max=1.0, unit="m")),
    "incidence_cosine": Field(Bool()),
    "simulation_interval_s": Field(Float(min=0.0, max=0.1, min_exclusive=True, unit="s")),
    "sector_deg": Field(Vector(Float(min=-180.0, max=180.0, unit="deg"), 2)),
    # the echo and the receiver in fog, rain and snow (railcert.sensors.weather; VelodyneSpec's docstring)
    "return_mode": Field(Enum(velodyne_model.RETURN_MODES, what="return mode"),
                         doc="strongest, last or dual (default the model's: dual on the HDL-64E S3, else strongest)"),
    "min_range_m": Field(Float(min=0.0, max=10.0, unit="m")),
    # VelodyneSpec.min_range_from_data_sheet: off by default (today's 0 m); no model has a data-sheet value yet
    "min_range_from_data_sheet": Field(Bool(), doc="take min_range_m from the model's data sheet where it has one "
                                                   "(default false)"),
    "overlap_model": Field(Enum(OVERLAP_MODELS, what="overlap model")),
    "mount_from_calibration": MOUNT_FROM_CALIBRATION,
}

#: Options of the Ibeo LUX line LiDAR (thesis §6.3.2; sources in sensors/lidar/ibeo.py).
LINE_LIDAR_OPTIONS = {
    "layers": Field(Int(min=2, max=4), doc="2 (110° field) or 4 (85°)"),
    "angular_resolution_deg": Field(Float(min=0.125, max=0.5, unit="deg", why="Ibeo LUX: 0.125 to 0.5°")),
    "max_range_m": Field(Float(min=1.0, max=500.0, unit="m")),
    "sigma_ray_m": Field(Float(min=0.0, max=1.0, unit="m")),
    "sigma_bias_m": Field(Float(min=0.0, max=1.0, unit="m")),
    "incidence_cosine": Field(Bool()),
    "echo": Field(Enum(ibeo_model.ECHOES, what="echo")),
    "overlap_model": Field(Enum(OVERLAP_MODELS, what="overlap model")),
    "simulation_interval_s": Field(Float(min=0.0, max=0.1, min_exclusive=True, unit="s")),
    "mount_from_calibration": MOUNT_FROM_CALIBRATION,
}

#: Calibration files a Velodyne's ``calibration_file`` may name.
CALIBRATION_SUFFIXES = (".yaml", ".yml", ".xml")
#: Joins the slices of one frame, a Velodyne's and an Ibeo's alike (railcert.sensors.lidar docstring).
_MERGE_FRAMES = "railcert.sensors.lidar.merge:merge_frames"

#: (resolved path, mtime, size) -> why the file is not a Velodyne calibration, or None; validation resolves
#: every combination of a campaign, and each would otherwise parse the same file again
_CALIBRATION_VERDICTS: dict[tuple[str, int, int], str | None] = {}
_calibration_path = path_exists("calibration_file", CALIBRATION_SUFFIXES)


def _calibration_verdict(value: str) -> str | None:
    """Why the run's own reader refuses the calibration file ``value`` (None: it reads it), cached per file."""
    info = os.stat(value)
    key = (os.path.realpath(value), info.st_mtime_ns, info.st_size)
    if key not in _CALIBRATION_VERDICTS:
        try:
            load_calibration(value)
            _CALIBRATION_VERDICTS[key] = None
        except RailcertError as error:  # railcert.sensors.lidar.calibration.CalibrationError
            # the reader names the file first; the issue already points at the field that names it
            _CALIBRATION_VERDICTS[key] = str(error).removeprefix(f"{value}: ")
        except (ValueError, TypeError, RecursionError) as error:
            # the run would crash on the same file (undecodable text, mixed-type keys, deep nesting)
            _CALIBRATION_VERDICTS[key] = f"the reader fails with {type(error).__name__}: {error}"
    return _CALIBRATION_VERDICTS[key]


def _velodyne_calibration(values: dict[str, Any], node: MapNode, path: str, checker: Checker) -> None:
    """``calibration_file`` exists and the run's own reader accepts it (a stray .yaml would fail mid-campaign)."""
    before = len(checker.issues)
    _calibration_path(values, node, path, checker)
    value = values.get("calibration_file")
    # a value that is not an existing file was reported above, or is an unresolved ${name} reported where the
    # parameter is missing (those are silent here): nothing to parse
    if value is None or len(checker.issues) != before or not os.path.isfile(value):
        return
    reason = _calibration_verdict(value)
    if reason is not None:
        checker.bad_value(node.items["calibration_file"], f"{path}.calibration_file",
                          f"is not a Velodyne calibration (ROS YAML or db.xml) that railcert can read: {reason}")


def _sector_order(values: dict[str, Any], node: MapNode, path: str, checker: Checker) -> None:
    sector = values.get("sector_deg")
    if sector is not None and not sector[0] < sector[1]:
        checker.bad_value(node.items["sector_deg"], f"{path}.sector_deg",
                          "is [low, high] in degrees with low < high (0 = straight ahead, positive left)")


def _velodyne_spec(options: dict[str, Any], model: str, noise: bool) -> velodyne_model.VelodyneSpec:
    return velodyne_model.VelodyneSpec.from_options(options, model=model, noise=noise)


def _velodyne_calibration_file(sensor: SensorSpec) -> Path:
    """The scenario's ``calibration_file``, else the model's default table in ``fixtures/velodyne``."""
    path = dict(sensor.options).get("calibration_file")
    if path is not None:
        return Path(path)
    return velodyne_model.CALIBRATION_DIR / velodyne_model.KNOWN_MODELS[sensor.model].calibration_file


def _velodyne(name: str, list_order: int) -> SensorModel:
    data_sheet = velodyne_model.KNOWN_MODELS[name]
    return SensorModel(
        name=name, family="rotating-lidar", frame_kind=POINT_CLOUD, build_spec=_velodyne_spec,
        options=ROTATING_LIDAR_OPTIONS, validators=(_velodyne_calibration, _sector_order),
        rate_hz=data_sheet.rate_range_hz, lasers=data_sheet.num_lasers,
        simulate="railcert.sensors.lidar.velodyne:simulate",
        simulate_batch="railcert.sensors.lidar.velodyne:simulate_batch",
        slice_bounds="railcert.sensors.lidar.velodyne:slice_bounds", merge=_MERGE_FRAMES,
        calibration_file=_velodyne_calibration_file, campaign_detects=True, list_order=list_order)


VELODYNE_HDL64E_S2 = _velodyne("velodyne-hdl64e-s2", 10)
#: Listed after the VLP-16 (list_order 13), the order the catalog, the schema's messages and the docs' lists follow.
VELODYNE_HDL64E_S3 = _velodyne("velodyne-hdl64e-s3", 13)
VELODYNE_HDL32E = _velodyne("velodyne-hdl32e", 11)
VELODYNE_VLP16 = _velodyne("velodyne-vlp16", 12)


def _ibeo_spec(options: dict[str, Any], model: str, noise: bool) -> ibeo_model.IbeoSpec:
    return ibeo_model.IbeoSpec.from_options(options, model=model, noise=noise)


IBEO_LUX = SensorModel(
    name=ibeo_model.MODEL_NAME, family="line-lidar", frame_kind=POINT_CLOUD, build_spec=_ibeo_spec,
    options=LINE_LIDAR_OPTIONS, validators=(one_of_numbers("layers", (2, 4)),),
    rate_hz=ibeo_model.MODELS[ibeo_model.MODEL_NAME].rates_hz,
    lasers=ibeo_model.MODELS[ibeo_model.MODEL_NAME].num_layers,
    simulate="railcert.sensors.lidar.ibeo:simulate", simulate_batch="railcert.sensors.lidar.ibeo:simulate_batch",
    slice_bounds="railcert.sensors.lidar.ibeo:slice_bounds",
    merge=_MERGE_FRAMES, campaign_detects=True, list_order=20)
