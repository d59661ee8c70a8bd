"""The run history: every finished run of a campaign, one row per case and requirement, in SQL.

One code path (SQLAlchemy Core) serves two back ends:

* an embedded SQLite file (the default, ``runs/history.sqlite``), for one
  machine;
* a PostgreSQL server (``postgresql://user@host:port/db``), for a CI farm
  whose nightly jobs share one history.

Tables (schema version :data:`SCHEMA_VERSION`, see :data:`MIGRATIONS`)::

    schema_version  version, applied_utc                 one row per migration applied
    runs            id (the run's document id), campaign, scenario_sha256,
                    created_utc, railcert_version, git_commit, git_dirty,
                    detector_name, detector_version, engine, environment_key
                    (the determinism key), verdict, requirements (JSON),
                    run_dir, cases, added_utc
    cases           run_id, case_id, passed, first_detection_m,
                    first_visible_m, false_alarms, total_s, params (JSON), replay,
                    input_key, record (the sealed case record), artefacts
                    (JSON: run-directory path -> SHA-256 of the case's files)
    outcomes        run_id, case_id, requirement, outcome, cause
    tags            name, run_id, tagged_utc                  a tag names one run

A run is added in one transaction, so a reader or a second writer sees all of
it or nothing; SQLite writers queue behind ``BEGIN IMMEDIATE`` and PostgreSQL
serialises the schema migration with an advisory lock, so two processes adding
at once both land.  Adding a run that is already there is a no-op; adding a run
directory that was finished again (a resumed night) replaces its earlier run.

:func:`stored_cases` finds, by input key (:mod:`railcert.harness.history.reuse`),
the newest stored case of the same inputs: ``railcert run --history`` takes it
instead of simulating the case again.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable, Mapping

import sqlalchemy as sa
from sqlalchemy import event, exc

from railcert.harness import outcomes
from railcert.harness.errors import RailcertError
from railcert.harness.history.settings import DEFAULT_HISTORY, LAST_GREEN
from railcert.harness.rundir import CaseRecordError, open_record

__all__ = [
    "DEFAULT_HISTORY", "SCHEMA_VERSION", "MIGRATIONS", "LAST_GREEN",
    "HistoryError", "HistorySchemaError", "HistoryCorruptError", "RunNotFoundError", "RunReadError",
    "CaseData", "RunData", "RunInfo", "History", "open_history",
    "read_run", "add_run", "list_runs", "tag_run", "resolve", "load_run", "StoredCase", "stored_cases",
]



class HistoryError(RailcertError):
    """The history cannot be opened or does not hold what was asked for."""


class HistorySchemaError(HistoryError):
    """The history was written by a newer railcert (a schema version this one does not know)."""


class HistoryCorruptError(HistoryError):
    """The history file is not a database or is damaged."""


class RunNotFoundError(HistoryError):
    """A run reference (directory, id, prefix, tag) names no run, or several."""


class RunReadError(HistoryError):
    """A run directory lacks the files of a finished run."""


# --- schema -----------------------------------------------------------------------------------------------

_META = sa.MetaData()

_SCHEMA_VERSION_TABLE = sa.Table(
    "schema_version", _META,
    sa.Column("version", sa.Integer, primary_key=True),
    sa.Column("applied_utc", sa.String(32), nullable=False),
)
_RUNS = sa.Table(
    "runs", _META,
    sa.Column("id", sa.String(64), primary_key=True),
    sa.Column("campaign", sa.String(200), nullable=False, index=True),
    sa.Column("scenario_sha256", sa.String(64), nullable=False),
    sa.Column("created_utc", sa.String(32), nullable=False),
    sa.Column("railcert_version", sa.String(64)),
    sa.Column("git_commit", sa.String(64)),
    sa.Column("git_dirty", sa.Boolean),
    sa.Column("detector_name", sa.String(200)),
    sa.Column("detector_version", sa.String(64)),
    sa.Column("engine", sa.String(64)),
    sa.Column("environment_key", sa.Text),
    sa.Column("verdict", sa.String(16), nullable=False),
    sa.Column("requirements", sa.Text, nullable=False),
    sa.Column("run_dir", sa.Text, nullable=False),
    sa.Column("cases", sa.Integer, nullable=False),
    sa.Column("added_utc", sa.String(32), nullable=False),
)
_CASES = sa.Table(
    "cases", _META,
    sa.Column("run_id", sa.String(64), sa.ForeignKey("runs.id"), primary_key=True),
    sa.Column("case_id", sa.String(64), primary_key=True),
    sa.Column("passed", sa.Boolean),
    sa.Column("first_detection_m", sa.Float(precision=53)),
    sa.Column("first_visible_m", sa.Float(precision=53)),
    sa.Column("false_alarms", sa.Integer),
    sa.Column("total_s", sa.Float(precision=53)),
    sa.Column("params", sa.Text, nullable=False),
    sa.Column("replay", sa.Text),
    # schema version 3 (re-use): a history made before has them added by _migrate_3
    sa.Column("input_key", sa.String(64)),
    sa.Column("record", sa.Text),
    sa.Column("artefacts", sa.Text),
)
_OUTCOMES = sa.Table(
    "outcomes", _META,
    sa.Column("run_id", sa.String(64), sa.ForeignKey("runs.id"), primary_key=True),
    sa.Column("case_id", sa.String(64), primary_key=True),
    sa.Column("requirement", sa.String(200), primary_key=True),
    sa.Column("outcome", sa.String(16), nullable=False),
    sa.Column("cause", sa.String(32)),
)
_TAGS = sa.Table(
    "tags", _META,
    sa.Column("name", sa.String(200), primary_key=True),
    sa.Column("run_id", sa.String(64), sa.ForeignKey("runs.id"), nullable=False),
    sa.Column("tagged_utc", sa.String(32), nullable=False),
)


def _migrate_1(connection) -> None:
    """Runs, their cases and per-requirement outcomes."""
    for table in (_RUNS, _CASES, _OUTCOMES):
        table.create(connection, checkfirst=True)


def _migrate_2(connection) -> None:
    """Tags (``railcert history tag``) and the index that ``last-green`` and ``list --campaign`` read."""
    _TAGS.create(connection, checkfirst=True)
    # plain DDL, not an sa.Index: that would attach itself to the runs table and so to migration 1's CREATE TABLE
    connection.execute(sa.text("CREATE INDEX IF NOT EXISTS ix_runs_campaign_created ON runs (campaign, created_utc)"))


#: The columns schema version 3 adds to ``cases`` (their types are those of the ``cases`` table).
_REUSE_COLUMNS = ("input_key", "record", "artefacts")


def _migrate_3(connection) -> None:
    """Re-use (issue 16): per case its input key, its sealed record and its artefacts' hashes, and the index
    :func:`stored_cases` reads.  A history made by migration 1 of this release has the columns already."""
    present = {column["name"] for column in sa.inspect(connection).get_columns("cases")}
    for name in _REUSE_COLUMNS:
        if name not in present:
            kind = _CASES.c[name].type.compile(dialect=connection.dialect)
            connection.execute(sa.text(f"ALTER TABLE cases ADD COLUMN {name} {kind}"))
    connection.execute(sa.text("CREATE INDEX IF NOT EXISTS ix_cases_input_key ON cases (input_key)"))


#: (version, migration): applied in order, each once, in the transaction that records it.
MIGRATIONS = ((1, _migrate_1), (2, _migrate_2), (3, _migrate_3))
#: The schema version this railcert writes and reads.
SCHEMA_VERSION = MIGRATIONS[-1][0]


def _utc_now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


# --- opening --------------------------------------------------------------------------------------------

def _url_of(history: str | os.PathLike) -> tuple[str, str]:
    """(SQLAlchemy URL, how to name the history in messages)."""
    text = os.fspath(history)
    if text.startswith(("postgresql://", "postgresql+psycopg://", "postgres://")):
        # psycopg 3 is the one PostgreSQL driver railcert installs; the URL may name it or not
        rest = text.split("://", 1)[1]
        shown = sa.engine.make_url("postgresql://" + rest).render_as_string(hide_password=True)
        return "postgresql+psycopg://" + rest, shown
    if "://" in text:
        raise HistoryError(f"history={text}: not a SQLite file path nor a postgresql:// URL; give a file such as "
                           f"{DEFAULT_HISTORY} or postgresql://user@host:5432/railcert")
    return "sqlite:///" + str(Path(text)), text


class History:
    """An open history (SQLite file or PostgreSQL database), migrated to :data:`SCHEMA_VERSION`.

    Use :func:`open_history`; close with :meth:`close` or a ``with`` block.
    """

    def __init__(self, history: str | os.PathLike = DEFAULT_HISTORY, *, create: bool = True) -> None:
        url, self.name = _url_of(history)
        self.is_sqlite = url.startswith("sqlite")
        if self.is_sqlite:
            path = Path(os.fspath(history))
            if not create and not path.is_file():
                # a command that only reads (railcert diff) leaves no empty history behind a mistyped path
                raise HistoryError(f"history={self.name}: no such file; add runs to it first (railcert history add "
                                   "RUN), or give the --history that holds them")
            path.parent.mkdir(parents=True, exist_ok=True)
            # a second writer waits for the first (up to a minute) instead of failing with "database is locked"
            self.engine = sa.create_engine(url, connect_args={"timeout": 60}, poolclass=sa.pool.NullPool)

            @event.listens_for(self.engine, "connect")
            def _no_implicit_transactions(dbapi_connection, record) -> None:
                # SQLAlchemy's pysqlite recipe: let the "begin" hook below start every transaction, so that
                # all of them take the write lock up front (no deadlock of two readers upgrading to writers)
                dbapi_connection.isolation_level = None

            @event.listens_for(self.engine, "begin")
            def _begin_immediate(connection) -> None:
                connection.exec_driver_sql("BEGIN IMMEDIATE")
        else:
            self.engine = sa.create_engine(url, poolclass=sa.pool.NullPool)
        try:
            self._migrate()
        except exc.DatabaseError as error:
            self.engine.dispose()
            raise self._database_error(error) from None
        except exc.OperationalError as error:
            self.engine.dispose()
            raise self._database_error(error) from None

    def _database_error(self, error: Exception) -> HistoryError:
        detail = str(getattr(error, "orig", error)).strip().splitlines()[0]
        if self.is_sqlite:
            return HistoryCorruptError(
                f"history={self.name}: cannot be read as a SQLite history ({detail}); the file is damaged or not "
                "a history: move it aside and add the runs again (railcert history add RUN), or give another "
                "--history")
        return HistoryError(f"history={self.name}: the PostgreSQL history cannot be used ({detail}); check that "
                            "the server runs, the database exists and the URL's user may create tables")

    def _migrate(self) -> None:
        with self.engine.begin() as connection:
            if not self.is_sqlite:
                # one migrating process at a time; the lock ends with the transaction
                connection.execute(sa.text("SELECT pg_advisory_xact_lock(7217001)"))
            _SCHEMA_VERSION_TABLE.create(connection, checkfirst=True)
            applied = {row[0] for row in connection.execute(sa.select(_SCHEMA_VERSION_TABLE.c.version))}
            newest = max(applied, default=0)
            if newest > SCHEMA_VERSION:
                raise HistorySchemaError(
                    f"history={self.name}: schema_version={newest} is newer than this railcert reads "
                    f"(schema_version={SCHEMA_VERSION}); a history is never downgraded: upgrade railcert, or give "
                    "another --history")
            for version, migration in MIGRATIONS:
                if version not in applied:
                    migration(connection)
                    connection.execute(sa.insert(_SCHEMA_VERSION_TABLE).values(version=version,
                                                                               applied_utc=_utc_now()))

    def schema_version(self) -> int:
        with self.engine.connect() as connection:
            return connection.execute(sa.select(sa.func.max(_SCHEMA_VERSION_TABLE.c.version))).scalar_one()

    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> "History":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def _run(self, work):
        """Run ``work(connection)`` in one transaction, turning driver errors into one-line HistoryErrors."""
        try:
            with self.engine.begin() as connection:
                return work(connection)
        except (exc.OperationalError, exc.DatabaseError) as error:
            if isinstance(error, exc.IntegrityError):
                raise
            raise self._database_error(error) from None


def open_history(history: "History | str | os.PathLike | None" = None, *, create: bool = True) -> History:
    """An open :class:`History` for a path, a URL, ``None`` (:data:`DEFAULT_HISTORY`) or an open one;
    ``create=False`` refuses a SQLite file that does not exist."""
    if isinstance(history, History):
        return history
    return History(DEFAULT_HISTORY if history is None else history, create=create)


class _Borrowed:
    """``with _Borrowed(history) as h``: open it when given a path or URL (and close it after), else lend it."""

    def __init__(self, history, *, create: bool = True) -> None:
        self.given = history
        self.create = create
        self.history = None

    def __enter__(self) -> History:
        self.history = open_history(self.given, create=self.create)
        return self.history

    def __exit__(self, *exc_info) -> None:
        if self.history is not self.given:
            self.history.close()


# --- what a run holds ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CaseData:
    """One case of a run: its parameters, replay command, metrics and per-requirement outcome and cause."""

    case_id: str
    params: Mapping
    replay: str | None
    passed: bool | None
    first_detection_m: float | None
    first_visible_m: float | None
    false_alarms: int | None
    total_s: float | None
    outcomes: Mapping           #: requirement -> (outcome, cause or None)


@dataclass(frozen=True)
class RunInfo:
    """One row of the ``runs`` table."""

    id: str
    campaign: str
    scenario_sha256: str
    created_utc: str
    railcert_version: str | None
    git_commit: str | None
    git_dirty: bool | None
    detector_name: str | None
    detector_version: str | None
    engine: str | None
    environment_key: str | None
    verdict: str
    requirements: Mapping       #: requirement id -> text
    run_dir: str
    cases: int
    added_utc: str | None = None
    tags: tuple = ()


@dataclass(frozen=True)
class RunData:
    """A run as the diff reads it: its :class:`RunInfo` and its cases in run order."""

    info: RunInfo
    cases: Mapping = field(default_factory=dict)   #: case_id -> CaseData, in run order

    def rows_by_case(self) -> dict:
        """Result rows in the shape of :func:`railcert.harness.outcomes.tally` (outcome columns only)."""
        rows = {}
        for case_id, case in self.cases.items():
            row = {}
            for requirement, (outcome, cause) in case.outcomes.items():
                row[outcomes.outcome_column(requirement)] = outcome
                row[outcomes.cause_column(requirement)] = cause
            rows[case_id] = row
        return rows

    def requirements_by_case(self) -> dict:
        return {case_id: tuple(case.outcomes) for case_id, case in self.cases.items()}

    def tallies(self) -> tuple:
        """:func:`railcert.harness.outcomes.tally_run` of this run."""
        return outcomes.tally_run(list(self.info.requirements), self.rows_by_case(), self.requirements_by_case())


def _finite(value) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _none_if_nan(value):
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def _json_value(value):
    """Case parameters as JSON: numpy scalars and arrays as Python values, non-finite floats as strings."""
    if hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return [_json_value(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _json_value(v) for k, v in value.items()}
    return value


def _table(path: Path) -> list[dict]:
    import pyarrow.parquet as pq  # pyarrow: only when a run directory is read (keeps `railcert --help` fast)

    return pq.read_table(path).to_pylist()


def scenario_hash(manifest: Mapping) -> str:
    """SHA-256 over the SHA-256 of the run's scenario files, in load order (paths left out: they are relative to
    wherever the run started)."""
    digests = [entry["sha256"] for entry in manifest.get("scenario_files", ())]
    return hashlib.sha256("\n".join(digests).encode()).hexdigest()


def read_run(run_dir: str | os.PathLike) -> RunData:
    """The :class:`RunData` of a finished run directory (``manifest.json``, ``results.parquet``,
    ``cases.parquet``, ``timings.parquet``).

    Raises
    ------
    RunReadError
        A file is missing or the manifest is not complete (the run did not finish writing).
    """
    out = Path(run_dir)
    manifest_path = out / "manifest.json"
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError) as error:
        raise RunReadError(f"run={out}: {manifest_path.name} cannot be read ({error.__class__.__name__}: {error}); "
                           "give the --out folder of a finished `railcert run`") from None
    if not manifest.get("complete"):
        raise RunReadError(f"run={out}: manifest.json complete={manifest.get('complete')!r}: the run did not finish "
                           "writing; run the same `railcert run` command again to finish it")
    try:
        results = _table(out / "results.parquet")
        cases = _table(out / "cases.parquet")
        timings = _table(out / "timings.parquet") if (out / "timings.parquet").exists() else []
    except OSError as error:
        raise RunReadError(f"run={out}: {error}; give the --out folder of a finished `railcert run`") from None
    identity = manifest.get("identity") or {}
    detector = identity.get("detector") or {}
    git = identity.get("git") or {}
    determinism = identity.get("determinism") or {}
    requirements = dict(manifest.get("requirements") or {})
    results_by_case = {row["case_id"]: row for row in results}
    total_s = {row["case_id"]: row.get("total_s") for row in timings if "case_id" in row}
    data = {}
    for case in cases:
        case_id = case["case_id"]
        row = results_by_case.get(case_id)
        listed = tuple(case.get("requirements") or requirements)
        # sorted by name, as the history stores them (JSON with sorted keys): the same diff from either source
        params = {k: _json_value(case[k]) for k in sorted(case) if k not in ("case_id", "requirements", "seed")}
        data[case_id] = CaseData(
            case_id=case_id, params=params,
            replay=row.get("replay") if row else None,
            passed=_none_if_nan(row.get("passed")) if row else None,
            first_detection_m=_finite(row.get("first_detection_m")) if row else None,
            first_visible_m=_finite(row.get("first_visible_m")) if row else None,
            false_alarms=int(row["false_alarms"]) if row and row.get("false_alarms") is not None else None,
            total_s=_finite(total_s.get(case_id)),
            outcomes={req: (outcomes.row_outcome(row, req),
                            row.get(outcomes.cause_column(req)) if row else None)
                      for req in requirements if req in listed})
    info = RunInfo(
        id=manifest["document_id"], campaign=manifest["campaign"], scenario_sha256=scenario_hash(manifest),
        created_utc=identity.get("created_utc") or "", railcert_version=identity.get("railcert_version"),
        git_commit=git.get("commit"), git_dirty=git.get("dirty"),
        detector_name=detector.get("name") or manifest.get("detector"), detector_version=detector.get("version"),
        engine=manifest.get("engine"), environment_key=determinism.get("key"), verdict=manifest["verdict"],
        requirements=requirements, run_dir=str(out.resolve()), cases=len(data))
    # case id order, as the history returns them (the diff's tables list cases in this order)
    return RunData(info=info, cases=dict(sorted(data.items())))


def _case_evidence(out: Path, case_ids: Iterable[str]) -> dict[str, dict]:
    """Per case of a finished run directory what re-use needs: ``input_key`` and ``record`` (the sealed case
    record as written) -- both None where the record is unreadable or has no input key (an older run) -- and
    ``artefacts`` (JSON: path -> SHA-256 from the manifest of the case's files under ``artefacts/<case_id>/``)."""
    try:
        files = json.loads((out / "manifest.json").read_text()).get("files") or {}
    except (OSError, ValueError):
        files = {}
    evidence = {}
    for case_id in case_ids:
        path = out / "cases" / f"{case_id}.json"
        key, text = None, None
        try:
            record = open_record(path)
            if isinstance(record.get("input_key"), str):
                key, text = record["input_key"], path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError, CaseRecordError):
            pass  # not re-usable: the case is stored for the diff only
        prefix = f"artefacts/{case_id}/"
        artefacts = {name: digest for name, digest in sorted(files.items()) if name.startswith(prefix)}
        evidence[case_id] = {"input_key": key, "record": text, "artefacts": json.dumps(artefacts, sort_keys=True)}
    return evidence


