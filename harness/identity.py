"""Who made a run, with what, where: the identity an assessor needs to accept or replay it.

:func:`run_identity` is recorded in ``manifest.json`` under ``identity`` and
shown in the report's header; :func:`environment_lock` is the audit bundle's
``environment.lock.json``.  Everything here describes the run; nothing here
enters a simulation (the date and host never reach a result).
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import platform
import re
import shlex
import site
import subprocess
import sys
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Iterable, Sequence

from railcert.harness.fileio import sha256_file

__all__ = ["DISTRIBUTION", "installed_version", "command_line", "git_state", "host_info", "result_distributions",
           "environment_lock", "distribution_of_module", "file_entry", "run_identity", "document_id", "utc_now_iso"]

#: The distribution name of railcert itself.
DISTRIBUTION = "railcert"
#: Where the repository root is when railcert runs from a checkout (railcert/ and harness/ live side by side).
_CHECKOUT = Path(__file__).resolve().parent.parent


def utc_now_iso() -> str:
    """The current UTC time, ISO 8601 to the second (``2026-12-23T13:40:00Z``)."""
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command as it can be pasted into a shell (``shlex.join``); the program as ``railcert``."""
    argv = list(sys.argv if argv is None else argv)
    if argv and Path(argv[0]).name in ("railcert", "__main__.py"):
        argv[0] = "railcert"
    return shlex.join(argv)


def git_state(root: Path = _CHECKOUT) -> dict | None:
    """``{"commit": sha, "dirty": bool}`` of the checkout railcert runs from, or ``None`` (an installed wheel,
    or no git on the machine)."""
    if not (root / ".git").exists():
        return None
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=10, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit, "dirty": bool(status.strip())}


def _cpu_model() -> str:
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return platform.processor() or "unknown"
    match = re.search(r"^model name\s*:\s*(.+)$", text, re.MULTILINE)
    return match.group(1).strip() if match else (platform.processor() or "unknown")


def _isa_flags() -> list[str]:
    """The vector instruction sets of the host that change floating-point code paths (AVX2, FMA, AVX-512)."""
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return []
    match = re.search(r"^flags\s*:\s*(.+)$", text, re.MULTILINE)
    flags = set(match.group(1).split()) if match else set()
    return sorted(f for f in flags if f in ("avx", "avx2", "fma", "sse4_2") or f.startswith("avx512"))


def host_info() -> dict:
    """CPU model, cores, vector ISA, OS and Python of this machine."""
    return {"cpu_model": _cpu_model(), "cores": os.cpu_count(), "isa": _isa_flags(),
            "os": platform.platform(), "machine": platform.machine(),
            "python": f"{platform.python_implementation()} {platform.python_version()}"}


def _requirement_names(dist: metadata.Distribution) -> list[str]:
    names = []
    for requirement in dist.requires or ():
        if "extra ==" in requirement:  # optional extras (test) do not produce results
            continue
        match = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", requirement)
        if match:
            names.append(match.group(1))
    return names


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def installed_version(name: str) -> str | None:
    """The version of the installed distribution ``name``, or ``None`` when it is not installed; folders inside
    an installed package (``ray/thirdparty_files``) are not an installation (:func:`_environment_paths`)."""
    dist = next(iter(metadata.distributions(name=name, path=_environment_paths())), None)
    return None if dist is None else dist.version


def result_distributions(extra: Iterable[str] = ()) -> dict[str, str]:
    """Every installed distribution that can produce results: railcert and the closure of its run-time
    dependencies, plus ``extra`` (a detector plug-in's distribution), as ``{name: version}`` sorted by name."""
    found: dict[str, str] = {}
    todo = [DISTRIBUTION, *extra]
    while todo:
        name = todo.pop()
        key = _canonical(name)
        if key in {_canonical(n) for n in found}:
            continue
        dist = next(iter(metadata.distributions(name=name, path=_environment_paths())), None)
        if dist is None:
            continue
        found[dist.metadata["Name"]] = dist.version
        todo.extend(_requirement_names(dist))
    return dict(sorted(found.items(), key=lambda item: _canonical(item[0])))


def _environment_paths() -> list[str]:
    """``sys.path`` without the folders inside an installed package: ``import ray`` puts
    ``ray/thirdparty_files`` (Ray's private colorama and psutil) first on the path, which would make every
    later run of the same process name distributions, or versions, that are not installed."""
    roots = {Path(folder).resolve() for folder in (*site.getsitepackages(), site.getusersitepackages())}
    kept = []
    for entry in sys.path:
        folder = Path(entry or ".").resolve()
        if not any(root in folder.parents for root in roots):
            kept.append(entry)
    return kept


