"""A campaign run directory read, checked and reduced to per-requirement evidence.

The run directory contract (written by the campaign runner):

``DIR/results.parquet``
    One row per case: ``case_id``, ``passed`` (null when the case crashed),
    per requirement a ``req_<ID>`` bool column (null where the case crashed
    or the requirement does not apply) and, in runs of the verdict model, an
    ``outcome_<ID>`` string column (one of
    :data:`railcert.harness.outcomes.OUTCOMES`) and a ``cause_<ID>`` string
    column (one of :data:`railcert.harness.outcomes.CAUSES`, null unless
    failed); ``obstacle_in_clearance``, ``detected``, ``first_detection_m``,
    ``first_visible_m`` / ``first_visible_s`` (null when the obstacle never
    had enough ground-truth returns), ``braking_point_m``, ``error``,
    ``replay``, the scenario parameters (one column each) and further metrics.
``DIR/cases.parquet``
    The expanded cases with their ``requirements`` (list of ids).  Optional
    here: without it every case is taken to list every requirement.
``DIR/manifest.json``
    Campaign name, description, requirements, expectations, axes, command,
    software versions, seeds, the run's ``identity`` and ``document_id``
    and the SHA-256 of every file (``files``).
``DIR/artefacts/<case_id>/birdseye.json``
    The bird's-eye picture of a failing case (see :mod:`railcert.reports.plots`).

How a requirement's cases are counted (:func:`run_evidence`): every number
comes from :func:`railcert.harness.outcomes.tally_run`, one outcome per case
and requirement (``passed``, ``failed``, ``not_applicable``, ``crashed``,
``not_run``), the verdict from :attr:`~railcert.harness.outcomes.
RequirementTally.verdict` and the run's from
:func:`railcert.harness.outcomes.run_verdict`.  Rows of older runs without
``outcome_<ID>`` are judged from ``error`` and ``req_<ID>``.  The
Clopper-Pearson bound counts the cases with a verdict: ``n = passed +
failed``, ``k = failed``; a crash is neither, it makes the verdict
INCOMPLETE.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from railcert.harness import outcomes, results_schema
from railcert.harness.fileio import sha256_file
from railcert.reports import stats
from railcert.reports.errors import ReportError

__all__ = [
    "RESULTS", "CASES", "MANIFEST", "REQUIRED_RESULT_COLUMNS", "Run", "TargetEvidence", "RequirementEvidence",
    "RunEvidence", "FileCheck", "load_manifest", "load_results", "load_cases", "load_run", "requirement_evidence",
    "run_evidence", "tallies", "rows_by_case", "case_outcome", "modified_files", "REPORT_FILES", "THIS_DOCUMENT",
    "is_crashed", "failing_cases", "crashed_cases", "check_files", "verified_files", "artefact_dir", "birdseye_path",
    "error_first_line",
    "DEFAULT_TARGETS",
]

RESULTS = "results.parquet"
CASES = "cases.parquet"
MANIFEST = "manifest.json"

#: Target failure rates whose required run counts the report lists.
DEFAULT_TARGETS = (1e-2, 1e-3, 1e-4)

def _kinds(names) -> dict:
    """``{column: kind}`` of result columns, the kind (string, bool, integer, number) of the type
    :mod:`railcert.harness.results_schema` declares."""
    return {name: results_schema.kind_of(results_schema.column(name).arrow_type) for name in names}


#: Columns of results.parquet the report reads, with their kind; ``req_<ID>`` columns are bool.
REQUIRED_RESULT_COLUMNS = _kinds(("case_id", "passed", "obstacle_in_clearance", "detected", "first_detection_m",
                                  "braking_point_m", "error", "replay"))

#: Further contract columns, type-checked when present; neither they nor the above are scenario parameters.
OPTIONAL_RESULT_COLUMNS = _kinds(("campaign", "scenario", "repeat", "seed", "first_detection_s", "false_alarms",
                                  "point_precision", "point_recall", "first_visible_m", "first_visible_s"))

#: Further per-case outputs of the runner (every other column the schema declares): never scenario
#: parameters, not type-checked.
_OTHER_OUTPUTS = {column.name for column in results_schema.COLUMNS} - set(REQUIRED_RESULT_COLUMNS) \
    - set(OPTIONAL_RESULT_COLUMNS)

_CASE_META = {"case_id", "campaign", "scenario", "repeat", "seed", "requirements"}
_SAFE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


# --- data --------------------------------------------------------------------------

@dataclass(frozen=True)
class Run:
    """A loaded campaign run directory.

    Attributes
    ----------
    run_dir : Path
    manifest : dict
        ``manifest.json`` as read.
    rows : tuple of dict
        The rows of ``results.parquet`` as ``{column: value}`` (NaN read as
        ``None``), in expansion order (``cases.parquet``), then by case id;
        never in the order the runner finished them.
    parameters : tuple of str
        The scenario parameter columns, the manifest's axes first.
    axes : dict of str to tuple
        Each varied parameter and its levels in plot order (the manifest's order,
        then any other values seen, sorted).
    requirement_ids : tuple of str
        The manifest's requirements in its order, then any other ``req_<ID>`` columns, sorted.
    expanded : dict of str to tuple of str, or None
        Case id to requirement ids from ``cases.parquet``; ``None`` when that file is absent.
    """

    run_dir: Path
    manifest: dict
    rows: tuple
    parameters: tuple
    axes: dict
    requirement_ids: tuple
    expanded: dict | None


@dataclass(frozen=True)
class TargetEvidence:
    """Runs needed to show a failure probability below ``rate`` at the report's confidence."""

    rate: float
    zero_failure_runs: int  #: failure-free runs needed from scratch: ceil(ln alpha / ln(1 - rate))
    runs_needed: int        #: total runs needed with this requirement's failures (and crashes), rest passing
    further_runs: int       #: runs_needed minus the runs made, at least 0
    shown: bool             #: whether the present upper bound is already at or below ``rate``


