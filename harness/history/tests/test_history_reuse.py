"""railcert run --history: cases whose inputs did not change are taken from the history (issue 16, "Only re-run
what changed"), on SQLite and on a real PostgreSQL server."""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from railcert.harness.history.store import SCHEMA_VERSION, add_run, open_history

#: The entry point of conftest.py's toy distribution (the reference detector blind to lying persons).
TOY_DETECTOR = "toy-misses-lying"


def railcert_run(scenario, out, env, *extra) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "railcert", "run", str(scenario), "--workers", "1", "--engine",
                           "open3d", "--out", str(out), *extra],
                          capture_output=True, text=True, env=env, timeout=600, cwd=Path(scenario).parent)


@pytest.fixture
def pinned_env(toy_env, tmp_path) -> dict:
    """The toy environment with the checkout's git state pinned to an empty commit of its own: other engineers
    editing the checkout during the test must not change the input keys (their diff is part of them)."""
    repo = tmp_path / "pinned-git"
    git = {**toy_env, "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@example.org", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@example.org"}
    subprocess.run(["git", "init", "-q", str(repo)], check=True, env=git)
    subprocess.run(["git", "-C", str(repo), "commit", "-q", "--allow-empty", "-m", "pinned"], check=True, env=git)
    return {**toy_env, "GIT_DIR": str(repo / ".git")}


def _rows(run_dir) -> list[dict]:
    return pq.read_table(run_dir / "results.parquet").to_pylist()


def _records(run_dir) -> dict[str, dict]:
    return {path.stem: json.loads(path.read_text()) for path in sorted((run_dir / "cases").glob("*.json"))}


def _run(scenario, out, env, *extra) -> subprocess.CompletedProcess:
    result = railcert_run(scenario, out, env, *extra)
    assert result.returncode in (0, 1) and "verdict" in result.stdout, result.stdout + result.stderr
    return result


def test_an_unchanged_run_is_taken_whole_from_the_history(tmp_path, pinned_env, write_tiny, history_url):
    scenario = write_tiny(tmp_path / "scenarios" / "tiny.yaml")
    first = tmp_path / "first"
    _run(scenario, first, pinned_env, "--detector", TOY_DETECTOR)  # lying persons missed: failing cases
    run_id = add_run(history_url, first)
    again = _run(scenario, tmp_path / "again", pinned_env, "--detector", TOY_DETECTOR, "--history", history_url)
    assert "4 cases, 4 from the history" in again.stdout, again.stdout + again.stderr
    assert again.stderr.count("taken from the history") == 1
    before, after = _rows(first), _rows(tmp_path / "again")
    # nothing was simulated again: every case names the run that simulated it ...
    assert [row["reused_from"] for row in after] == [run_id] * 4
    # ... and every other value of results.parquet is the first run's
    assert [{k: v for k, v in row.items() if k != "reused_from"} for row in after] == before
    records = _records(tmp_path / "again")
    assert {case_id: r["input_key"] for case_id, r in records.items()} == \
        {case_id: r["input_key"] for case_id, r in _records(first).items()}
    # the failing cases' artefacts came along, byte for byte, and the run's evidence lists them
    failing = [row["case_id"] for row in before if row["passed"] is False]
    assert len(failing) == 2
    for case_id in failing:
        name = f"artefacts/{case_id}/birdseye.json"
        assert (tmp_path / "again" / name).read_bytes() == (first / name).read_bytes()
        assert name in json.loads((tmp_path / "again" / "manifest.json").read_text())["files"]
    junit = (tmp_path / "again" / "junit.xml").read_text()
    assert junit.count("<testcase") == 4 and junit.count("<failure") == 2

    # --rerun-all simulates every case
    rerun = _run(scenario, tmp_path / "rerun", pinned_env, "--detector", TOY_DETECTOR, "--history", history_url,
                 "--rerun-all")
    assert "from the history" not in rerun.stdout and "reused_from" not in pq.read_schema(
        tmp_path / "rerun" / "results.parquet").names
    assert _rows(tmp_path / "rerun") == before


def test_another_detector_version_reruns_everything(tmp_path, pinned_env, write_tiny, toy_site):
    history = str(tmp_path / "history.sqlite")
    scenario = write_tiny(tmp_path / "scenarios" / "tiny.yaml")
    _run(scenario, tmp_path / "v1", pinned_env, "--detector", TOY_DETECTOR)
    add_run(history, tmp_path / "v1")
    site = tmp_path / "site-1.1"
    shutil.copytree(toy_site, site)
    info = site / "toy-1.0.dist-info"
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toy\nVersion: 1.1\n")
    info.rename(site / "toy-1.1.dist-info")
    newer = _run(scenario, tmp_path / "v11", {**pinned_env, "PYTHONPATH": str(site)}, "--detector", TOY_DETECTOR,
                 "--history", history)
    assert "from the history" not in newer.stdout
    assert newer.stderr.count("4 case(s) not taken from the history: the history holds no case of the same "
                              "inputs; they run") == 1
    assert "reused_from" not in pq.read_schema(tmp_path / "v11" / "results.parquet").names
    assert _rows(tmp_path / "v11") == _rows(tmp_path / "v1")  # same code: same values, simulated again


def test_a_stored_case_whose_artefact_is_gone_runs_again_saying_why_once(tmp_path, pinned_env, write_tiny):
    history = str(tmp_path / "history.sqlite")
    scenario = write_tiny(tmp_path / "scenarios" / "tiny.yaml")
    first = tmp_path / "first"
    _run(scenario, first, pinned_env, "--detector", TOY_DETECTOR)
    run_id = add_run(history, first)
    shutil.rmtree(first / "artefacts")  # the two failing cases' bird's-eye data
    again = _run(scenario, tmp_path / "again", pinned_env, "--detector", TOY_DETECTOR, "--history", history)
    assert "4 cases, 2 from the history" in again.stdout
    assert again.stderr.count("2 case(s) not taken from the history: an artefact is no longer in its stored run "
                              "directory") == 1
    after = {row["case_id"]: row for row in _rows(tmp_path / "again")}
    assert sorted(row["reused_from"] is None for row in after.values()) == [False, False, True, True]
    for row in after.values():
        assert (row["reused_from"] is None) == (row["passed"] is False)
        assert row["reused_from"] in (None, run_id)
    # the re-run failing cases have their artefacts again
    assert len(list((tmp_path / "again" / "artefacts").glob("*/birdseye.json"))) == 2


def test_a_version_2_history_is_migrated_to_version_3(tmp_path):
    path = tmp_path / "history.sqlite"
    open_history(path).close()
    with sqlite3.connect(path) as connection:  # back to schema version 2: without the re-use columns
        connection.execute("DROP INDEX ix_cases_input_key")
        for name in ("input_key", "record", "artefacts"):
            connection.execute(f"ALTER TABLE cases DROP COLUMN {name}")
        connection.execute("DELETE FROM schema_version WHERE version = 3")
    with open_history(path) as store:
        assert store.schema_version() == SCHEMA_VERSION == 3
    with sqlite3.connect(path) as connection:
        columns = {row[1] for row in connection.execute("PRAGMA table_info(cases)")}
        indexes = {row[1] for row in connection.execute("PRAGMA index_list(cases)")}
    assert {"input_key", "record", "artefacts"} <= columns and "ix_cases_input_key" in indexes
