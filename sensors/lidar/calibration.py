"""Velodyne per-laser calibration tables: ROS ``velodyne_pointcloud`` YAML and Velodyne ``db.xml``.

Two equivalent file formats describe the same numbers:

* The ROS YAML of ``ros-drivers/velodyne`` (``velodyne_pointcloud/params/*.yaml``):
  a ``lasers:`` list with ``laser_id``, ``rot_correction``, ``vert_correction``
  (radians), ``dist_correction``, ``dist_correction_x``, ``dist_correction_y``,
  ``vert_offset_correction``, ``horiz_offset_correction``, ``focal_distance``
  (metres), ``focal_slope``, ``min_intensity``, ``max_intensity``,
  ``two_pt_correction_available``; plus ``num_lasers`` and
  ``distance_resolution`` (metres per raw count).
* Velodyne's own ``db.xml`` (a boost-serialisation archive shipped with each
  sensor): the same fields in **degrees and centimetres** (``rotCorrection_``,
  ``vertCorrection_``, ``distCorrection_`` ..., ``distLSB_``), the per-laser
  ``enabled_``, ``minIntensity_`` and ``maxIntensity_`` lists.  The conversion
  is the one of ROS's ``velodyne_pointcloud/scripts/gen_calibration.py``:
  ``math.radians`` for angles, ``* 0.01`` for lengths; disabled lasers are
  skipped.

Both are read into one frozen :class:`VelodyneCalibration` of per-laser arrays
in SI units (radians, metres), sorted by ``laser_id``.  Every error names the
file and the offending field.

How the fields enter the sensor model (see :mod:`railcert.sensors.lidar.velodyne`): the
ROS driver (``velodyne_pointcloud/src/lib/rawdata.cc``, ``RawData::unpack``)
turns a raw range ``d`` of laser ``i`` fired at encoder angle ``a`` into

.. math::

    \\theta = a - rot_i,\\qquad
    p = d\\,(\\cos v_i \\cos\\theta,\\ -\\cos v_i \\sin\\theta,\\ \\sin v_i)
      + vo_i\\,(-\\sin v_i \\cos\\theta,\\ \\sin v_i \\sin\\theta,\\ \\cos v_i)
      + ho_i\\,(\\sin\\theta,\\ \\cos\\theta,\\ 0)

(REP 103 sensor frame) with ``v = vert_correction``, ``vo =
vert_offset_correction``, ``ho = horiz_offset_correction`` and ``d`` the raw
range plus ``dist_correction`` (plus the two-point terms).  The offset terms
are perpendicular to the beam, so they are the beam's **origin** and the first
term its unit **direction**; the distance corrections only undo the raw
range's per-laser offset and are, for a correctly calibrated sensor, inverted
exactly by the driver.  Their spread across lasers is what the thesis uses as
the per-laser bias of eq. 6.2 (§6.3.1.1).
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
import xml.etree.ElementTree as ElementTree
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from railcert.harness.errors import RailcertError

__all__ = [
    "CalibrationError",
    "VelodyneCalibration",
    "load_calibration",
    "read_ros_yaml",
    "read_db_xml",
]

#: Fields of a ``lasers:`` entry in the ROS YAML (all others are rejected).
YAML_LASER_FIELDS = (
    "laser_id",
    "rot_correction",
    "vert_correction",
    "dist_correction",
    "dist_correction_x",
    "dist_correction_y",
    "vert_offset_correction",
    "horiz_offset_correction",
    "focal_distance",
    "focal_slope",
    "min_intensity",
    "max_intensity",
    "two_pt_correction_available",
)
#: Required per-laser YAML fields; the others default as in ROS's ``calibration.cc``
#: (0, ``min_intensity`` 0, ``max_intensity`` 255, ``two_pt_correction_available`` false).
YAML_REQUIRED_FIELDS = ("laser_id", "rot_correction", "vert_correction", "dist_correction")
YAML_TOP_FIELDS = ("lasers", "num_lasers", "distance_resolution")
#: The range of the integer fields (laser ids, intensities are stored as int64).
_INT64_MIN, _INT64_MAX = int(np.iinfo(np.int64).min), int(np.iinfo(np.int64).max)

#: db.xml ``px`` tags -> (calibration attribute, scale to SI).
_XML_PX_FIELDS = {
    "rotCorrection_": ("rot_correction_rad", math.pi / 180.0),
    "vertCorrection_": ("vert_correction_rad", math.pi / 180.0),
    "distCorrection_": ("dist_correction_m", 0.01),
    "distCorrectionX_": ("dist_correction_x_m", 0.01),
    "distCorrectionY_": ("dist_correction_y_m", 0.01),
    "vertOffsetCorrection_": ("vert_offset_correction_m", 0.01),
    "horizOffsetCorrection_": ("horiz_offset_correction_m", 0.01),
    "focalDistance_": ("focal_distance_m", 0.01),
    "focalSlope_": ("focal_slope", 1.0),
}

_FLOAT_FIELDS = (
    "rot_correction_rad",
    "vert_correction_rad",
    "dist_correction_m",
    "dist_correction_x_m",
    "dist_correction_y_m",
    "vert_offset_correction_m",
    "horiz_offset_correction_m",
    "focal_distance_m",
    "focal_slope",
)


class CalibrationError(RailcertError, ValueError):
    """A calibration file is malformed; the message names the file and the field."""


@dataclass(frozen=True, eq=False)
class VelodyneCalibration:
    """Per-laser calibration of a Velodyne sensor, SI units, sorted by laser id.

    Attributes
    ----------
    source : str
        File the table was read from (for provenance and error messages).
    laser_id : ndarray of shape (L,), int64
        ``0 .. L-1``.
    rot_correction_rad : ndarray of shape (L,)
        Horizontal angle subtracted from the encoder angle (ROS
        ``rot_correction``), radians.
    vert_correction_rad : ndarray of shape (L,)
        Elevation of the beam above the sensor's xy plane, radians.
    dist_correction_m, dist_correction_x_m, dist_correction_y_m : ndarray of shape (L,)
        Range offsets added to the raw range (single-point value, and the two-point
        values at the x/y calibration distances), metres.
    vert_offset_correction_m, horiz_offset_correction_m : ndarray of shape (L,)
        Beam-origin offsets perpendicular to the beam, metres.
    focal_distance_m, focal_slope : ndarray of shape (L,)
        Intensity focal correction parameters (not used by the geometry).
    min_intensity, max_intensity : ndarray of shape (L,), int64
        Intensity clamp range.
    two_pt_correction_available : ndarray of shape (L,), bool
    distance_resolution_m : float
        Metres per raw range count (``distance_resolution`` / ``distLSB_``).
    ring : ndarray of shape (L,), int64
        Rank of each laser's vertical angle, 0 = lowest beam (as ROS's
        ``laser_ring``).
    digest : str
        SHA-256 of the numeric content; equality and hashing use it.
    """

    source: str
    laser_id: np.ndarray
    rot_correction_rad: np.ndarray
    vert_correction_rad: np.ndarray
    dist_correction_m: np.ndarray
    dist_correction_x_m: np.ndarray
    dist_correction_y_m: np.ndarray
    vert_offset_correction_m: np.ndarray
    horiz_offset_correction_m: np.ndarray
    focal_distance_m: np.ndarray
    focal_slope: np.ndarray
    min_intensity: np.ndarray
    max_intensity: np.ndarray
    two_pt_correction_available: np.ndarray
    distance_resolution_m: float
    ring: np.ndarray = field(init=False)
    digest: str = field(init=False)

    def __post_init__(self):
        n = np.asarray(self.laser_id).shape[0]
        arrays = {}
        for name in ("laser_id", "min_intensity", "max_intensity"):
            arrays[name] = np.asarray(getattr(self, name), dtype=np.int64)
        for name in _FLOAT_FIELDS:
            arrays[name] = np.asarray(getattr(self, name), dtype=np.float64)
        arrays["two_pt_correction_available"] = np.asarray(self.two_pt_correction_available, dtype=bool)
        for name, value in arrays.items():
            if value.shape != (n,):
                raise CalibrationError(f"{self.source}: field {name!r} has shape {value.shape}, expected ({n},)")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if not np.array_equal(arrays["laser_id"], np.arange(n)):
            raise CalibrationError(
                f"{self.source}: field 'laser_id' must be a permutation of 0..{n - 1}, got {arrays['laser_id'].tolist()}"
            )
        ring = np.empty(n, dtype=np.int64)
        ring[np.argsort(arrays["vert_correction_rad"], kind="stable")] = np.arange(n)
        ring.setflags(write=False)
        object.__setattr__(self, "ring", ring)
        hasher = hashlib.sha256()
        for name in sorted(arrays):
            hasher.update(name.encode())
            hasher.update(np.ascontiguousarray(arrays[name]).tobytes())
        hasher.update(np.float64(self.distance_resolution_m).tobytes())
        object.__setattr__(self, "digest", hasher.hexdigest())

    @property
    def num_lasers(self) -> int:
        """Number of lasers ``L``."""
        return int(self.laser_id.shape[0])

    def dist_correction_sample_std_m(self) -> float:
        """Sample standard deviation (n - 1) of ``dist_correction_m`` across lasers, metres.

        This is the thesis's sigma_bias estimate (§6.3.1.1, Figure 51: "Using this
        information we are able to derive mu and sigma for the Normal distribution").
        """
        if self.num_lasers < 2:
            return 0.0
        return float(np.std(self.dist_correction_m, ddof=1))

    def __eq__(self, other):
        if not isinstance(other, VelodyneCalibration):
            return NotImplemented
        return self.digest == other.digest

    def __hash__(self):
        return hash(self.digest)

    def __repr__(self) -> str:
        return f"VelodyneCalibration(source={self.source!r}, num_lasers={self.num_lasers}, digest={self.digest[:12]})"


def load_calibration(path: str | os.PathLike) -> VelodyneCalibration:
    """Read a ROS YAML (``.yaml``/``.yml``) or Velodyne ``db.xml`` (``.xml``) calibration file.

    Parameters
    ----------
    path : str or Path
        The file; its extension picks the reader (:func:`read_ros_yaml`, :func:`read_db_xml`).

    Returns
    -------
    VelodyneCalibration
        The table in SI units, sorted by laser id, ``source`` the file.

    Raises
    ------
    CalibrationError
        Unknown extension, or any malformed field (the message names file and field).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return read_ros_yaml(path)
    if suffix == ".xml":
        return read_db_xml(path)
    raise CalibrationError(f"{path}: unknown calibration file extension {suffix!r}; allowed: '.yaml', '.yml', '.xml'")