@dataclass(frozen=True)
class RequirementEvidence:
    """The counts, verdict, bound and failure causes of one requirement (see the module docstring)."""

    requirement: str
    text: str
    rules: tuple            #: the manifest's ``expect`` entries for it, as text
    cases: int              #: cases of the run that list it (every outcome)
    passed: int
    failed: int
    not_applicable: int     #: ran to the end, no rule of the requirement applies (no obstacle in the clearance ...)
    crashed: int
    not_run: int
    with_verdict: int       #: n of the bound: passed + failed
    verdict: str            #: "PASS", "FAIL", "INCOMPLETE" or "NOT_APPLICABLE"
    upper_bound: float | None  #: one-sided Clopper-Pearson bound, k = failed of n = with_verdict; None if n = 0
    alpha: float
    targets: tuple          #: TargetEvidence per target rate
    causes: tuple           #: (cause, count) over the failed cases
    failed_cases: tuple     #: case ids
    crashed_cases: tuple    #: case ids
    not_run_cases: tuple    #: case ids
    tally: outcomes.RequirementTally

    @property
    def k(self) -> int:
        """Failures of the bound."""
        return self.failed


@dataclass(frozen=True)
class RunEvidence:
    """A run reduced to its verdicts: the one source of every count the report shows."""

    requirements: tuple         #: RequirementEvidence per requirement
    case_outcomes: dict         #: case id -> the case's outcome over its requirements (:func:`case_outcome`)
    requirement_outcomes: dict  #: case id -> {requirement: outcome} for the requirements it lists
    case_counts: dict           #: outcome -> cases with that case outcome
    expanded: int | None        #: cases in cases.parquet (None without it)
    results: int                #: rows in results.parquet
    verdict: str                #: :func:`railcert.harness.outcomes.run_verdict`
    exit_code: int              #: :func:`railcert.harness.outcomes.exit_code`


@dataclass(frozen=True)
class FileCheck:
    """One entry of the manifest's ``files``: expected and actual SHA-256."""

    name: str
    expected: str
    actual: str | None
    status: str  #: "ok", "modified", "missing", "outside the run directory" or "this document"


# --- reading -------------------------------------------------------------------------

def _kind_ok(kind: str, dtype: pa.DataType) -> bool:
    if pa.types.is_null(dtype):
        return True
    if pa.types.is_dictionary(dtype):  # outcome_/cause_ columns: dictionary-encoded strings
        dtype = dtype.value_type
    if kind == "string":
        return pa.types.is_string(dtype) or pa.types.is_large_string(dtype)
    if kind == "bool":
        return pa.types.is_boolean(dtype)
    if kind == "integer":
        return pa.types.is_integer(dtype)
    if kind == "number":
        return pa.types.is_integer(dtype) or pa.types.is_floating(dtype)
    raise AssertionError(kind)


