"""Rotating LiDAR sensor models (thesis §6.3.1) and their output formats.

* :mod:`railcert.sensors.lidar.calibration` -- Velodyne calibration files (ROS YAML, db.xml);
* :mod:`railcert.sensors.lidar.velodyne` -- the Velodyne family model: spec, firing table, simulation,
  time slicing (``simulate(..., sequences=)``, :func:`slice_bounds`, :func:`merge_frames`);
* :mod:`railcert.sensors.lidar.ibeo` -- the Ibeo LUX line LiDAR (time slicing by mirror steps,
  ``simulate(..., steps=)``, ``ibeo.slice_bounds``, merged by the same :func:`merge_frames`);
* :mod:`railcert.sensors.lidar.frame` -- the point record, return kinds, :class:`LidarFrame`;
* :mod:`railcert.sensors.lidar.io` -- PCD, PLY, Parquet and BlenSor EVD writers and readers.
"""

from __future__ import annotations

import importlib
from typing import Any

#: public name -> the submodule that defines it.  Imported on first use: the sensor-model descriptors
#: (``railcert.sensors.lidar.models``) are loaded whenever ``railcert validate`` reads a file naming a
#: LiDAR, and must not pull in the simulation stack (weather, SciPy) that :mod:`.velodyne` imports.
_EXPORTS = {
    "CalibrationError": "calibration", "VelodyneCalibration": "calibration", "load_calibration": "calibration",
    "POINT_DTYPE": "frame", "POINT_FIELDS": "frame", "RETURN_KIND_NAMES": "frame", "LidarFrame": "frame",
    "ObjectEntry": "frame", "ReturnKind": "frame",
    "MODELS": "velodyne_model", "LidarSpecError": "velodyne_model", "VelodyneSpec": "velodyne_model",
    "detected": "velodyne_model", "draw_laser_bias": "velodyne_model", "required_reflectivity": "velodyne_model",
    "velodyne_spec": "velodyne_model",
    "FiringTable": "velodyne_firing", "fire": "velodyne_firing",
    "merge_frames": "merge",
    "simulate": "velodyne", "slice_bounds": "velodyne",
}

__all__ = [
    "CalibrationError",
    "VelodyneCalibration",
    "load_calibration",
    "POINT_DTYPE",
    "POINT_FIELDS",
    "RETURN_KIND_NAMES",
    "LidarFrame",
    "ObjectEntry",
    "ReturnKind",
    "MODELS",
    "FiringTable",
    "LidarSpecError",
    "VelodyneSpec",
    "detected",
    "draw_laser_bias",
    "fire",
    "merge_frames",
    "required_reflectivity",
    "simulate",
    "slice_bounds",
    "velodyne_spec",
]


def __getattr__(name: str) -> Any:
    """The names of ``__all__``, imported from their submodule when first asked for."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
