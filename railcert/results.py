"""Campaign results as pandas DataFrames, with one stable schema for every run.

::

    import railcert.results

    results = railcert.results.load("runs/person-on-track")   # results.parquet, one row per case
    cases = railcert.results.load_cases("runs/person-on-track")
    timings = railcert.results.load_timings("runs/person-on-track")
    points = railcert.results.load_frames("frame.parquet")    # railcert scan --out frame.parquet

Every column has the type :mod:`railcert.harness.results_schema` declares,
whatever the run: nullable ``boolean``, ``Int64`` and ``Float64`` (a case
that crashed, or a metric that does not apply, is ``<NA>``), ``string``, and
``category`` for outcomes, failure causes and other enums, with the declared
categories in their declared order (``outcome_<ID>``: :data:`railcert.harness.
outcomes.OUTCOMES`).  :func:`load` always has every fixed column -- the
weather, failure, track and closed-loop columns too, all ``<NA>`` in a run
without them -- so frames of different runs concatenate and compare.

``DataFrame.attrs["units"]`` maps each column with a physical unit to it
(``{"first_detection_m": "m", ...}``; the names end in their units as well)
and ``DataFrame.attrs["descriptions"]`` every column to what it means, both
read from the Parquet field metadata.
"""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from railcert.harness import results_schema
from railcert.sensors.lidar.io.parquet import frame_columns

__all__ = ["RESULTS", "CASES", "TIMINGS", "load", "load_cases", "load_timings", "load_frames", "to_dataframe"]

RESULTS, CASES, TIMINGS = "results.parquet", "cases.parquet", "timings.parquet"

#: Nullable pandas dtype of each Arrow type of the results (numpy's float64 cannot tell null from NaN, nor
#: hold null in a bool or integer column).
_NULLABLE = {pa.bool_(): pd.BooleanDtype(), pa.int64(): pd.Int64Dtype(), pa.int32(): pd.Int32Dtype(),
             pa.float64(): pd.Float64Dtype(), pa.float32(): pd.Float32Dtype(), pa.string(): pd.StringDtype()}


def _read(path: Path) -> pa.Table:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file not found (written by railcert run)")
    return pq.read_table(path)


def to_dataframe(table: pa.Table, *, nullable: bool = True) -> pd.DataFrame:
    """A DataFrame of a table whose columns :mod:`railcert.harness.results_schema` typed.

    Parameters
    ----------
    table : pyarrow.Table
    nullable : bool, default True
        Nullable pandas dtypes (``boolean``, ``Int64``, ``Float64``, ``string``);
        False: numpy's (per-point data, which has no nulls).

    Returns
    -------
    pandas.DataFrame
        Dictionary columns as ``category`` (the declared categories first, in
        order), lists and structs as Python objects; ``attrs["units"]`` and
        ``attrs["descriptions"]`` from the field metadata.
    """
    data, units, descriptions = {}, {}, {}
    for field in table.schema:
        column = table.column(field.name)
        declared = results_schema.field_of(field)
        if pa.types.is_dictionary(field.type):
            values = column.cast(field.type.value_type).to_pylist() if len(column) else []
            categories = list(declared.categories or ())
            categories += sorted({v for v in values if v is not None and v not in categories})
            data[field.name] = pd.Categorical(values, categories=categories)
        elif nullable and field.type in _NULLABLE:
            data[field.name] = column.to_pandas(types_mapper=_NULLABLE.get).array
        elif not nullable and not pa.types.is_nested(field.type):
            data[field.name] = column.to_numpy()
        else:  # lists and structs (track errors, mapping parameters): Python objects
            data[field.name] = pd.array(column.to_pylist(), dtype=object)
        if declared.unit:
            units[field.name] = declared.unit
        if declared.description:
            descriptions[field.name] = declared.description
    frame = pd.DataFrame(data, index=pd.RangeIndex(table.num_rows))
    frame.attrs["units"] = units
    frame.attrs["descriptions"] = descriptions
    return frame


def load(run_dir: str | os.PathLike) -> pd.DataFrame:
    """``RUN_DIR/results.parquet``: one row per case, every fixed column present and typed.

    Parameters
    ----------
    run_dir : path-like
        A campaign run directory (``railcert run --out RUN_DIR``).

    Returns
    -------
    pandas.DataFrame
        Columns in :func:`railcert.harness.results_schema.result_schema`
        order: case, parameters, ``passed``, per requirement ``req_<ID>``
        (``boolean``), ``outcome_<ID>`` and ``cause_<ID>`` (``category``), the
        metrics, conditions, track, closed-loop and per-sensor columns,
        ``replay``.  Files of runs written before the schema are brought to it.

    Raises
    ------
    FileNotFoundError
        The run directory has no results.parquet.
    railcert.harness.results_schema.ResultSchemaError
        A column holds values its declared type cannot hold.
    """
    table = _read(Path(run_dir) / RESULTS)
    return to_dataframe(results_schema.conform(table, results_schema.complete_schema(table.schema)))


def load_cases(run_dir: str | os.PathLike) -> pd.DataFrame:
    """``RUN_DIR/cases.parquet``: the expanded cases (``case_id``, ``repeat``, ``seed``, ``requirements`` as
    lists, the parameters)."""
    table = _read(Path(run_dir) / CASES)
    fields = [column.field() for column in results_schema.CASE_COLUMNS]
    names = {field.name for field in fields}
    fields += [field for field in table.schema if field.name not in names]
    return to_dataframe(results_schema.conform(table, pa.schema(fields)))


def load_timings(run_dir: str | os.PathLike) -> pd.DataFrame:
    """``RUN_DIR/timings.parquet``: wall-clock seconds per case and stage (``Float64``; not reproducible)."""
    table = _read(Path(run_dir) / TIMINGS)
    schema = results_schema.timings_schema([dict.fromkeys(table.column_names[1:])] if table.num_columns else ())
    return to_dataframe(results_schema.conform(table, schema))


def load_frames(path: str | os.PathLike) -> pd.DataFrame:
    """A LiDAR frame Parquet (``railcert scan --out frame.parquet``): one row per point.

    Returns
    -------
    pandas.DataFrame
        The point fields in their numpy types (``x_m`` float32 ...),
        ``block_index``, ``mirror_object_id`` where the frame has it, and
        ``return_kind`` and ``semantic_class`` as ``category`` of their names
        (:data:`railcert.sensors.lidar.frame.RETURN_KIND_NAMES`,
        :data:`railcert.sensors.lidar.io.parquet.SEMANTIC_CLASS_NAMES`), also
        from files that stored them as integers.
    """
    table = frame_columns(_read(Path(path)))
    return to_dataframe(table, nullable=False)