def _read_table(path: Path) -> pa.Table:
    if not path.is_file():
        raise ReportError(f"{path}: file not found (a campaign run directory needs it)", path=path)
    try:
        return pq.read_table(path)
    except (OSError, pa.ArrowException) as exc:
        raise ReportError(f"{path}: not a readable Parquet file: {exc}", path=path) from exc


def _check_columns(path: Path, table: pa.Table, kinds: dict, *, required: bool) -> None:
    names = table.schema.names
    for column, kind in kinds.items():
        if column not in names:
            if required:
                raise ReportError(f"{path}: column {column!r} is missing (columns: {', '.join(names)})",
                                  path=path, column=column)
            continue
        dtype = table.schema.field(column).type
        if not _kind_ok(kind, dtype):
            raise ReportError(f"{path}: column {column!r} must be {kind}, not {dtype}", path=path, column=column)


class MappingLevel(tuple):
    """A mapping-valued parameter level (``weather: {kind: fog, visibility_m: 50}``, a failure), hashable and
    ordered by its text, shown as YAML flow (``{kind: fog, visibility_m: 50}``)."""

    def __new__(cls, mapping):
        return super().__new__(cls, tuple(sorted((str(k), _clean(v)) for k, v in mapping.items())))

    def get(self, key: Any, default: Any = None) -> Any:
        return dict(self).get(key, default)

    def __str__(self) -> str:
        def text(v):
            if isinstance(v, float):
                return f"{v:g}"
            if isinstance(v, tuple) and not isinstance(v, MappingLevel):
                return "[" + ", ".join(text(x) for x in v) + "]"
            return str(v)
        return "{" + ", ".join(f"{k}: {text(v)}" for k, v in self) + "}"

    __repr__ = __str__

    def __lt__(self, other):
        return str(self) < str(other)

    def __gt__(self, other):
        return str(self) > str(other)

    def __le__(self, other):
        return str(self) <= str(other)

    def __ge__(self, other):
        return str(self) >= str(other)

    def __eq__(self, other):
        return isinstance(other, MappingLevel) and tuple.__eq__(self, other)

    def __hash__(self):
        return tuple.__hash__(self)


