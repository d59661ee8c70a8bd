"""The one declaration of every result column: name, Arrow type, unit, description, and where it shows.

``results.parquet`` (:func:`railcert.harness.runner.result_row`, one row per
case), ``cases.parquet`` and ``timings.parquet`` are written through the
schemas built here (:func:`result_schema`, :func:`cases_schema`,
:func:`timings_schema`, :func:`table_from_rows`), so a column has the same
Arrow type in every run -- a bool column with nulls stays bool, a column that
is all null has its declared type, never Arrow ``null`` -- and every Parquet
field carries its ``description`` (and ``unit``) as field metadata.  The
report (:mod:`railcert.reports.evidence`) and :mod:`railcert.results` read
the kinds and units from here.

results.parquet holds the columns some case of the run wrote (the campaign
passes ``all_columns=False``): ``railcert verify`` compares it column by
column with the case records, and the report tells a closed-loop or track
run by its columns.  :func:`railcert.results.load` gives every fixed column
(:func:`complete_schema`), those the run lacks typed and all null.

Fixed columns are :data:`COLUMNS`.  Pattern columns are declared once each
and instantiated per campaign:

* per requirement ``req_<ID>`` (bool), ``outcome_<ID>`` and ``cause_<ID>``
  (dictionary-encoded strings of :data:`railcert.harness.outcomes.OUTCOMES`
  and :data:`~railcert.harness.outcomes.CAUSES`): :data:`REQUIREMENT_PATTERNS`;
* per sensor of a fusion detector ``<metric>_by_<sensor>`` for the metrics of
  :data:`SENSOR_METRICS`, typed like the metric;
* one column per scenario parameter, typed from its values (the default and
  every axis level), with the unit its name ends in (:data:`NAME_UNITS`).

``outputs`` of a column names the files and documents that show it:
``results.parquet``, ``cases.parquet``, ``timings.parquet``, ``report``
(report.html / report.pdf) and ``junit`` (junit.xml).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Iterable, Mapping, Sequence

import pyarrow as pa

from railcert.harness import outcomes
from railcert.harness.catalog import WEATHER_KINDS
from railcert.harness.errors import RailcertError

if TYPE_CHECKING:  # annotations only: not imported at run time
    from railcert.harness.scenario.loader import ScenarioSpec

__all__ = [
    "Column", "ColumnPattern", "ResultSchemaError", "COLUMNS", "CONDITION_COLUMNS", "TRACK_COLUMNS", "LOOP_COLUMNS",
    "DETECTOR_MOUNT_COLUMNS",
    "LOOP_OUTCOMES", "SENSOR_METRICS", "REQUIREMENT_PATTERNS", "SENSOR_PATTERNS", "TIMING_COLUMNS", "CASE_COLUMNS",
    "NAME_UNITS", "ENUM_TYPE", "unit_of_name", "column", "find_column", "is_result_column", "kind_of",
    "requirement_columns", "sensor_columns", "parameter_column", "parameter_columns", "result_schema", "cases_schema",
    "timings_schema", "table_from_rows", "field_of", "complete_schema", "conform", "REUSED_FROM",
]

#: Arrow type of every enum column (outcomes, causes, weather kinds, return kinds ...): few distinct strings in
#: many rows, stored as a dictionary whose values are the declared categories in their declared order.
ENUM_TYPE = pa.dictionary(pa.int32(), pa.string())

RESULTS, CASES, TIMINGS, REPORT, JUNIT = "results.parquet", "cases.parquet", "timings.parquet", "report", "junit"

#: Unit of a parameter whose name ends in the key (the project spells units in names).
NAME_UNITS = {"_m": "m", "_s": "s", "_kmh": "km/h", "_mps": "m/s", "_mps2": "m/s^2", "_mps3": "m/s^3",
              "_deg": "deg", "_rad": "rad", "_mm_h": "mm/h", "_hz": "Hz", "_kg": "kg", "_pct": "%"}

#: Values of the closed loop's ``outcome`` column (:class:`railcert.harness.loop.master.LoopResult`).
LOOP_OUTCOMES = ("stopped", "collision", "running")


class ResultSchemaError(RailcertError):
    """A row holds a column the schema does not declare, or a value its declared type cannot hold."""


@dataclass(frozen=True)
class Column:
    """One declared column.

    Attributes
    ----------
    name : str
    arrow_type : pyarrow.DataType
        The type in every Parquet file that has the column.
    unit : str or None
        Physical unit (``"m"``, ``"s"``, ``"km/h"``); None for counts, flags, text and ratios.
    description : str
        What the value means, written into the Parquet field metadata.
    outputs : tuple of str
        Files and documents that show it (module docstring).
    categories : tuple of str or None
        The declared values of an enum column (``arrow_type`` :data:`ENUM_TYPE`), in their order.
    """

    name: str
    arrow_type: pa.DataType
    unit: str | None
    description: str
    outputs: tuple[str, ...]
    categories: tuple[str, ...] | None = None

    def field(self) -> pa.Field:
        """The Arrow field, with ``description``, ``unit`` (when it has one), ``outputs`` and ``categories`` (an
        enum's) as field metadata."""
        metadata = {b"description": self.description.encode("utf-8")}
        if self.unit is not None:
            metadata[b"unit"] = self.unit.encode("utf-8")
        if self.outputs:
            metadata[b"outputs"] = json.dumps(list(self.outputs)).encode("utf-8")
        if self.categories is not None:
            metadata[b"categories"] = json.dumps(list(self.categories)).encode("utf-8")
        return pa.field(self.name, self.arrow_type, nullable=True, metadata=metadata)


@dataclass(frozen=True)
class ColumnPattern:
    """A family of columns named ``prefix + key + suffix`` (``req_<ID>``, ``detected_by_<sensor>``)."""

    prefix: str
    suffix: str
    arrow_type: pa.DataType
    unit: str | None
    description: str  #: with ``{key}`` where the requirement or sensor goes
    outputs: tuple[str, ...]
    categories: tuple[str, ...] | None = None

    def column(self, key: str) -> Column:
        return Column(f"{self.prefix}{key}{self.suffix}", self.arrow_type, self.unit,
                      self.description.format(key=key), self.outputs, self.categories)

    def key_of(self, name: str) -> str | None:
        """The requirement or sensor a column name is of, or None if the name is not of this pattern."""
        long_enough = len(name) > len(self.prefix) + len(self.suffix)
        if long_enough and name.startswith(self.prefix) and name.endswith(self.suffix):
            return name[len(self.prefix):len(name) - len(self.suffix)]
        return None


def _c(name, arrow_type, unit, description, outputs=(RESULTS,), categories=None) -> Column:
    return Column(name, arrow_type, unit, description, tuple(outputs), categories)


_R, _RR, _RRJ = (RESULTS,), (RESULTS, REPORT), (RESULTS, REPORT, JUNIT)
_STR, _BOOL, _INT, _F64 = pa.string(), pa.bool_(), pa.int64(), pa.float64()

#: Result columns that say under which weather and failures a case ran (see README, "Results").
CONDITION_COLUMNS = ("weather_kind", "weather_visibility_m", "weather_rain_mm_h", "weather_snow_mm_h",
                     "failure_modes")
#: Result columns of camera track detection (see README, "Results").
TRACK_COLUMNS = ("track_frames", "track_found_frames", "track_error_distances_m", "track_error_m",
                 "track_error_max_m_at_40", "passed_detected_track", "verdict_changed_by_track")
#: Result columns of a closed-loop case (see README, "Closed loop").
LOOP_COLUMNS = ("stopped", "stop_margin_m", "impact_speed_kmh", "outcome", "detection_to_standstill_s",
                "emergency_brakes", "unnecessary_stops", "can_frames")

_HEAD = (
    _c("case_id", _STR, None, "Case id: hash of the case's parameters and repeat (railcert.harness.expand)", _RRJ),
    _c("campaign", _STR, None, "Campaign name of the scenario file", _RR),
    _c("scenario", _STR, None, "Scenario file the case was expanded from", _RR),
    _c("repeat", _INT, None, "Repeat index of the case (0-based)", _RR),
    _c("seed", _INT, None, "63-bit seed of the case (SeedSequence of the campaign seed and the case id)", _RR),
)
_PASSED = (_c("passed", _BOOL, None, "Every applicable requirement held; null when the case crashed", _RRJ),)
_METRICS = (
    _c("obstacle_in_clearance", _BOOL, None,
       "An object was inside the clearance (under the scenario's clearance test) at some LiDAR frame; null: crashed",
       _RR),
    _c("obstacle_in_clearance_swept", _BOOL, None,
       "An obstacle was inside the swept clearance envelope at some frame; null: crashed", _RR),
    _c("obstacle_in_clearance_birdseye", _BOOL, None,
       "An obstacle was inside the bird's-eye clearance at some frame; null: crashed", _RR),
    _c("detected", _BOOL, None, "The detector reported an obstacle in the clearance; null: crashed", _RR),
    _c("first_detection_m", _F64, "m",
       "Along-track distance from the train to the obstacle's nearest point at its first detection; null: never",
       _RR),
    _c("first_detection_s", _F64, "s", "Case time of the first detection; null: never detected", _R),
    _c("braking_point_m", _F64, "m",
       "Stopping distance of the train at its speed (the braking point ahead); null without a brake model", _RR),
    _c("false_alarms", _INT, None, "Alarms that matched no obstacle in the clearance, summed over the frames", _RR),
    _c("known_objects", _INT, None, "Detections the detector labelled known_object, summed over the frames", _RR),
    _c("point_precision", _F64, None,
       "Fraction of the points of alarms that belong to an obstacle in the clearance; null: no point marked", _R),
    _c("point_recall", _F64, None,
       "Fraction of the obstacles' points that alarms marked; null: no obstacle point was returned", _R),
    _c("frames", _INT, None, "Detector steps of the case (deliveries of LiDAR frames the detector ran on)", _R),
    _c("duration_s", _F64, "s", "Simulated duration of the case", _R),
    _c("first_visible_m", _F64, "m",
       "Distance ahead at which the obstacle first had min_visible_points ground-truth returns; null: never", _RR),
    _c("first_visible_s", _F64, "s", "Case time at which the obstacle first was visible; null: never", _R),
    _c("error", _STR, None, "Traceback of a crashed case; null when it ran to its end", _RRJ),
)
_CONDITIONS = (
    _c("weather_kind", ENUM_TYPE, None, "Weather of the case (railcert.sensors.weather)", _RR, WEATHER_KINDS),
    _c("weather_visibility_m", _F64, "m", "Meteorological visibility of fog; null without fog", _RR),
    _c("weather_rain_mm_h", _F64, "mm/h", "Rain rate; null without rain", _RR),
    _c("weather_snow_mm_h", _F64, "mm/h", "Snowfall rate (water equivalent); null without snow", _RR),
    _c("failure_modes", _STR, None,
       "Sensor failures of the case ('<sensor> <mode> [from <t> s]', '; '-separated), 'none' without", _RR),
)
#: Result columns of a case whose detector believes another mount than the true one (``detector_mount``,
#: railcert.harness.scenario.mounts); only a case with one writes them.
DETECTOR_MOUNT_COLUMNS = ("detector_mount_sensor", "detector_mount_error_x_m", "detector_mount_error_y_m",
                          "detector_mount_error_z_m", "detector_mount_error_roll_deg", "detector_mount_error_pitch_deg",
                          "detector_mount_error_yaw_deg")
_DETECTOR_MOUNT = (
    _c("detector_mount_sensor", _STR, None,
       "The sensor whose detector believes another mount than its true one (detector_mount; the first in file order)",
       _RR),
    *(_c(name, _F64, unit_of, f"Believed minus true mount of that sensor: {name.split('_error_')[1]}", _RR)
      for name, unit_of in zip(DETECTOR_MOUNT_COLUMNS[1:], ("m", "m", "m", "deg", "deg", "deg"))),
)
_TRACK = (
    _c("track_frames", _INT, None, "Camera frames of track detection; null without world.track_detection", _RR),
    _c("track_found_frames", _INT, None, "Camera frames in which the track detector found the track", _RR),
    _c("track_error_distances_m", pa.list_(_F64), "m",
       "Distances ahead at which the detected track's lateral error is measured", _RR),
    _c("track_error_m", pa.list_(pa.list_(_F64)), "m",
       "Per camera frame, the detected track's lateral error at each distance (null: not reached)", _RR),
    _c("track_error_max_m_at_40", _F64, "m",
       "Largest lateral error of the detected track 40 m ahead over the frames; null: not measured in every frame",
       _R),
    _c("passed_detected_track", _BOOL, None,
       "Every applicable requirement held with the clearance drawn around the detected track (clearance_track both)",
       _R),
    _c("verdict_changed_by_track", _BOOL, None,
       "A requirement's verdict differs between the map's and the detected track (clearance_track both)", _RR),
)
_LOOP = (
    _c("stopped", _BOOL, None, "Closed loop: the train came to a standstill without a collision", _RR),
    _c("stop_margin_m", _F64, "m", "Closed loop: distance left to the obstacle at standstill; null: no stop", _RR),
    _c("impact_speed_kmh", _F64, "km/h", "Closed loop: speed when the train's front reached the obstacle", _RR),
    _c("outcome", ENUM_TYPE, None, "Closed loop: how the case ended", _RR, LOOP_OUTCOMES),
    _c("detection_to_standstill_s", _F64, "s", "Closed loop: time from the first detection to standstill", _RR),
    _c("emergency_brakes", _INT, None, "Closed loop: emergency brake commands sent over CANopen", _RR),
    _c("unnecessary_stops", _INT, None, "Closed loop: stops without an obstacle in the clearance", _RR),
    _c("can_frames", _INT, None, "Closed loop: CAN frames on the bus", _RR),
)
_TAIL = (_c("replay", _STR, None, "The railcert run command that replays this case alone", _RRJ),)
#: A case taken from the history instead of simulated (``railcert run --history``, railcert.harness.history.reuse):
#: the id of the run that simulated it.  Only a run that re-used a case has the column (after ``replay``).
REUSED_FROM = _c("reused_from", _STR, None,
                 "Id of the run that simulated this case when it was taken from the history (railcert run --history) "
                 "instead of simulated again; null: simulated in this run", _R)

#: Every fixed column of results.parquet, in the order the file has them (the parameters follow ``seed``, the
#: requirement columns ``passed``, the per-sensor columns precede ``replay``).
COLUMNS: tuple[Column, ...] = _HEAD + _PASSED + _METRICS + _CONDITIONS + _DETECTOR_MOUNT + _TRACK + _LOOP + _TAIL
_BY_NAME = {c.name: c for c in COLUMNS}
assert tuple(c.name for c in _CONDITIONS) == CONDITION_COLUMNS and tuple(c.name for c in _TRACK) == TRACK_COLUMNS \
    and tuple(c.name for c in _LOOP) == LOOP_COLUMNS and tuple(c.name for c in _DETECTOR_MOUNT) == DETECTOR_MOUNT_COLUMNS

#: Per-requirement columns (:mod:`railcert.harness.outcomes`).
REQUIREMENT_PATTERNS = (
    ColumnPattern("req_", "", _BOOL, None, "Verdict of requirement {key}; null where it does not apply or crashed",
                  _RRJ),
    ColumnPattern("outcome_", "", ENUM_TYPE, None, "Outcome of requirement {key} in this case", _RRJ,
                  outcomes.OUTCOMES),
    ColumnPattern("cause_", "", ENUM_TYPE, None, "Why requirement {key} failed; null unless it failed", _RRJ,
                  outcomes.CAUSES),
)
#: Metrics a fusion detector reports per sensor (``<metric>_by_<sensor>``, typed like the metric).
SENSOR_METRICS = ("detected", "first_detection_m", "false_alarms")
SENSOR_PATTERNS = tuple(
    ColumnPattern(f"{metric}_by_", "", _BY_NAME[metric].arrow_type, _BY_NAME[metric].unit,
                  f"{_BY_NAME[metric].description.split(';')[0]}, by sensor {{key}} alone (fusion detector)"
                  + ("; null without an obstacle in the clearance" if metric == "detected" else ""), _RR)
    for metric in SENSOR_METRICS)

#: Columns of timings.parquet besides ``case_id``: wall-clock seconds per stage (not reproducible).
TIMING_COLUMNS: tuple[Column, ...] = tuple(_c(name, _F64, "s", text, (TIMINGS,)) for name, text in (
    ("total_s", "Wall-clock time of the case in its worker, to its verdict (its figures after it: figures_s)"),
    ("world_s", "Building the world, the engine and the detector"),
    ("simulate_s", "Simulating LiDAR frames"),
    ("detect_s", "Running the detector"),
    ("evaluate_s", "Scoring detections against the ground truth"),
    ("camera_s", "Rendering camera frames and detecting the track"),
    ("loop_s", "The closed loop (FMU, CANopen, policy)"),
    ("record_s", "Recording a closed-loop case to MCAP and ASC"),
    ("figures_s", "Drawing a failed case's bird's-eye figures in its worker, after total_s"),
))
#: Fixed columns of cases.parquet (the parameters follow).
CASE_COLUMNS: tuple[Column, ...] = (
    _c("case_id", _STR, None, _BY_NAME["case_id"].description, (CASES,)),
    _c("repeat", _INT, None, _BY_NAME["repeat"].description, (CASES,)),
    _c("seed", _INT, None, _BY_NAME["seed"].description, (CASES,)),
    _c("requirements", pa.list_(_STR), None, "Ids of the requirements the case lists", (CASES,)),
)


def column(name: str) -> Column:
    """The fixed result column ``name`` (KeyError if it is none)."""
    return _BY_NAME[name]


def find_column(name: str) -> Column | None:
    """The declared result column ``name``: fixed, per requirement or per sensor; None for anything else
    (a scenario parameter)."""
    if name in _BY_NAME:
        return _BY_NAME[name]
    if name == REUSED_FROM.name:
        return REUSED_FROM
    for pattern in SENSOR_PATTERNS + REQUIREMENT_PATTERNS:
        key = pattern.key_of(name)
        if key is not None:
            return pattern.column(key)
    return None


def is_result_column(name: str) -> bool:
    """Whether ``name`` is a runner output rather than a scenario parameter."""
    return find_column(name) is not None


def kind_of(arrow_type: pa.DataType) -> str:
    """``"string"``, ``"bool"``, ``"integer"``, ``"number"`` or ``"other"`` (lists, structs) of an Arrow type."""
    if pa.types.is_dictionary(arrow_type):
        arrow_type = arrow_type.value_type
    if pa.types.is_string(arrow_type) or pa.types.is_large_string(arrow_type):
        return "string"
    if pa.types.is_boolean(arrow_type):
        return "bool"
    if pa.types.is_integer(arrow_type):
        return "integer"
    if pa.types.is_floating(arrow_type):
        return "number"
    return "other"


def requirement_columns(requirement: str) -> tuple[Column, ...]:
    """``req_<ID>``, ``outcome_<ID>``, ``cause_<ID>`` of one requirement."""
    return tuple(pattern.column(requirement) for pattern in REQUIREMENT_PATTERNS)


def sensor_columns(sensor: str) -> tuple[Column, ...]:
    """``<metric>_by_<sensor>`` for every metric of :data:`SENSOR_METRICS`."""
    return tuple(pattern.column(sensor) for pattern in SENSOR_PATTERNS)


def unit_of_name(name: str) -> str | None:
    """The unit a column or parameter name ends in (:data:`NAME_UNITS`), or None."""
    # the longest suffix wins: "_mm_h" before "_h", "_mps2" before "_mps"
    for suffix in sorted(NAME_UNITS, key=len, reverse=True):
        if name.endswith(suffix):
            return NAME_UNITS[suffix]
    return None


def parameter_column(name: str, values: Iterable[Any], *, outputs: Sequence[str] = (RESULTS, CASES, REPORT)) -> Column:
    """The column of scenario parameter ``name``, typed from every value it takes.

    Integers and floats together are float64; mappings (a weather, a failure)
    are structs over every key; a parameter that is null in every level is a
    string column.

    Raises
    ------
    ResultSchemaError
        The values share no Arrow type (a number and a string in one axis).
    """
    present = [value for value in values if value is not None]
    try:
        arrow_type = pa.array(present).type if present else _STR
    except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
        raise ResultSchemaError(f"parameter {name!r}: its values {present!r} share no column type ({exc}); give "
                                "every level of the axis the same kind of value") from None
    if pa.types.is_null(arrow_type):
        arrow_type = _STR
    return Column(name, arrow_type, unit_of_name(name), f"Scenario parameter {name}", tuple(outputs))


def parameter_columns(spec: ScenarioSpec, *, outputs: Sequence[str] = (RESULTS, CASES, REPORT)) -> tuple[Column, ...]:
    """One column per parameter of a scenario (``spec.parameters``: defaults; ``spec.axes``: levels), in the
    order of the cases' ``params``."""
    levels: dict[str, list] = {name: [value] for name, value in spec.parameters.items()}
    for axis in spec.axes:
        levels.setdefault(axis.name, []).extend(axis.values)
    return tuple(parameter_column(name, values, outputs=outputs) for name, values in levels.items()
                 if name not in _BY_NAME)


def _lidar_names(spec) -> list[str]:
    """Sensors a fusion detector scores one by one: every sensor of the base world but the track camera
    (:func:`railcert.harness.runner.preflight` admits no other non-LiDAR sensor in a campaign)."""
    try:
        world = spec.resolve({}).world
    except Exception:  # a base world that does not resolve: every case crashed, none has per-sensor scores
        return []
    camera = world.track_detection.camera if world.track_detection is not None else None
    return [sensor.name for sensor in world.sensors if sensor.name != camera]


def result_schema(spec: ScenarioSpec, *, rows: Iterable[Mapping] = ()) -> pa.Schema:
    """The schema of results.parquet for a campaign, with field metadata (``description``, ``unit``).

    Parameters
    ----------
    spec : railcert.harness.scenario.ScenarioSpec
        Parameters and requirements come from it, the sensors of the per-sensor
        columns from its base world.
    rows : iterable of dict
        Result rows; a per-sensor column they hold of a sensor the base world
        lacks (an axis that changes the rig) is declared too.
    """
    rows = list(rows)
    sensors = _lidar_names(spec)
    for row in rows:
        for name in row:
            for pattern in SENSOR_PATTERNS:
                key = pattern.key_of(name)
                if key is not None and key not in sensors:
                    sensors.append(key)
    columns = [*_HEAD, *parameter_columns(spec), *_PASSED]
    for requirement in spec.requirements:
        columns.extend(requirement_columns(requirement))
    columns.extend((*_METRICS, *_CONDITIONS, *_DETECTOR_MOUNT, *_TRACK, *_LOOP))
    for sensor in sensors:
        columns.extend(sensor_columns(sensor))
    columns.extend(_TAIL)
    if any(REUSED_FROM.name in row for row in rows):
        columns.append(REUSED_FROM)
    return pa.schema([c.field() for c in columns], metadata={b"railcert.schema": b"results 1"})


def cases_schema(spec: ScenarioSpec | None = None, *, cases: Iterable = ()) -> pa.Schema:
    """The schema of cases.parquet: case id, repeat, seed, requirements, then the parameters (typed from
    ``spec`` when given, else from the values of ``cases``)."""
    if spec is not None:
        params = parameter_columns(spec, outputs=(CASES,))
    else:
        levels: dict[str, list] = {}
        for case in cases:
            for name, value in case.params.items():
                levels.setdefault(name, []).append(value)
        params = tuple(parameter_column(name, values, outputs=(CASES,)) for name, values in levels.items())
    names = {c.name for c in CASE_COLUMNS}
    return pa.schema([c.field() for c in (*CASE_COLUMNS, *(p for p in params if p.name not in names))],
                     metadata={b"railcert.schema": b"cases 1"})


def timings_schema(rows: Iterable[Mapping] = ()) -> pa.Schema:
    """The schema of timings.parquet: ``case_id`` and :data:`TIMING_COLUMNS`, plus any other ``*_s`` stage
    the rows hold (seconds)."""
    columns = [CASE_COLUMNS[0], *TIMING_COLUMNS]
    known = {c.name for c in columns}
    for row in rows:
        for name in row:
            if name not in known:
                if not name.endswith("_s"):
                    raise ResultSchemaError(f"timings column {name!r}: a stage time is named <stage>_s (seconds)")
                columns.append(_c(name, _F64, "s", f"Wall-clock time of stage {name[:-2]}", (TIMINGS,)))
                known.add(name)
    return pa.schema([c.field() for c in columns], metadata={b"railcert.schema": b"timings 1"})


def field_of(field: pa.Field) -> Column:
    """The :class:`Column` a field written by :func:`table_from_rows` describes (its metadata read back)."""
    metadata = field.metadata or {}
    unit = metadata.get(b"unit")
    categories = metadata.get(b"categories")
    return Column(field.name, field.type, unit.decode("utf-8") if unit is not None else None,
                  metadata.get(b"description", b"").decode("utf-8"), tuple(json.loads(metadata.get(b"outputs", b"[]"))),
                  tuple(json.loads(categories)) if categories is not None else None)


def _enum_array(values: list, categories: Sequence[str] | None, name: str) -> pa.Array:
    # the declared categories first, in their order, so that the dictionary (and pandas' categories) is the
    # same in every run; a value outside them is kept after them (the report names it as invalid)
    declared = list(categories or ())
    extra = sorted({v for v in values if v is not None and v not in declared})
    for value in extra:
        if not isinstance(value, str):
            raise ResultSchemaError(f"column {name!r}: {value!r} is not a string")
    dictionary = declared + extra
    index = {value: i for i, value in enumerate(dictionary)}
    indices = pa.array([None if v is None else index[v] for v in values], type=pa.int32())
    return pa.DictionaryArray.from_arrays(indices, pa.array(dictionary, type=pa.string()))


def _array(values: list, field: pa.Field) -> pa.Array:
    if pa.types.is_dictionary(field.type):
        return _enum_array(values, field_of(field).categories, field.name)
    try:
        return pa.array(values, type=field.type)
    except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError) as exc:
        raise ResultSchemaError(f"column {field.name!r} ({field.type}): a value does not fit: {exc}") from None


