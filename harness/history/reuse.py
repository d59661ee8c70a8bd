"""Re-use (issue 16): a case whose inputs did not change is taken from the history instead of simulated again.

The **input key** of a case (:meth:`RunInputs.case_key`, defined here once) is
the SHA-256 of the canonical JSON of everything that decides its record:

* the case: its id, its seed, the SHA-256 of the scenario files it was
  expanded from, its resolved world and expect rules, and the SHA-256 of every
  file the resolved world names (textures, meshes, calibration files);
* the detector under test: its name, module, distribution, version and the
  SHA-256 of its source (``manifest.json`` ``identity.detector``);
* railcert: its version, the git commit of the checkout it runs from and, for
  a checkout with uncommitted changes, the SHA-256 of ``git diff HEAD``;
* the engine;
* the environment: the SHA-256 of :func:`railcert.harness.identity.environment_lock`
  (every installed distribution, Python, platform) with the CPU model and its
  vector instruction sets (:func:`railcert.harness.identity.host_info`).

Every case record carries its key (``input_key``) and ``railcert history add``
stores it with the record (:mod:`railcert.harness.history.store`, schema
version 3).  ``railcert run --history H`` (:func:`take_from_history`) writes a
case whose key H holds into the run directory as a sealed record like any
other, its row's ``reused_from`` naming the run that simulated it, so the
report, JUnit and bundles count it as any case; ``--rerun-all`` simulates
every case.  A stored case that cannot be re-used -- it crashed, its record
fails its checksum, an artefact is gone from its run directory, a closed-loop
recording is asked for (``--record``) and it has none -- runs again, each
reason said once.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import subprocess
from collections import Counter
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from railcert.harness.caserun import read_case_record
from railcert.harness.expand import Case, json_safe
from railcert.harness.fileio import sha256_file
from railcert.harness.identity import DISTRIBUTION, environment_lock, git_state, host_info
from railcert.harness.results_schema import REUSED_FROM
from railcert.harness.rundir import RECORD_CHECKSUM_KEY, canonical_json, seal_record, write_file
from railcert.harness.scenario import ScenarioSpec

__all__ = ["INPUT_KEY_VERSION", "RunInputs", "environment_hash", "source_state", "take_from_history"]

#: Changes whenever what the input key covers changes: keys of another version never match.
INPUT_KEY_VERSION = 1
#: The folder railcert runs from (a checkout holds harness/ beside .git).
_CHECKOUT = Path(__file__).resolve().parents[2]


def _sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def environment_hash() -> str:
    """SHA-256 of the environment a case's result depends on: :func:`~railcert.harness.identity.environment_lock`
    and the host's CPU model and vector instruction sets."""
    host = host_info()
    return _sha256_text(canonical_json({"lock": environment_lock(), "cpu_model": host["cpu_model"],
                                        "isa": host["isa"]}).decode("utf-8"))


def source_state(root: Path = _CHECKOUT) -> dict:
    """railcert's version, the checkout's commit (None outside a git checkout) and, when it has uncommitted
    changes of tracked files, the SHA-256 of ``git diff HEAD`` (else None)."""
    git = git_state(root)
    diff = None
    if git is not None and git["dirty"]:
        try:
            out = subprocess.run(["git", "-C", str(root), "diff", "HEAD", "--binary"], capture_output=True,
                                 timeout=60, check=True).stdout
            diff = hashlib.sha256(out).hexdigest()
        except (OSError, subprocess.SubprocessError):
            diff = "unknown"  # a changed checkout whose change cannot be read: never equal to a known one
    return {"railcert": metadata.version(DISTRIBUTION), "commit": git["commit"] if git else None,
            "diff_sha256": diff}


def _named_files(value: Any, found: set[str]) -> None:
    """Collect the paths of existing files among the strings of a resolved world (dataclasses, mappings,
    sequences)."""
    if isinstance(value, str):
        if len(value) < 4096 and os.sep in value and os.path.isfile(value):
            found.add(os.path.realpath(value))
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        for item in dataclasses.fields(value):
            _named_files(getattr(value, item.name), found)
    elif isinstance(value, Mapping):
        for item in value.values():
            _named_files(item, found)
    elif isinstance(value, (list, tuple, set, frozenset)):
        for item in value:
            _named_files(item, found)


@dataclass(frozen=True)
class RunInputs:
    """The inputs shared by every case of a run; :meth:`case_key` adds the case's own."""

    engine: str
    detector: Mapping | None      #: name, module, distribution, version, sha256 (campaign's detector identity)
    source: Mapping               #: :func:`source_state`
    environment_sha256: str       #: :func:`environment_hash`
    scenario_sha256: tuple        #: SHA-256 of each scenario file, in load order
    _file_sha256: dict = dataclasses.field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def of(cls, spec: ScenarioSpec, *, engine: str, detector: Mapping | None) -> "RunInputs":
        """The run-wide inputs of a run of ``spec`` with ``engine`` and ``detector`` (its identity)."""
        return cls(engine=engine, detector=dict(detector) if detector is not None else None,
                   source=source_state(), environment_sha256=environment_hash(),
                   scenario_sha256=tuple(sha256_file(Path(f)) for f in spec.files))

    def case_key(self, spec: ScenarioSpec, case: Case) -> str:
        """The input key of ``case`` (module docstring); a case whose world does not resolve keys on its id."""
        try:
            resolved = spec.resolve(case.axis_indices)
            world = repr((resolved.world, resolved.expect))
            files: set[str] = set()
            _named_files(resolved.world, files)
        except Exception:  # a world that does not resolve: the case crashes the same way, keyed by id and seed
            world, files = None, set()
        for path in files - set(self._file_sha256):
            self._file_sha256[path] = sha256_file(Path(path))
        inputs = {"version": INPUT_KEY_VERSION, "case_id": case.case_id, "seed": case.seed,
                  "scenario_sha256": list(self.scenario_sha256), "world": world,
                  "files": {path: self._file_sha256[path] for path in sorted(files)},
                  "detector": json_safe(self.detector), "source": dict(self.source), "engine": self.engine,
                  "environment_sha256": self.environment_sha256}
        return hashlib.sha256(canonical_json(inputs)).hexdigest()