# --- writing and reading the history ----------------------------------------------------------------------------

def add_run(history: History | str | os.PathLike | None, run_dir: str | os.PathLike) -> str:
    """Add a finished run directory to the history; return its id (the run's document id).

    Adding a run that is already there changes nothing and returns its id.
    """
    run = read_run(run_dir)
    info = run.info
    evidence = _case_evidence(Path(run_dir), run.cases)
    superseded: list = []
    with _Borrowed(history) as store:
        def work(connection) -> None:
            superseded.clear()  # a retried transaction starts afresh
            present = connection.execute(sa.select(_RUNS.c.id).where(_RUNS.c.id == info.id)).first()
            if present:
                return
            # a run directory holds one run: finishing it again (a resumed night) supersedes the run added before,
            # and the earlier run's tags follow it
            for (old,) in connection.execute(sa.select(_RUNS.c.id).where(_RUNS.c.run_dir == info.run_dir)).all():
                superseded.append(old)
            connection.execute(sa.insert(_RUNS).values(
                id=info.id, campaign=info.campaign, scenario_sha256=info.scenario_sha256,
                created_utc=info.created_utc, railcert_version=info.railcert_version, git_commit=info.git_commit,
                git_dirty=info.git_dirty, detector_name=info.detector_name, detector_version=info.detector_version,
                engine=info.engine, environment_key=info.environment_key, verdict=info.verdict,
                requirements=json.dumps(dict(info.requirements), sort_keys=True), run_dir=info.run_dir,
                cases=info.cases, added_utc=_utc_now()))
            if run.cases:
                connection.execute(sa.insert(_CASES), [
                    {"run_id": info.id, "case_id": c.case_id, "passed": c.passed,
                     "first_detection_m": c.first_detection_m, "first_visible_m": c.first_visible_m,
                     "false_alarms": c.false_alarms, "total_s": c.total_s,
                     "params": json.dumps(dict(c.params), sort_keys=True), "replay": c.replay,
                     **evidence[c.case_id]}
                    for c in run.cases.values()])
                outcome_rows = [{"run_id": info.id, "case_id": c.case_id, "requirement": req, "outcome": outcome,
                                 "cause": cause}
                                for c in run.cases.values() for req, (outcome, cause) in c.outcomes.items()]
                if outcome_rows:
                    connection.execute(sa.insert(_OUTCOMES), outcome_rows)
            for old in superseded:
                connection.execute(sa.update(_TAGS).where(_TAGS.c.run_id == old).values(run_id=info.id))
                for table in (_OUTCOMES, _CASES):
                    connection.execute(sa.delete(table).where(table.c.run_id == old))
                connection.execute(sa.delete(_RUNS).where(_RUNS.c.id == old))

        try:
            store._run(work)
        except exc.IntegrityError:
            # a second process added the very same run between our check and our insert: it is there
            pass
    return info.id


