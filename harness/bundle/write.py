"""Packing a finished run into an audit bundle: :func:`check_run_dir` (every reason it cannot be), :func:`write_bundle`.

The bundle's layout is described in :mod:`railcert.harness.bundle`.
"""

from __future__ import annotations

import json
import os
import tempfile
from importlib import metadata
from pathlib import Path

from railcert.harness.bundle.archive import (BUNDLE_FORMAT, BUNDLE_FORMAT_VERSION, CALIBRATION_DIR, FMU_DIR, LOCK_NAME,
                                             MANIFEST_NAME, RUN_MANIFEST_NAME, SCENARIO_DIR, SIGNATURE_NAME,
                                             TOOL_VALIDATION_DIR, BundleError, _archive_kind, _json_bytes,
                                             _read_parquet_rows, _resolve, _safe_member_name, _sha256, pack_members)
from railcert.harness.bundle.keys import sign_manifest
from railcert.harness.bundle.verify import run_document_id
from railcert.harness.fileio import sha256_file
from railcert.harness.identity import DISTRIBUTION, environment_lock
from railcert.harness.rundir import RunDirectoryError, RunLock, RunWriteError

__all__ = ["check_run_dir", "write_bundle"]


#: Files of a run directory that its manifest does not list and a bundle does not need: the manifest itself
#: (bundled separately), the lock, and the tool-validation folder (bundled under tool_validation/).
_UNLISTED_RUN_FILES = (RUN_MANIFEST_NAME, ".lock")


# --- bundling -----------------------------------------------------------------------------------------

def _run_files(run_dir: Path) -> list[str]:
    names = []
    for path in sorted(p for p in run_dir.rglob("*") if p.is_file()):
        name = path.relative_to(run_dir).as_posix()
        if name in _UNLISTED_RUN_FILES or any(part.startswith(".") for part in name.split("/")):
            continue  # the lock and temporary files of atomic writes
        names.append(name)
    return names


def _default_base(run: Path) -> Path:
    """The folder the run started in, as its manifest records it (``working_directory``), when it still exists;
    else the working directory."""
    try:
        recorded = json.loads((run / RUN_MANIFEST_NAME).read_text()).get("working_directory")
    except (OSError, ValueError, AttributeError):
        recorded = None
    return Path(recorded) if isinstance(recorded, str) and Path(recorded).is_dir() else Path.cwd()


def _read_run_manifest(manifest_path: Path, problems: list[str]) -> dict | None:
    """The run's manifest, or None with the reason appended to ``problems``."""
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
        if not isinstance(manifest, dict):
            raise ValueError("not a JSON object")
        return manifest
    except FileNotFoundError:
        problems.append(f"{manifest_path}: missing; the run did not finish (rerun the same `railcert run` command "
                        "to finish it)")
    except (OSError, ValueError) as exc:
        problems.append(f"{manifest_path}: unreadable ({exc}); rerun the same `railcert run` command to rewrite it")
    return None


def _check_run_tables(run: Path, problems: list[str]) -> None:
    """results.parquet, cases.parquet and a record under cases/ for every expanded case."""
    if not (run / "results.parquet").is_file():
        problems.append(f"{run / 'results.parquet'}: missing; the run did not finish (rerun the same "
                        "`railcert run` command)")
    case_ids: list[str] = []
    try:
        case_ids = [row["case_id"] for row in _read_parquet_rows(run / "cases.parquet")]
    except FileNotFoundError:
        problems.append(f"{run / 'cases.parquet'}: missing; a bundle holds the expanded cases (rerun the same "
                        "`railcert run` command)")
    except Exception as exc:  # pyarrow raises ArrowInvalid, OSError or KeyError for a damaged file
        problems.append(f"{run / 'cases.parquet'}: unreadable ({type(exc).__name__}: {exc})")
    for case_id in case_ids:
        if not (run / "cases" / f"{case_id}.json").is_file():
            problems.append(f"{run / 'cases' / (case_id + '.json')}: missing; cases.parquet lists case_id={case_id} "
                            "and every expanded case needs its record (rerun the same `railcert run` command to "
                            "run the missing cases)")


def _check_listed_files(run: Path, manifest_path: Path, manifest: dict, problems: list[str]) -> None:
    """The manifest is complete, lists every file of the run with its hash, and carries its own document id."""
    if manifest.get("complete") is not True:
        problems.append(f"{manifest_path}: complete={manifest.get('complete')!r}; a bundle needs a manifest with "
                        "complete: true (the run stopped while writing; rerun the same `railcert run` command)")
    listed = manifest.get("files") if isinstance(manifest.get("files"), dict) else {}
    if not listed:
        problems.append(f"{manifest_path}: lists no files; rerun the same `railcert run` command")
    for name, digest in sorted(listed.items()):
        path = run / name
        if not _safe_member_name(name):
            problems.append(f"{manifest_path}: files entry {name!r} is not a path inside the run directory")
        elif not path.is_file():
            problems.append(f"{path}: missing; manifest.json lists it (sha256={digest})")
        elif sha256_file(path) != digest:
            problems.append(f"{path}: sha256={sha256_file(path)} differs from manifest.json's sha256={digest} "
                            "(changed after the run; rerun the campaign, or `railcert report` for a report)")
    for name in _run_files(run):
        if name not in listed and not name.startswith(TOOL_VALIDATION_DIR + "/"):
            problems.append(f"{run / name}: not listed in manifest.json (added after the run); remove it or rerun "
                            "the campaign")
    if manifest.get("document_id") != run_document_id(manifest):
        problems.append(f"{manifest_path}: document_id={manifest.get('document_id')!r} is not the id of its content "
                        f"({run_document_id(manifest)}); the manifest was edited: rerun the campaign")