def _stored_content(stored: Any) -> dict | None:
    """The content of a stored sealed record, or None when it does not match its checksum."""
    try:
        sealed = json.loads(stored.record)
    except (TypeError, ValueError):
        return None
    if not isinstance(sealed, dict):
        return None
    content = {key: value for key, value in sealed.items() if key != RECORD_CHECKSUM_KEY}
    if hashlib.sha256(canonical_json(content)).hexdigest() != sealed.get(RECORD_CHECKSUM_KEY):
        return None
    return content


def _files_to_copy(stored: Any, content: dict, *, loop_recording: bool) -> tuple[dict[str, bytes], str | None]:
    """The artefact files a re-used case brings into the run directory, or why it cannot be re-used."""
    wanted = [content["artefact"]] if content.get("artefact") else []
    if loop_recording:
        loops = [name for name in stored.artefacts if name.rsplit("/", 1)[-1].startswith("loop.")]
        if not loops:
            return {}, "it is closed-loop and its stored run has no recording of it (--record)"
        wanted.extend(loops)
    files = {}
    for name in wanted:
        path = Path(stored.run_dir) / name
        digest = stored.artefacts.get(name)
        try:
            data = path.read_bytes()
        except OSError:
            return {}, f"an artefact is no longer in its stored run directory ({stored.run_dir})"
        if digest is None or hashlib.sha256(data).hexdigest() != digest:
            return {}, f"an artefact in its stored run directory changed since the run was added ({stored.run_dir})"
        files[name] = data
    return files, None


def _reused_content(stored: Any, content: dict, case: Case, replay: str) -> dict:
    """The record of a re-used case in this run: the stored one, its row naming this run's scenario path and
    replay command and, in ``reused_from``, the run that simulated it."""
    row = dict(content["row"])
    origin = row.get(REUSED_FROM.name) or stored.run_id
    row.update({"campaign": case.campaign, "scenario": case.scenario, "replay": replay, REUSED_FROM.name: origin})
    return {**content, "row": row}


def take_from_history(history: Any, out: Path, cases: Iterable[Case], keys: Mapping[str, str], *,
                      replay_of: Callable[[Case], str], is_loop: Callable[[Case], bool], record: bool,
                      note: Callable[[str], None]) -> dict[str, dict]:
    """Write the cases of ``cases`` whose input key (``keys``: case id -> key) ``history`` holds into the run
    directory ``out`` as sealed records (with their artefacts); returns their records by case id.

    ``replay_of(case)``: the case's replay command in this run; ``is_loop(case)``: a closed-loop case (with
    ``record`` it needs its stored recording).  Each reason a stored case is not taken is said once
    (``note``), with its count; those cases are for the caller to run.

    Raises
    ------
    railcert.harness.history.store.HistoryError
        The history cannot be opened or read.
    railcert.harness.rundir.RunWriteError
        The disk is full.
    """
    from railcert.harness.history.store import stored_cases  # heavy: SQLAlchemy, only when re-using

    cases = list(cases)
    stored = stored_cases(history, (keys[case.case_id] for case in cases))
    taken: dict[str, dict] = {}
    skipped: Counter = Counter()
    for case in cases:
        found = stored.get(keys[case.case_id])
        if found is None:
            skipped["the history holds no case of the same inputs"] += 1
            continue
        content = _stored_content(found)
        if content is None:
            skipped[f"its stored record does not match its checksum (run {found.run_id})"] += 1
            continue
        if content.get("crash") is not None or content["row"].get("error") is not None:
            skipped["it crashed when it was stored"] += 1
            continue
        files, why = _files_to_copy(found, content, loop_recording=record and is_loop(case))
        if why is not None:
            skipped[why] += 1
            continue
        for name, data in files.items():
            write_file(out / name, data)
        path = write_file(out / "cases" / f"{case.case_id}.json",
                          seal_record(_reused_content(found, content, case, replay_of(case))))
        taken[case.case_id] = read_case_record(path)
    # a History names itself without the password of its URL; a URL given as text is shown without it too
    shown = getattr(history, "name", None) or re.sub(r"//[^@/]*@", "//", os.fspath(history))
    if taken:
        note(f"{len(taken)} case(s) taken from the history (history={shown}, same inputs): not simulated "
             f"again; results.parquet column {REUSED_FROM.name} names the run that simulated each")
    for reason, count in sorted(skipped.items()):
        note(f"{count} case(s) not taken from the history: {reason}; they run")
    return taken