def _info_of(row, tags: Iterable[str] = ()) -> RunInfo:
    values = dict(row._mapping)
    values["requirements"] = json.loads(values["requirements"])
    return RunInfo(**values, tags=tuple(sorted(tags)))


def _tags_by_run(connection) -> dict:
    tags: dict = {}
    for name, run_id in connection.execute(sa.select(_TAGS.c.name, _TAGS.c.run_id)):
        tags.setdefault(run_id, []).append(name)
    return tags


#: Run order everywhere: by creation time, the id breaking ties (so every back end lists the same order).
_ORDER = (_RUNS.c.created_utc, _RUNS.c.id)


def list_runs(history: History | str | os.PathLike | None, campaign: str | None = None) -> list[RunInfo]:
    """The runs of the history (of ``campaign`` only, if given), oldest first, with their tags."""
    with _Borrowed(history) as store:
        def work(connection):
            query = sa.select(_RUNS).order_by(*_ORDER)
            if campaign is not None:
                query = query.where(_RUNS.c.campaign == campaign)
            tags = _tags_by_run(connection)
            return [_info_of(row, tags.get(row.id, ())) for row in connection.execute(query)]

        return store._run(work)


def _match(connection, ref: str, campaign: str | None, exclude: tuple) -> str:
    """The run id that ``ref`` names (see :func:`resolve`)."""
    text = str(ref)
    scoped = (lambda query: query.where(_RUNS.c.campaign == campaign)) if campaign else (lambda query: query)
    path = Path(text)
    if path.is_dir():
        run_dir = str(path.resolve())
        rows = connection.execute(scoped(sa.select(_RUNS.c.id).where(_RUNS.c.run_dir == run_dir)
                                         .order_by(*_ORDER))).all()
        if rows:
            return rows[-1].id
        try:
            manifest = json.loads((path / "manifest.json").read_text())
        except (OSError, ValueError):
            manifest = {}
        document = manifest.get("document_id")
        if document and connection.execute(sa.select(_RUNS.c.id).where(_RUNS.c.id == document)).first():
            return document
        raise RunNotFoundError(f"run={text}: this run directory is not in the history; add it first "
                               f"(railcert history add {text})")
    if text == LAST_GREEN:
        query = scoped(sa.select(_RUNS.c.id).where(_RUNS.c.verdict == "PASS"))
        if exclude:
            query = query.where(_RUNS.c.run_dir.not_in([str(Path(p).resolve()) for p in exclude]))
        row = connection.execute(query.order_by(*(c.desc() for c in _ORDER))).first()
        if row is None:
            where = f" of campaign={campaign}" if campaign else ""
            raise RunNotFoundError(f"ref={LAST_GREEN}: no run{where} in the history has verdict PASS; tag a baseline "
                                   "(railcert history tag RUN NAME) and name it instead")
        return row.id
    tagged = connection.execute(sa.select(_TAGS.c.run_id).where(_TAGS.c.name == text)).first()
    if tagged is not None:
        return tagged.run_id
    matches = [row.id for row in connection.execute(
        scoped(sa.select(_RUNS.c.id).where(_RUNS.c.id.like(text.replace("%", "").replace("_", "\\_") + "%",
                                                             escape="\\"))))]
    if len(matches) == 1:
        return matches[0]
    if not matches:
        raise RunNotFoundError(f"ref={text}: no run directory, run id, id prefix or tag of that name in the history; "
                               "`railcert history list` shows the ids and tags")
    raise RunNotFoundError(f"ref={text}: the prefix matches {len(matches)} runs ({', '.join(sorted(matches)[:5])}"
                           f"{' ...' if len(matches) > 5 else ''}); give more characters of the id")