def table_from_rows(rows: Sequence[Mapping], schema: pa.Schema, *, all_columns: bool = True) -> pa.Table:
    """A table of ``rows`` with every value cast to its column's declared type.

    Parameters
    ----------
    rows : sequence of dict
        Column -> value; a column a row lacks is null in that row.
    schema : pyarrow.Schema
        From :func:`result_schema`, :func:`cases_schema` or :func:`timings_schema`.
    all_columns : bool, default True
        Every column of the schema, those no row holds all null (one stable
        schema); False: only the columns some row holds, in schema order.

    Raises
    ------
    ResultSchemaError
        A row holds a column the schema does not declare, or a value its type cannot hold.
    """
    written = {key for row in rows for key in row}
    undeclared = sorted(written - set(schema.names))
    if undeclared:
        raise ResultSchemaError(f"columns {undeclared} are not declared in railcert.harness.results_schema; "
                                "declare every column the runner writes there")
    fields = [field for field in schema if all_columns or field.name in written]
    arrays = [_array([row.get(field.name) for row in rows], field) for field in fields]
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=schema.metadata))


def complete_schema(written: pa.Schema) -> pa.Schema:
    """The stable schema of a results.parquet file: every fixed column of :data:`COLUMNS` (declared type and
    metadata, also where the file lacks it or, written before this schema, typed it otherwise), and the file's
    parameter, requirement and per-sensor columns -- declared ones with their declared type -- in the order of
    :func:`result_schema`.

    Parameters
    ----------
    written : pyarrow.Schema
        The schema of the file as read.
    """
    parameters, requirements, sensors, other = [], [], [], []
    for field in written:
        if field.name in _BY_NAME:
            continue
        declared = find_column(field.name)
        if declared is None:
            # a scenario parameter: the file's type (written from the spec's levels), never Arrow null
            metadata = field.metadata or {b"description": f"Scenario parameter {field.name}".encode("utf-8")}
            unit = unit_of_name(field.name)
            if b"unit" not in metadata and unit is not None:
                metadata = {**metadata, b"unit": unit.encode("utf-8")}
            parameters.append(pa.field(field.name, _STR if pa.types.is_null(field.type) else field.type,
                                       metadata=metadata))
        elif any(p.key_of(field.name) is not None for p in REQUIREMENT_PATTERNS):
            requirements.append(declared.field())
        elif any(p.key_of(field.name) is not None for p in SENSOR_PATTERNS):
            sensors.append(declared.field())
        else:
            other.append(declared.field())
    fields = [*(c.field() for c in _HEAD), *parameters, *(c.field() for c in _PASSED), *requirements,
              *(c.field() for c in (*_METRICS, *_CONDITIONS, *_DETECTOR_MOUNT, *_TRACK, *_LOOP)), *sensors, *other,
              *(c.field() for c in _TAIL)]
    return pa.schema(fields, metadata=written.metadata)


def conform(table: pa.Table, schema: pa.Schema) -> pa.Table:
    """``table`` with exactly the columns of ``schema``, each cast to its declared type (a column the table
    lacks, or holds as Arrow null, all null of that type; an enum column's dictionary the declared categories
    first).

    Raises
    ------
    ResultSchemaError
        A column's values cannot be cast to the declared type.
    """
    arrays = []
    for field in schema:
        if field.name not in table.column_names or pa.types.is_null(table.schema.field(field.name).type):
            values = [None] * table.num_rows
        else:
            column = table.column(field.name)
            if column.type == field.type and not pa.types.is_dictionary(field.type):
                arrays.append(column)
                continue
            values = column.to_pylist()
        arrays.append(_array(values, field))
    return pa.Table.from_arrays(arrays, schema=schema)