def _clean(value):
    """NaN as ``None``, lists (list-valued parameters) as tuples and mappings as :class:`MappingLevel` so
    that they can be grouped."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, list):
        return tuple(_clean(v) for v in value)
    if isinstance(value, dict):
        return MappingLevel(value)
    return value


def load_manifest(run_dir: str | os.PathLike) -> dict:
    """``DIR/manifest.json`` checked for the keys the report needs (``campaign``, ``requirements``).

    Raises
    ------
    ReportError
        Naming the file, or the missing or malformed key.
    """
    path = Path(run_dir) / MANIFEST
    if not path.is_file():
        raise ReportError(f"{path}: file not found (a campaign run directory needs it)", path=path)
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ReportError(f"{path}: not valid JSON: {exc}", path=path) from exc
    if not isinstance(manifest, dict):
        raise ReportError(f"{path}: must hold a JSON object, not {type(manifest).__name__}", path=path)
    for key, kind in (("campaign", str), ("requirements", dict)):
        if key not in manifest:
            raise ReportError(f"{path}: key {key!r} is missing", path=path, column=key)
        if not isinstance(manifest[key], kind):
            raise ReportError(f"{path}: key {key!r} must be a JSON {'string' if kind is str else 'object'}",
                              path=path, column=key)
    for key, kind in (("axes", dict), ("software", dict), ("seeds", dict), ("files", dict),
                      ("scenario_files", list), ("expect", list)):
        if key in manifest and not isinstance(manifest[key], kind):
            raise ReportError(f"{path}: key {key!r} must be a JSON {'object' if kind is dict else 'array'}",
                              path=path, column=key)
    return manifest


def load_cases(run_dir: str | os.PathLike) -> dict | None:
    """``DIR/cases.parquet`` as ``{case_id: (requirement ids)}`` in expansion order, or ``None`` if absent.

    Raises
    ------
    ReportError
        Naming the file or the missing column.
    """
    path = Path(run_dir) / CASES
    if not path.exists():
        return None
    table = _read_table(path)
    _check_columns(path, table, {"case_id": "string"}, required=True)
    if "requirements" not in table.schema.names:
        raise ReportError(f"{path}: column 'requirements' is missing", path=path, column="requirements")
    dtype = table.schema.field("requirements").type
    if not (pa.types.is_null(dtype) or pa.types.is_list(dtype) or pa.types.is_large_list(dtype)):
        raise ReportError(f"{path}: column 'requirements' must be a list of strings, not {dtype}",
                          path=path, column="requirements")
    expanded: dict = {}
    for case_id, requirements in zip(table.column("case_id").to_pylist(), table.column("requirements").to_pylist()):
        if case_id in expanded:
            raise ReportError(f"{path}: case {case_id!r} appears twice", path=path, column="case_id")
        expanded[case_id] = tuple(requirements or ())
    return expanded


def _case_parameters(run_dir) -> list | None:
    path = Path(run_dir) / CASES
    if not path.exists():
        return None
    return [name for name in pq.read_schema(path).names if name not in _CASE_META]


def load_results(run_dir: str | os.PathLike, requirement_ids: Sequence[str] = ()) -> tuple[list, list]:
    """``DIR/results.parquet`` checked against the contract.

    Parameters
    ----------
    run_dir : path-like
    requirement_ids : iterable of str
        Requirements whose ``req_<ID>`` column must be present.

    Returns
    -------
    rows : list of dict
        One per case, in file order, NaN read as ``None``.
    columns : list of str

    Raises
    ------
    ReportError
        Naming the file, the missing or mistyped column, or a duplicated case id.
    """
    path = Path(run_dir) / RESULTS
    table = _read_table(path)
    _check_columns(path, table, REQUIRED_RESULT_COLUMNS, required=True)
    _check_columns(path, table, OPTIONAL_RESULT_COLUMNS, required=False)
    needed = {f"req_{rid}": "bool" for rid in requirement_ids}
    _check_columns(path, table, needed, required=True)
    _check_columns(path, table, {n: "bool" for n in table.schema.names if n.startswith("req_")}, required=True)
    _check_columns(path, table, {n: "string" for n in table.schema.names if n.startswith(("outcome_", "cause_"))},
                   required=True)
    rows = [{key: _clean(value) for key, value in row.items()} for row in table.to_pylist()]
    _check_outcome_values(path, table.schema.names, rows)
    seen = set()
    for row in rows:
        if row["case_id"] is None:
            raise ReportError(f"{path}: column 'case_id' has a null entry", path=path, column="case_id")
        if row["case_id"] in seen:
            raise ReportError(f"{path}: case {row['case_id']!r} appears twice", path=path, column="case_id")
        seen.add(row["case_id"])
    return rows, list(table.schema.names)


def _check_outcome_values(path: Path, names, rows) -> None:
    """Every ``outcome_<ID>`` is one of the outcomes, every ``cause_<ID>`` one of the causes (or null)."""
    for name in names:
        if name.startswith("outcome_"):
            allowed, what = outcomes.OUTCOMES, "outcomes"
        elif name.startswith("cause_"):
            allowed, what = outcomes.CAUSES, "causes"
        else:
            continue
        for row in rows:
            value = row.get(name)
            if value is not None and value not in allowed:
                raise ReportError(f"{path}: column {name!r} of case {row['case_id']!r} holds {name}={value!r}, "
                                  f"not one of the {what} ({', '.join(allowed)}); the runner writes them with "
                                  f"railcert.harness.outcomes", path=path, column=name)


def _level_key(value):
    return (value is None, type(value).__name__ if not isinstance(value, (int, float)) else "", value
            if value is not None else 0)


def load_run(run_dir: str | os.PathLike) -> Run:
    """Read and check a campaign run directory.

    Raises
    ------
    ReportError
        Naming the missing file, column or manifest key.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ReportError(f"{run_dir}: run directory not found", path=run_dir)
    results_path = run_dir / RESULTS
    if not results_path.is_file():
        raise ReportError(f"{results_path}: file not found (a campaign run directory needs it)", path=results_path)
    manifest = load_manifest(run_dir)
    declared = list(manifest["requirements"])
    rows, columns = load_results(run_dir, declared)
    expanded = load_cases(run_dir)

    written = {name[4:] for name in columns if name.startswith("req_")} | {
        name[len("outcome_"):] for name in columns if name.startswith("outcome_")}
    extra = sorted(written - set(declared))
    requirement_ids = tuple(declared + extra)

    fixed = set(REQUIRED_RESULT_COLUMNS) | set(OPTIONAL_RESULT_COLUMNS) | _OTHER_OUTPUTS
    axes_declared = dict(manifest.get("axes", {}))
    for axis in axes_declared:
        if axis not in columns:
            raise ReportError(f"{results_path}: column {axis!r} is missing (an axis of {MANIFEST})",
                              path=results_path, column=axis)
    case_params = _case_parameters(run_dir)
    if case_params is not None:
        others = [name for name in case_params if name in columns]
    else:
        others = [name for name in columns
                  if name not in fixed and not results_schema.is_result_column(name)]
    parameters = tuple(dict.fromkeys(list(axes_declared) + others))

    order = {case_id: i for i, case_id in enumerate(expanded or ())}
    rows.sort(key=lambda row: (order.get(row["case_id"], len(order)), row["case_id"]))

    if axes_declared:
        axis_names = list(axes_declared)
    else:  # no axes in the manifest: every parameter that takes more than one value
        axis_names = [name for name in parameters if len({_level_key(r.get(name)) for r in rows}) > 1]
    axes = {}
    for axis in axis_names:
        declared = axes_declared.get(axis, [])
        levels = [_clean(v) for v in declared] if isinstance(declared, list) else []
        seen = [r.get(axis) for r in rows if r.get(axis) is not None and r.get(axis) not in levels]
        levels += sorted(set(seen), key=_level_key)
        axes[axis] = tuple(levels)
    return Run(run_dir=run_dir, manifest=manifest, rows=tuple(rows), parameters=parameters, axes=axes,
               requirement_ids=requirement_ids, expanded=expanded)