def resolve(history: History | str | os.PathLike | None, ref: str | os.PathLike, *, campaign: str | None = None,
            exclude: Iterable = ()) -> RunInfo:
    """The run that ``ref`` names.

    ``ref`` is a run directory already in the history, a run id or a unique
    prefix of one, a tag, or ``last-green`` (the newest run whose verdict is
    PASS; of ``campaign`` when given, not counting the run directories in
    ``exclude``).

    Raises
    ------
    RunNotFoundError
        Nothing, or more than one run, matches.
    """
    exclude = tuple(exclude)
    with _Borrowed(history) as store:
        def work(connection):
            run_id = _match(connection, ref, campaign, exclude)
            row = connection.execute(sa.select(_RUNS).where(_RUNS.c.id == run_id)).one()
            tags = [r.name for r in connection.execute(sa.select(_TAGS.c.name).where(_TAGS.c.run_id == run_id))]
            return _info_of(row, tags)

        return store._run(work)


def tag_run(history: History | str | os.PathLike | None, run_id_or_dir: str | os.PathLike, tag: str) -> RunInfo:
    """Point ``tag`` at a run (a tag names one run; tagging again moves it); return the run.

    A run directory not yet in the history is added first.
    """
    name = str(tag)
    if not name or name == LAST_GREEN or any(ch.isspace() for ch in name):
        raise HistoryError(f"tag={name!r}: a tag is one word other than {LAST_GREEN!r} (that name is computed); "
                           "choose e.g. baseline or release-1.2")
    with _Borrowed(history) as store:
        if Path(str(run_id_or_dir)).is_dir():
            add_run(store, run_id_or_dir)
        run = resolve(store, run_id_or_dir)

        def work(connection) -> None:
            connection.execute(sa.delete(_TAGS).where(_TAGS.c.name == name))
            connection.execute(sa.insert(_TAGS).values(name=name, run_id=run.id, tagged_utc=_utc_now()))

        store._run(work)
        return resolve(store, run.id)