def _number(source, where, value, *, integer: bool = False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        kind = "an integer" if integer else "a number"
        raise CalibrationError(f"{source}: {where} must be {kind}, got {value!r}")
    if integer and not float(value).is_integer():
        raise CalibrationError(f"{source}: {where} must be an integer, got {value!r}")
    if integer and not _INT64_MIN <= value <= _INT64_MAX:
        raise CalibrationError(f"{source}: {where} must be an integer in [{_INT64_MIN}, {_INT64_MAX}], got {value!r}")
    finite = math.isfinite(value) if isinstance(value, float) else abs(value) <= sys.float_info.max
    if not finite:
        raise CalibrationError(f"{source}: {where} must be finite, got {value!r}")
    return int(value) if integer else float(value)


def _unknown_fields(mapping: dict, allowed: tuple[str, ...]) -> list:
    """The keys of ``mapping`` not in ``allowed``, in a stable order whatever their types (YAML keys may be numbers)."""
    return sorted(set(mapping) - set(allowed), key=lambda key: (type(key).__name__, str(key)))


def _parse_file(path: Path, parse: Callable[[Path], Any], language: str,
                parse_error: type[Exception] | tuple[type[Exception], ...]) -> tuple[str, Any]:
    """``(str(path), parse(path))``, every way reading or parsing it can fail reported as a CalibrationError."""
    source = str(path)
    try:
        return source, parse(path)
    except OSError as error:
        raise CalibrationError(f"{source}: cannot read file ({error})") from error
    except UnicodeDecodeError as error:
        raise CalibrationError(f"{source}: not UTF-8 text ({error})") from error
    except RecursionError:
        raise CalibrationError(f"{source}: nested too deeply for a calibration file (not valid {language})") from None
    except parse_error as error:
        raise CalibrationError(f"{source}: not valid {language} ({error})") from error


def read_ros_yaml(path: str | os.PathLike) -> VelodyneCalibration:
    """Read a ``ros-drivers/velodyne`` YAML calibration (radians, metres).

    Parameters
    ----------
    path : str or Path
        A ``velodyne_pointcloud/params`` YAML file (a ``lasers:`` list, module docstring).

    Returns
    -------
    VelodyneCalibration
        Its lasers sorted by ``laser_id``, values as read.

    Notes
    -----
    Defaults for missing optional fields follow ROS's ``calibration.cc``:
    offsets, two-point and focal values 0, ``min_intensity`` 0,
    ``max_intensity`` 255, ``two_pt_correction_available`` false;
    ``distance_resolution`` defaults to 0.002 m.  Unknown keys are rejected.
    """
    source, document = _parse_file(Path(path), lambda p: yaml.safe_load(p.read_text()), "YAML", yaml.YAMLError)
    if not isinstance(document, dict):
        raise CalibrationError(f"{source}: top level must be a mapping with 'lasers', got {type(document).__name__}")
    unknown = _unknown_fields(document, YAML_TOP_FIELDS)
    if unknown:
        raise CalibrationError(f"{source}: unknown top-level field(s) {unknown}; allowed: {list(YAML_TOP_FIELDS)}")
    lasers = document.get("lasers")
    if not isinstance(lasers, list) or not lasers:
        raise CalibrationError(f"{source}: field 'lasers' must be a non-empty list, got {lasers!r:.60}")
    n = len(lasers)
    if "num_lasers" in document:
        num_lasers = _number(source, "field 'num_lasers'", document["num_lasers"], integer=True)
        if num_lasers != n:
            raise CalibrationError(f"{source}: field 'num_lasers' is {num_lasers} but 'lasers' has {n} entries")
    resolution = _number(source, "field 'distance_resolution'", document.get("distance_resolution", 0.002))
    if resolution <= 0:
        raise CalibrationError(f"{source}: field 'distance_resolution' must be > 0, got {resolution!r}")

    columns = {name: np.zeros(n) for name in _FLOAT_FIELDS}
    laser_id = np.empty(n, dtype=np.int64)
    min_intensity = np.zeros(n, dtype=np.int64)
    max_intensity = np.full(n, 255, dtype=np.int64)
    two_pt = np.zeros(n, dtype=bool)
    yaml_to_attr = {
        "rot_correction": "rot_correction_rad",
        "vert_correction": "vert_correction_rad",
        "dist_correction": "dist_correction_m",
        "dist_correction_x": "dist_correction_x_m",
        "dist_correction_y": "dist_correction_y_m",
        "vert_offset_correction": "vert_offset_correction_m",
        "horiz_offset_correction": "horiz_offset_correction_m",
        "focal_distance": "focal_distance_m",
        "focal_slope": "focal_slope",
    }
    for index, entry in enumerate(lasers):
        where = f"lasers[{index}]"
        if not isinstance(entry, dict):
            raise CalibrationError(f"{source}: {where} must be a mapping, got {entry!r:.60}")
        unknown = _unknown_fields(entry, YAML_LASER_FIELDS)
        if unknown:
            raise CalibrationError(f"{source}: {where} has unknown field(s) {unknown}; allowed: {list(YAML_LASER_FIELDS)}")
        for required in YAML_REQUIRED_FIELDS:
            if required not in entry:
                raise CalibrationError(f"{source}: {where} is missing required field {required!r}")
        laser_id[index] = _number(source, f"{where}.laser_id", entry["laser_id"], integer=True)
        for key, attr in yaml_to_attr.items():
            if key in entry:
                columns[attr][index] = _number(source, f"{where}.{key}", entry[key])
        if "min_intensity" in entry:
            min_intensity[index] = _number(source, f"{where}.min_intensity", entry["min_intensity"], integer=True)
        if "max_intensity" in entry:
            max_intensity[index] = _number(source, f"{where}.max_intensity", entry["max_intensity"], integer=True)
        if "two_pt_correction_available" in entry:
            flag = entry["two_pt_correction_available"]
            if not isinstance(flag, bool):
                raise CalibrationError(f"{source}: {where}.two_pt_correction_available must be true or false, got {flag!r}")
            two_pt[index] = flag
    return _build(source, laser_id, columns, min_intensity, max_intensity, two_pt, resolution)


def _build(source, laser_id, columns, min_intensity, max_intensity, two_pt, resolution):
    n = laser_id.shape[0]
    if sorted(laser_id.tolist()) != list(range(n)):
        duplicates = sorted({int(i) for i in laser_id if (laser_id == i).sum() > 1})
        raise CalibrationError(
            f"{source}: field 'laser_id' must be a permutation of 0..{n - 1}"
            + (f"; duplicated ids {duplicates}" if duplicates else f"; got {sorted(laser_id.tolist())}")
        )
    order = np.argsort(laser_id)
    return VelodyneCalibration(
        source=source,
        laser_id=laser_id[order],
        min_intensity=min_intensity[order],
        max_intensity=max_intensity[order],
        two_pt_correction_available=two_pt[order],
        distance_resolution_m=float(resolution),
        **{name: values[order] for name, values in columns.items()},
    )


def _xml_items(source, node, name):
    """Numeric ``<item>`` children of a boost-serialised list (``item_version`` skipped)."""
    values = []
    for child in node:
        if child.tag == "item":
            try:
                values.append(float(child.text))
            except (TypeError, ValueError) as error:
                raise CalibrationError(f"{source}: {name} item {len(values)} is not a number: {child.text!r}") from error
    return values


def read_db_xml(path: str | os.PathLike) -> VelodyneCalibration:
    """Read a Velodyne ``db.xml`` calibration (degrees, centimetres) into SI units.

    Parameters
    ----------
    path : str or Path
        A boost-serialisation archive with a ``DB/points_`` list (module docstring).

    Returns
    -------
    VelodyneCalibration
        The enabled lasers, in radians and metres, sorted by ``id_``.

    Notes
    -----
    Follows ROS's ``gen_calibration.py``: angles through ``math.radians``,
    lengths times 0.01, ``distLSB_`` (cm) to ``distance_resolution_m``, lasers
    whose ``enabled_`` flag is 0 are skipped, and ``two_pt_correction_available``
    is true where both ``distCorrectionX_`` and ``distCorrectionY_`` are nonzero.
    """
    source, root = _parse_file(Path(path), lambda p: ElementTree.parse(p).getroot(), "XML", ElementTree.ParseError)
    db = root.find("DB")
    if db is None:
        raise CalibrationError(f"{source}: missing element 'DB' (expected a Velodyne db.xml boost archive)")
    points = db.find("points_")
    if points is None:
        raise CalibrationError(f"{source}: missing element 'DB/points_'")
    entries = {}
    for item_index, item in enumerate(points.findall("item")):
        px = item.find("px")
        if px is None:
            raise CalibrationError(f"{source}: DB/points_ item {item_index} has no 'px' element")
        record = {}
        for child in px:
            try:
                record[child.tag] = float(child.text)
            except (TypeError, ValueError) as error:
                raise CalibrationError(
                    f"{source}: DB/points_ item {item_index} field {child.tag!r} is not a number: {child.text!r}"
                ) from error
        if "id_" not in record:
            raise CalibrationError(f"{source}: DB/points_ item {item_index} is missing field 'id_'")
        for required in ("rotCorrection_", "vertCorrection_", "distCorrection_"):
            if required not in record:
                raise CalibrationError(f"{source}: DB/points_ item {item_index} is missing field {required!r}")
        laser = int(record["id_"])
        if laser in entries:
            raise CalibrationError(f"{source}: DB/points_ has laser id_ {laser} twice")
        entries[laser] = record
    total = len(entries)
    if total == 0:
        raise CalibrationError(f"{source}: DB/points_ holds no lasers")
    enabled_node = db.find("enabled_")
    enabled = [True] * total if enabled_node is None else [v != 0 for v in _xml_items(source, enabled_node, "DB/enabled_")]
    if len(enabled) < total:
        raise CalibrationError(f"{source}: DB/enabled_ has {len(enabled)} items for {total} lasers")

    def per_laser(tag, default):
        node = db.find(tag)
        if node is None:
            return [default] * total
        values = _xml_items(source, node, f"DB/{tag}")
        if len(values) < total:
            raise CalibrationError(f"{source}: DB/{tag} has {len(values)} items for {total} lasers")
        return values

    min_all = per_laser("minIntensity_", 0)
    max_all = per_laser("maxIntensity_", 255)
    lsb = db.find("distLSB_")
    resolution = 0.002 if lsb is None else _number(source, "DB/distLSB_", float(lsb.text)) * 0.01
    ids = [laser for laser in sorted(entries) if laser < len(enabled) and enabled[laser]]
    n = len(ids)
    if n == 0:
        raise CalibrationError(f"{source}: DB/enabled_ disables every laser")
    if ids != list(range(n)):
        raise CalibrationError(f"{source}: enabled laser ids must be 0..{n - 1}, got {ids}")
    columns = {name: np.zeros(n) for name in _FLOAT_FIELDS}
    for index, laser in enumerate(ids):
        record = entries[laser]
        for tag, (attr, scale) in _XML_PX_FIELDS.items():
            if tag in record:
                columns[attr][index] = record[tag] * scale
    two_pt = (columns["dist_correction_x_m"] != 0) & (columns["dist_correction_y_m"] != 0)
    return _build(
        source,
        np.asarray(ids, dtype=np.int64),
        columns,
        np.asarray([min_all[i] for i in ids], dtype=np.int64),
        np.asarray([max_all[i] for i in ids], dtype=np.int64),
        two_pt,
        resolution,
    )