def _check_input_files(what: str, entries: list[dict], base: Path, changed: str, problems: list[str]) -> None:
    """Each input file (scenario or calibration) the run read is still where it was, with the same hash."""
    for entry in entries:
        path = _resolve(base, entry["path"])
        if not path.is_file():
            problems.append(f"{what} file {entry['path']}: not found at {path}; run `railcert bundle` from the "
                            "folder the run was started in, or give --base-dir")
        elif sha256_file(path) != entry["sha256"]:
            problems.append(f"{what} file {path}: sha256={sha256_file(path)} differs from the manifest's "
                            f"sha256={entry['sha256']} ({changed} since the run; rerun the campaign)")


def _check_environment(identity: dict, problems: list[str]) -> None:
    """The FMU binary of a closed-loop run, and every distribution the run used, are as they were."""
    fmu = identity.get("fmu")
    if fmu:
        binary = Path(fmu.get("binary_path") or "")
        if not binary.is_file():
            problems.append(f"FMU binary {binary}: not found; rebuild it (a closed-loop run builds it) or rerun the "
                            "campaign")
        elif sha256_file(binary) != fmu.get("binary_sha256"):
            problems.append(f"FMU binary {binary}: sha256={sha256_file(binary)} differs from the manifest's "
                            f"binary_sha256={fmu.get('binary_sha256')} (rebuilt since the run; rerun the campaign)")
    installed = environment_lock()["distributions"]
    for name, version in sorted((identity.get("distributions") or {}).items()):
        if installed.get(name) != version:
            problems.append(f"distribution {name}: the run used {version}, this environment has "
                            f"{installed.get(name, 'none')}; bundle in the environment that ran the campaign "
                            "(the bundle's environment.lock.json must describe it)")


def check_run_dir(run_dir: str | os.PathLike, *, base_dir: str | os.PathLike | None = None) -> tuple[dict | None,
                                                                                                      list[str]]:
    """The manifest of a run directory and every reason it cannot be bundled (empty when it can).

    Parameters
    ----------
    run_dir : path-like
        A directory written by ``railcert run``.
    base_dir : path-like, optional
        The folder the run was started in: the manifest's scenario and calibration paths are relative to it.
        Default: the folder the manifest records (``working_directory``), else the working directory.
    """
    run = Path(run_dir)
    base = Path(base_dir) if base_dir is not None else _default_base(run)
    problems: list[str] = []
    if not run.is_dir():
        return None, [f"run_dir={run}: is not a directory; name the --out folder of a `railcert run`"]
    manifest_path = run / RUN_MANIFEST_NAME
    manifest = _read_run_manifest(manifest_path, problems)
    _check_run_tables(run, problems)
    if manifest is None:
        return None, problems
    _check_listed_files(run, manifest_path, manifest, problems)
    _check_input_files("scenario", manifest.get("scenario_files") or [], base, "edited", problems)
    if not manifest.get("scenario_files"):
        problems.append(f"{manifest_path}: scenario_files is empty; rerun the campaign")
    identity = manifest.get("identity") or {}
    _check_input_files("calibration", identity.get("calibration_files") or [], base, "changed", problems)
    _check_environment(identity, problems)
    return manifest, problems


def _common_root(paths: list[Path]) -> Path:
    return Path(os.path.commonpath([str(p.parent) for p in paths]))


def _calibration_member(stored: str, used: set[str]) -> str:
    relative = Path(stored)
    name = relative.as_posix() if not relative.is_absolute() and ".." not in relative.parts else relative.name
    member = f"{CALIBRATION_DIR}/{name}"
    if member in used:
        raise BundleError(f"calibration file {stored}: a second calibration file maps to {member}; give the run "
                          "calibration files with distinct names")
    used.add(member)
    return member