# --- reducing ----------------------------------------------------------------------------

def is_crashed(row: dict) -> bool:
    """Whether a result row is a crash (:func:`railcert.harness.outcomes.is_crashed_row`)."""
    return outcomes.is_crashed_row(row)


def error_first_line(error: str | None) -> str:
    """The first non-blank line of an error text (``"ValueError: ..."``), or ``""``."""
    for line in (error or "").splitlines():
        if line.strip():
            return line.strip()
    return ""


def _rule_text(entry: dict) -> str:
    """``rule(option=value, ...)`` from an ``expect`` entry (options nested or, as in scenario files, inline)."""
    rule = str(entry.get("rule", "?"))
    options = {key: value for key, value in entry.items() if key not in ("requirement", "rule", "options")}
    if isinstance(entry.get("options"), dict):
        options.update(entry["options"])
    args = ", ".join(f"{key}={json.dumps(value, sort_keys=True)}" for key, value in options.items())
    return f"{rule}({args})" if args else rule


def rows_by_case(run: Run) -> dict:
    """Case id -> result row (``None``: expanded but not run), in report order: the expanded cases, then any
    result rows of cases that ``cases.parquet`` does not list."""
    by_id = {row["case_id"]: row for row in run.rows}
    out = {case_id: by_id.get(case_id) for case_id in (run.expanded or ())}
    for row in run.rows:
        out.setdefault(row["case_id"], row)
    return out


def tallies(run: Run) -> tuple:
    """:func:`railcert.harness.outcomes.tally_run` of a run: one tally per requirement in
    ``run.requirement_ids`` order, each over the cases that list the requirement (``cases.parquet``; without
    it, every case)."""
    return outcomes.tally_run(run.requirement_ids, rows_by_case(run), run.expanded)


def case_outcome(row: dict | None, requirement_outcomes: Mapping[str, str]) -> str:
    """One case's outcome over all its requirements: ``not_run`` without a row, ``crashed`` if the case or any
    requirement crashed, else ``failed`` if any failed, ``passed`` if any passed, else ``not_applicable``."""
    found = set(requirement_outcomes)
    if row is None:
        return outcomes.NOT_RUN
    if outcomes.is_crashed_row(row) or outcomes.CRASHED in found:
        return outcomes.CRASHED
    for outcome in (outcomes.FAILED, outcomes.PASSED):
        if outcome in found:
            return outcome
    return outcomes.NOT_APPLICABLE