def load_run(history: History | str | os.PathLike | None, ref: str | os.PathLike, *, campaign: str | None = None,
             exclude: Iterable = ()) -> RunData:
    """The :class:`RunData` of the run ``ref`` names (see :func:`resolve`), read from the history."""
    with _Borrowed(history) as store:
        info = resolve(store, ref, campaign=campaign, exclude=exclude)

        def work(connection):
            by_case: dict = {}
            for row in connection.execute(sa.select(_OUTCOMES).where(_OUTCOMES.c.run_id == info.id)
                                          .order_by(_OUTCOMES.c.case_id, _OUTCOMES.c.requirement)):
                by_case.setdefault(row.case_id, {})[row.requirement] = (row.outcome, row.cause)
            cases = {}
            for row in connection.execute(sa.select(_CASES).where(_CASES.c.run_id == info.id)):
                cases[row.case_id] = CaseData(
                    case_id=row.case_id, params=json.loads(row.params), replay=row.replay, passed=row.passed,
                    first_detection_m=row.first_detection_m, first_visible_m=row.first_visible_m,
                    false_alarms=row.false_alarms, total_s=row.total_s,
                    outcomes={req: by_case[row.case_id][req]
                              for req in info.requirements if req in by_case.get(row.case_id, {})})
            return cases

        cases = store._run(work)
    return RunData(info=info, cases=dict(sorted(cases.items())))