def _tool_validation_members(run: Path) -> dict[str, bytes]:
    from railcert.harness.toolcheck import run_tool_validation  # the whole check suite: only when bundling

    folder = run / TOOL_VALIDATION_DIR
    if not folder.is_dir() or not any(p.is_file() for p in folder.rglob("*")):
        with tempfile.TemporaryDirectory(prefix="railcert-toolcheck-") as scratch:
            run_tool_validation(scratch)
            return {f"{TOOL_VALIDATION_DIR}/{p.relative_to(scratch).as_posix()}": p.read_bytes()
                    for p in sorted(Path(scratch).rglob("*")) if p.is_file()}
    return {f"{TOOL_VALIDATION_DIR}/{p.relative_to(folder).as_posix()}": p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def write_bundle(run_dir: str | os.PathLike, out_path: str | os.PathLike, *,
                 sign_key: str | os.PathLike | None = None, base_dir: str | os.PathLike | None = None) -> Path:
    """Pack a finished run into an audit bundle.

    Parameters
    ----------
    run_dir : path-like
        A run directory with ``manifest.json`` ``complete: true``.
    out_path : path-like
        ``NAME.tar.zst`` or ``NAME.zip``.
    sign_key : path-like, optional
        An Ed25519 private key (PEM, :func:`keygen`): adds ``MANIFEST.json.sig``.
    base_dir : path-like, optional
        The folder the run was started in (the manifest's scenario and calibration paths are relative to
        it); default the working directory.

    Returns
    -------
    Path
        ``out_path``.

    Raises
    ------
    BundleError
        The run is incomplete or its files do not match its manifest (every problem listed), or the key
        cannot sign.
    """
    run = Path(run_dir)
    out = Path(out_path)
    _archive_kind(out)
    lock = RunLock(run, program="railcert bundle")
    try:
        # a campaign resuming into the directory would change it between the checks and the copy
        lock.acquire()
    except RunDirectoryError as exc:
        raise BundleError(f"run_dir={run}: {exc}; bundle it once that run has finished") from None
    except (OSError, RunWriteError):
        pass  # a read-only or missing directory: no campaign can write it either (check_run_dir names a missing one)
    try:
        return _write_bundle(run, out, sign_key=sign_key,
                             base=Path(base_dir) if base_dir is not None else _default_base(run))
    finally:
        lock.release()


def _write_bundle(run: Path, out: Path, *, sign_key, base: Path) -> Path:
    manifest, problems = check_run_dir(run, base_dir=base)
    if problems:
        raise BundleError(f"run_dir={run}: cannot be bundled, {len(problems)} problem(s):\n"
                          + "\n".join(f"  - {problem}" for problem in problems)
                          + "\na bundle holds only a complete run whose files match its manifest: fix each problem "
                            "(usually by rerunning the same `railcert run` command) and bundle again", problems)
    assert manifest is not None  # check_run_dir returns None only with problems
    members: dict[str, bytes] = {name: (run / name).read_bytes() for name in manifest["files"]}
    members[RUN_MANIFEST_NAME] = (run / RUN_MANIFEST_NAME).read_bytes()
    members[LOCK_NAME] = _json_bytes(environment_lock())

    scenario_paths = [_resolve(base, entry["path"]).resolve() for entry in manifest["scenario_files"]]
    root = _common_root(scenario_paths)
    scenario_entries = []
    for entry, path in zip(manifest["scenario_files"], scenario_paths):
        member = f"{SCENARIO_DIR}/{path.relative_to(root).as_posix()}"
        members[member] = path.read_bytes()
        scenario_entries.append({"member": member, "run_path": entry["path"], "sha256": entry["sha256"]})
    top = _resolve(base, manifest["scenario"]).resolve()
    top_member = f"{SCENARIO_DIR}/{top.relative_to(root).as_posix()}"
    if top_member not in members:
        raise BundleError(f"manifest scenario={manifest['scenario']!r} is not among its scenario_files; the run's "
                          "manifest is inconsistent: rerun the campaign")

    identity = manifest.get("identity") or {}
    used: set[str] = set()
    calibration_entries = []
    for entry in identity.get("calibration_files") or []:
        member = _calibration_member(entry["path"], used)
        members[member] = _resolve(base, entry["path"]).read_bytes()
        calibration_entries.append({"member": member, "run_path": entry["path"], "sha256": entry["sha256"]})
    fmu_entry = None
    if identity.get("fmu"):
        fmu = identity["fmu"]
        binary = Path(fmu["binary_path"])
        member = f"{FMU_DIR}/{binary.name}"
        members[member] = binary.read_bytes()
        fmu_entry = {"member": member, "run_path": str(binary), "binary_sha256": fmu.get("binary_sha256"),
                     "source_sha256": fmu.get("source_sha256")}
    for name, data in _tool_validation_members(run).items():
        members.setdefault(name, data)  # a run that listed its tool_validation/ already holds it

    bundle_manifest = {
        "format": BUNDLE_FORMAT,
        "format_version": BUNDLE_FORMAT_VERSION,
        "document_id": manifest["document_id"],
        "campaign": manifest.get("campaign"),
        "verdict": manifest.get("verdict"),
        "bundled_by": {"railcert_version": metadata.version(DISTRIBUTION)},
        "scenario": top_member,
        "scenario_root": SCENARIO_DIR,
        "scenario_files": scenario_entries,
        "calibration_files": calibration_entries,
        "fmu": fmu_entry,
        "members": {name: _sha256(data) for name, data in sorted(members.items())},
    }
    members[MANIFEST_NAME] = _json_bytes(bundle_manifest)
    if sign_key is not None:
        members[SIGNATURE_NAME] = sign_manifest(members[MANIFEST_NAME], Path(sign_key))
    return pack_members(members, out)