def requirement_evidence(run: Run, *, alpha: float = 0.05, targets: Sequence[float] = DEFAULT_TARGETS) -> tuple:
    """Counts, verdict, Clopper-Pearson bound, failure causes and runs needed for each requirement of a run.

    Parameters
    ----------
    run : Run
    alpha : float, default 0.05
        One minus the confidence level of the bound.
    targets : sequence of float
        Target failure rates for the run counts.

    Returns
    -------
    tuple of RequirementEvidence
        In ``run.requirement_ids`` order.

    Notes
    -----
    Every count is that of :func:`tallies`.  With ``k`` = failed of the
    ``n`` = passed + failed cases with a verdict, the bound is
    :func:`railcert.reports.stats.clopper_pearson_upper` ``(k, n, alpha)``
    (Clopper & Pearson 1934, Biometrika 26(4):404-413,
    doi:10.1093/biomet/26.4.404); ``None`` when no case has a verdict.  For
    each target rate ``p`` the report gives ``ceil(ln alpha / ln(1 - p))``
    failure-free runs (:func:`railcert.reports.stats.zero_failure_runs`) and,
    given ``k``, the total (:func:`railcert.reports.stats.runs_needed`) and
    further runs needed.
    """
    return run_evidence(run, alpha=alpha, targets=targets).requirements


def _causes(tally) -> tuple:
    """``(cause, count)`` in :data:`~railcert.harness.outcomes.CAUSES` order, then any other (``unknown``)."""
    known = [(cause, tally.causes[cause]) for cause in outcomes.CAUSES if tally.causes.get(cause)]
    other = sorted((str(cause), count) for cause, count in tally.causes.items() if cause not in outcomes.CAUSES)
    return tuple(known + other)


def _requirement(run: Run, tally, *, alpha: float, targets) -> RequirementEvidence:
    expect = [e for e in run.manifest.get("expect", []) if isinstance(e, dict)]
    n, k = tally.with_verdict, tally.failed
    upper = stats.clopper_pearson_upper(k, n, alpha) if n else None
    target_rows = []
    for rate in targets:
        total = stats.runs_needed(rate, alpha, k)
        target_rows.append(TargetEvidence(rate=float(rate), zero_failure_runs=stats.zero_failure_runs(rate, alpha),
                                          runs_needed=total, further_runs=max(0, total - n),
                                          shown=upper is not None and upper <= rate))
    rid = tally.requirement
    return RequirementEvidence(
        requirement=rid, text=str(run.manifest["requirements"].get(rid, "")),
        rules=tuple(_rule_text(e) for e in expect if e.get("requirement") == rid),
        cases=len(tally.case_outcomes), passed=tally.passed, failed=tally.failed,
        not_applicable=tally.not_applicable, crashed=tally.crashed, not_run=tally.not_run,
        with_verdict=n, verdict=tally.verdict, upper_bound=upper, alpha=float(alpha), targets=tuple(target_rows),
        causes=_causes(tally), failed_cases=tally.cases(outcomes.FAILED), crashed_cases=tally.cases(outcomes.CRASHED),
        not_run_cases=tally.cases(outcomes.NOT_RUN), tally=tally)


def run_evidence(run: Run, *, alpha: float = 0.05, targets: Sequence[float] = DEFAULT_TARGETS) -> RunEvidence:
    """Everything the report counts, from one :func:`tallies` of the run.

    Parameters
    ----------
    run : Run
    alpha : float, default 0.05
    targets : sequence of float

    Returns
    -------
    RunEvidence
    """
    run_tallies = tallies(run)
    cases = rows_by_case(run)
    per_case: dict = {case_id: [] for case_id in cases}
    for tally in run_tallies:
        for case_id, outcome in tally.case_outcomes:
            per_case[case_id].append((tally.requirement, outcome))
    case_outcomes = {case_id: case_outcome(row, [o for _, o in per_case[case_id]]) for case_id, row in cases.items()}
    counts = {outcome: sum(1 for o in case_outcomes.values() if o == outcome) for outcome in outcomes.OUTCOMES}
    crashed_without_requirement = sum(1 for case_id, o in case_outcomes.items()
                                      if o == outcomes.CRASHED and not per_case[case_id])
    return RunEvidence(
        requirements=tuple(_requirement(run, t, alpha=alpha, targets=targets) for t in run_tallies),
        case_outcomes=case_outcomes,
        requirement_outcomes={case_id: dict(pairs) for case_id, pairs in per_case.items()},
        case_counts=counts, expanded=None if run.expanded is None else len(run.expanded), results=len(run.rows),
        verdict=outcomes.run_verdict(run_tallies),
        exit_code=outcomes.exit_code(run_tallies, crashed_cases=crashed_without_requirement))