# --- re-use ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class StoredCase:
    """A stored case found by its input key: where it ran and what re-using it needs."""

    input_key: str
    run_id: str
    run_dir: str          #: the run directory it was added from (its artefacts are read there)
    case_id: str
    record: str           #: the sealed case record, as the run wrote it
    artefacts: Mapping    #: run-directory path -> SHA-256 of the case's artefact files


#: Input keys per query: well below SQLite's and PostgreSQL's limits on bound parameters.
_KEYS_PER_QUERY = 500


def stored_cases(history: History | str | os.PathLike | None, input_keys: Iterable[str]) -> dict[str, StoredCase]:
    """The newest stored case (by its run's creation time) of each of ``input_keys`` the history holds.

    Raises
    ------
    HistoryError
        The history cannot be opened (a SQLite file that does not exist, an unreachable server).
    """
    keys = sorted(set(input_keys))
    found: dict[str, StoredCase] = {}
    # a mistyped SQLite path is refused (HistoryError), not created empty
    with _Borrowed(history, create=False) as store:
        def work(connection) -> None:
            found.clear()  # a retried transaction starts afresh
            for start in range(0, len(keys), _KEYS_PER_QUERY):
                query = (sa.select(_CASES.c.input_key, _CASES.c.run_id, _RUNS.c.run_dir, _CASES.c.case_id,
                                   _CASES.c.record, _CASES.c.artefacts)
                         .join(_RUNS, _RUNS.c.id == _CASES.c.run_id)
                         .where(_CASES.c.input_key.in_(keys[start:start + _KEYS_PER_QUERY]),
                                _CASES.c.record.is_not(None))
                         .order_by(*(c.desc() for c in _ORDER)))
                for row in connection.execute(query):
                    if row.input_key not in found:
                        found[row.input_key] = StoredCase(
                            input_key=row.input_key, run_id=row.run_id, run_dir=row.run_dir, case_id=row.case_id,
                            record=row.record, artefacts=json.loads(row.artefacts or "{}"))

        store._run(work)
    return found