def environment_lock() -> dict:
    """Every installed distribution with its version, Python and platform: what a replay must match."""
    dists = {}
    for dist in metadata.distributions(path=_environment_paths()):
        name = dist.metadata["Name"]
        if name:
            dists[name] = dist.version
    return {"python": platform.python_version(), "implementation": platform.python_implementation(),
            "platform": platform.platform(), "machine": platform.machine(),
            "distributions": dict(sorted(dists.items(), key=lambda item: _canonical(item[0])))}


def distribution_of_module(module_name: str) -> dict | None:
    """The installed distribution that provides ``module_name`` (``{"name", "version"}``), or ``None`` for a
    module outside any distribution (a test's conftest, a script)."""
    top = module_name.split(".")[0]
    for dist_name in _providers_of(top):
        version = installed_version(dist_name)
        if version is not None:
            return {"name": dist_name, "version": version}
    return None


def _providers_of(top: str) -> Sequence[str]:
    """The distributions providing the top-level module ``top``: the one named after it when its own files
    provide it, else what ``importlib.metadata.packages_distributions`` finds.

    Why the first: ``packages_distributions()`` reads every installed distribution's file list (0.6 s with the
    ~120 of this environment, twice per ``railcert run``), where a plug-in is almost always its own
    namesake's (``railcert``, ``acme_detector``)."""
    namesake = next(iter(metadata.distributions(name=top, path=_environment_paths())), None)
    if namesake is not None and top in _top_level_names(namesake):
        return [namesake.metadata["Name"]]
    return metadata.packages_distributions().get(top, ())


def _top_level_names(dist: metadata.Distribution) -> set[str]:
    """The importable top-level names ``dist`` installs: its ``top_level.txt``, else the first part of each
    file it records (as ``packages_distributions`` infers them)."""
    declared = (dist.read_text("top_level.txt") or "").split()
    if declared:
        return set(declared)
    names = set()
    for file in dist.files or ():
        name = file.parts[0] if len(file.parts) > 1 else (inspect.getmodulename(file.name) or file.name)
        if "." not in name:
            names.add(name)
    return names


def file_entry(path: str | os.PathLike, *, root: Path | None = None) -> dict:
    """``{"path", "sha256"}`` of a file, the path relative to ``root`` (default: the working directory) when
    inside it."""
    path = Path(path)
    shown = path
    base = (root or Path.cwd()).resolve()
    try:
        shown = path.resolve().relative_to(base)
    except ValueError:
        pass
    return {"path": str(shown), "sha256": sha256_file(path)}


def run_identity(*, command: str | None, detector: dict | None = None, calibration_files: Iterable = (),
                 fmu: dict | None = None, determinism: dict | None = None, created_utc: str | None = None) -> dict:
    """The ``identity`` block of a run's manifest.

    Parameters
    ----------
    command : str or None
        The command as it can be pasted (:func:`command_line`).
    detector : dict, optional
        The detector under test: name, module, distribution and version, sha256 of its source.
    calibration_files : iterable of path-like
        Calibration files the rig read (hashed here).
    fmu : dict, optional
        The train-dynamics FMU (source and binary hashes) of closed-loop runs.
    determinism : dict, optional
        How floating-point code paths were pinned (``railcert.harness.determinism``).
    """
    extra = [detector["distribution"]] if detector and detector.get("distribution") else []
    return {
        "created_utc": created_utc or utc_now_iso(),
        "railcert_version": metadata.version(DISTRIBUTION),
        "git": git_state(),
        "host": host_info(),
        "command": command,
        "distributions": result_distributions(extra),
        "calibration_files": [file_entry(path) for path in sorted({str(p) for p in calibration_files})],
        "fmu": fmu,
        "detector": detector,
        "determinism": determinism,
    }


def document_id(manifest: dict) -> str:
    """The report's document id: ``RC-`` and the first 12 hex digits of the SHA-256 of the manifest's canonical
    JSON without the report's own entries (``files`` of ``report.*``), ``document_id`` and ``complete``.

    Anyone holding the manifest can recompute it; any change to the evidence the report describes changes it.
    """
    stripped = {key: value for key, value in manifest.items() if key not in ("document_id", "complete")}
    stripped["files"] = {name: digest for name, digest in manifest.get("files", {}).items()
                         if not name.startswith("report.")}
    text = json.dumps(stripped, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
    return "RC-" + hashlib.sha256(text.encode()).hexdigest()[:12].upper()