def failing_cases(run: Run, evidence: RunEvidence | None = None) -> list:
    """Rows of cases that ran to the end and failed a requirement (:func:`run_evidence`), in report order."""
    evidence = run_evidence(run) if evidence is None else evidence
    return [row for row in run.rows if evidence.case_outcomes.get(row["case_id"]) == outcomes.FAILED]


def crashed_cases(run: Run, evidence: RunEvidence | None = None) -> list:
    """Rows of cases that crashed (:func:`run_evidence`), in report order."""
    evidence = run_evidence(run) if evidence is None else evidence
    return [row for row in run.rows if evidence.case_outcomes.get(row["case_id"]) == outcomes.CRASHED]


# --- files ------------------------------------------------------------------------------

#: The report's own files: the manifest records their hashes after they are written, so they are not checked.
REPORT_FILES = ("report.html", "report.pdf")
#: FileCheck.status of the report's own files.
THIS_DOCUMENT = "this document"


def _manifest_files(manifest: dict) -> list:
    """``(name, sha256)`` of the manifest's ``files``: an object ``{name: sha256}`` (or a list of
    ``{"path", "sha256"}`` entries)."""
    files = manifest.get("files") or {}
    if isinstance(files, dict):
        return [(str(name), str(digest)) for name, digest in files.items()]
    return [(str(entry.get("path", "")), str(entry.get("sha256", ""))) for entry in files if isinstance(entry, dict)]


def check_files(run: Run, *, skip: Iterable[str] = REPORT_FILES) -> list:
    """Compare the SHA-256 of each file the manifest lists with the file on disk.

    Parameters
    ----------
    run : Run or path-like
        A loaded run, or a run directory (only its manifest is read: a
        tampered run can be checked before its tables are).
    skip : iterable of str
        Names not checked: the report's own files, whose hashes the manifest
        records after they are written (status ``"this document"``).

    Returns
    -------
    list of FileCheck
        In the manifest's order; ``status`` is ``"ok"``, ``"modified"``,
        ``"missing"``, ``"outside the run directory"`` or ``"this document"``.
    """
    if isinstance(run, Run):
        run_dir, manifest = run.run_dir, run.manifest
    else:
        run_dir = Path(run)
        manifest = load_manifest(run_dir)
    root = run_dir.resolve()
    checks = []
    for name, expected in _manifest_files(manifest):
        path = (run_dir / name).resolve()
        if name in skip:
            checks.append(FileCheck(name, expected, None, THIS_DOCUMENT))
        elif root != path and root not in path.parents:
            checks.append(FileCheck(name, expected, None, "outside the run directory"))
        elif not path.is_file():
            checks.append(FileCheck(name, expected, None, "missing"))
        else:
            actual = sha256_file(path)
            checks.append(FileCheck(name, expected, actual, "ok" if actual == expected.lower() else "modified"))
    return checks


def modified_files(checks: Iterable[FileCheck]) -> list:
    """The checks of :func:`check_files` that failed: missing, modified or outside the run directory."""
    return [check for check in checks if check.status not in ("ok", THIS_DOCUMENT)]


def verified_files(checks: Iterable[FileCheck]) -> frozenset[str]:
    """The names of the files :func:`check_files` found as recorded (status ``"ok"``)."""
    return frozenset(check.name for check in checks if check.status == "ok")


def artefact_dir(run: Run, case_id: str) -> Path | None:
    """``DIR/artefacts/<case_id>/`` if it exists and the id is a plain name (no ``/``, no ``..``), else ``None``."""
    if not isinstance(case_id, str) or not _SAFE_ID.match(case_id):
        return None
    path = run.run_dir / "artefacts" / case_id
    return path if path.is_dir() else None


def birdseye_path(run: Run, case_id: str) -> Path | None:
    """``DIR/artefacts/<case_id>/birdseye.json`` if it exists (see :func:`artefact_dir`), else ``None``."""
    folder = artefact_dir(run, case_id)
    path = None if folder is None else folder / "birdseye.json"
    return path if path is not None and path.is_file() else None
