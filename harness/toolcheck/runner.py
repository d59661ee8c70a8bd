"""Run the validation suite, describe the environment, write ``tool_validation.json`` and ``.html``."""

from __future__ import annotations

import datetime as _dt
import importlib.metadata
import json
import math
import os
import platform
import subprocess
import sys
import time
import traceback
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import jinja2

from railcert.harness import __version__
from railcert.sensors.engines import ENGINE_NAMES, EngineError, default_engine_name

from .core import CHECKS, Check, ToolCheckError

__all__ = ["JSON_NAME", "HTML_NAME", "PACKAGES", "ToolValidation", "environment", "select_checks",
           "run_tool_validation", "render_html"]

JSON_NAME = "tool_validation.json"
HTML_NAME = "tool_validation.html"
#: Distributions whose versions the report records (the first installed name of each entry counts).
PACKAGES = (
    ("numpy", ("numpy",)),
    ("scipy", ("scipy",)),
    ("mitsuba", ("mitsuba",)),
    ("drjit", ("drjit",)),
    ("open3d", ("open3d", "open3d-cpu")),
    ("opencv", ("opencv-python-headless", "opencv-python", "opencv-contrib-python-headless",
                "opencv-contrib-python")),
    ("jinja2", ("jinja2",)),
    ("raillabel", ("raillabel",)),
)
_TEMPLATE_DIR = Path(__file__).resolve().parents[1] / "templates"
_CHECKOUT = Path(__file__).resolve().parents[2]
_TEMPLATE = "tool_validation.html.j2"


@dataclass(frozen=True)
class ToolValidation:
    """The outcome of :func:`run_tool_validation`.

    Attributes
    ----------
    checks : tuple of Check
        In report order.
    json_path, html_path : pathlib.Path
        The files written.
    environment : dict
        :func:`environment` at the time of the run.
    durations_s : dict
        Wall time of each check by id (reported, never asserted).
    """

    checks: tuple[Check, ...]
    json_path: Path
    html_path: Path
    environment: dict = field(default_factory=dict)
    durations_s: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        """Every check passed (and there was at least one)."""
        return bool(self.checks) and all(check.passed for check in self.checks)

    @property
    def failed(self) -> tuple[Check, ...]:
        return tuple(check for check in self.checks if not check.passed)


def _distribution_version(names) -> str:
    for name in names:
        try:
            return f"{importlib.metadata.version(name)} ({name})"
        except importlib.metadata.PackageNotFoundError:
            continue
    return "not installed"


def _cpu_model() -> str:
    # /proc/cpuinfo names the model on Linux; platform.processor() is often empty there
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as handle:
            for line in handle:
                if line.lower().startswith(("model name", "hardware", "cpu model")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _git_revision() -> str:
    """Commit of the checkout railcert runs from, ``+ local changes`` when the tree differs; or why unknown."""
    try:
        head = subprocess.run(["git", "-C", str(_CHECKOUT), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10, check=False)
        if head.returncode != 0:
            return "unknown (not a git checkout)"
        status = subprocess.run(["git", "-C", str(_CHECKOUT), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.TimeoutExpired) as error:
        return f"unknown ({type(error).__name__})"
    return head.stdout.strip() + (" + local changes" if status.stdout.strip() else "")


def environment(engine_name: str | None = None) -> dict:
    """railcert's version and the environment the checks ran in.

    Parameters
    ----------
    engine_name : str or None
        The ray engine asked for (None: railcert's default, resolved here).

    Returns
    -------
    dict
        ``railcert`` (version, distribution, git revision), ``python``, ``platform``, ``machine``, ``cpu``, ``cpu_count``,
        ``packages`` (name -> version and distribution, via :mod:`importlib.metadata`),
        ``engine`` and ``generated_utc``.
    """
    try:
        engine = engine_name if engine_name is not None else default_engine_name()
    except EngineError as error:
        engine = f"unavailable: {error}"
    try:
        installed = importlib.metadata.version("railcert")
    except importlib.metadata.PackageNotFoundError:
        installed = "not installed as a distribution"
    return {
        "railcert": __version__,
        "railcert_distribution": installed,
        "railcert_revision": _git_revision(),
        "python": f"{platform.python_implementation()} {platform.python_version()}",
        "python_executable": sys.executable,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "packages": {label: _distribution_version(names) for label, names in PACKAGES},
        "engine": engine,
        "generated_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }


def select_checks(only: Iterable[str] | None = None) -> list[str]:
    """The ids of :data:`~railcert.harness.toolcheck.core.CHECKS` that ``only`` selects, in report order.

    Parameters
    ----------
    only : iterable of str or None
        Check ids or family prefixes (``"lidar"``, ``"lidar.noise"``); None: all.

    Raises
    ------
    ToolCheckError
        An entry selects nothing.
    """
    ids = list(CHECKS)
    if only is None:
        return ids
    wanted = [str(item) for item in only]
    if not wanted:
        raise ToolCheckError("only=[]: select at least one check id or family, or pass only=None for all")
    chosen = set()
    for item in wanted:
        match = [i for i in ids if i == item or i.startswith(item.rstrip(".") + ".")]
        if not match:
            raise ToolCheckError(f"only={item!r}: no such check or family; give check ids or family prefixes "
                                 f"from: {', '.join(ids)}")
        chosen.update(match)
    return [i for i in ids if i in chosen]


def _failed_check(entry, error: BaseException) -> Check:
    """The row of a check that raised: it fails, with the exception as its error."""
    return Check(id=entry.id, title=entry.title, quantity="", unit="", reference="", expected=(), measured=(),
                 tolerance=math.nan, comparison="abs", verdict="fail",
                 error=f"{type(error).__name__}: {error}",
                 detail="".join(traceback.format_exception(error)[-6:]))


def run_tool_validation(out_dir: str | os.PathLike, *, only: Iterable[str] | None = None,
                        engine_name: str | None = None, overrides: Mapping[str, Mapping] | None = None
                       ) -> ToolValidation:
    """Run the validation suite and write ``out_dir/tool_validation.json`` and ``out_dir/tool_validation.html``.

    Parameters
    ----------
    out_dir : path-like
        Created if missing.
    only : iterable of str, optional
        Check ids or family prefixes (:func:`select_checks`); default every check.
    engine_name : {"mitsuba", "open3d"} or None
        Ray engine of the checks that simulate (None: railcert's default).
    overrides : mapping, optional
        Check id -> keyword arguments for its function (a reference value, a
        model function): how a test shows that a wrong input fails.

    Returns
    -------
    ToolValidation

    Raises
    ------
    ToolCheckError
        An unknown id in ``only`` or ``overrides``, or an unknown engine.

    Notes
    -----
    A check that raises is recorded as failed with its exception (the report
    is still written); the suite never stops half-way.
    """
    if engine_name is not None and engine_name not in ENGINE_NAMES:
        raise ToolCheckError(f"engine_name={engine_name!r}: allowed {list(ENGINE_NAMES)} or None for the default")
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(CHECKS))
    if unknown:
        raise ToolCheckError(f"overrides for {unknown}: no such check; known ids: {', '.join(CHECKS)}")
    ids = select_checks(only)
    env = environment(engine_name)
    checks, durations = [], {}
    for check_id in ids:
        entry = CHECKS[check_id]
        kwargs = dict(overrides.get(check_id, {}))
        if entry.uses_engine:
            kwargs.setdefault("engine_name", engine_name)
        start = time.perf_counter()
        try:
            result = entry.function(**kwargs)
        except Exception as error:  # noqa: BLE001 - a crashing check is a failed check, and the report goes on
            result = _failed_check(entry, error)
        durations[check_id] = time.perf_counter() - start
        checks.append(result)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    validation = ToolValidation(tuple(checks), out / JSON_NAME, out / HTML_NAME, env, durations)
    document = _json_document(validation)
    validation.json_path.write_text(json.dumps(document, indent=2, allow_nan=False, ensure_ascii=False) + "\n",
                                    encoding="utf-8")
    validation.html_path.write_text(render_html(validation), encoding="utf-8")
    return validation


def _summary(validation: ToolValidation) -> dict:
    failed = len(validation.failed)
    return {"checks": len(validation.checks), "passed": len(validation.checks) - failed, "failed": failed,
            "verdict": "pass" if validation.passed else "fail"}


def _json_document(validation: ToolValidation) -> dict:
    rows = []
    for check in validation.checks:
        row = check.to_json()
        row["duration_s"] = round(validation.durations_s.get(check.id, math.nan), 4)
        rows.append(row)
    return {
        "report": "railcert tool validation (EN 50716 §6.7 / EN 50128 §6.7, tool class T2 evidence)",
        "railcert_version": __version__,
        "environment": validation.environment,
        "summary": _summary(validation),
        "checks": rows,
    }


def _number(value) -> str:
    if value is None:
        return "—"
    value = float(value)
    if math.isnan(value):
        return "—"
    return f"{value:.7g}"


def _percent(value) -> str:
    value = float(value)
    return "—" if math.isnan(value) else f"{100.0 * value:.3g} %"


def render_html(validation: ToolValidation) -> str:
    """The self-contained HTML report (Jinja2, autoescape; one anchor ``check-<id>`` per check)."""
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(_TEMPLATE_DIR), autoescape=True,
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True,
                             keep_trailing_newline=True)
    env.filters["num"] = _number
    env.filters["percent"] = _percent
    rows = []
    for check in validation.checks:
        points = []
        for k, (e, m) in enumerate(zip(check.expected, check.measured)):
            bound = check.tolerance if check.comparison == "abs" else check.tolerance * abs(e)
            deviation = abs(m - e)
            points.append({"label": check.labels[k] if k < len(check.labels) else str(k), "expected": e,
                           "measured": m, "deviation": deviation,
                           "ok": math.isfinite(deviation) and deviation <= bound})
        rows.append({"check": check, "anchor": "check-" + check.id, "points": points,
                     "duration_s": validation.durations_s.get(check.id, math.nan)})
    return env.get_template(_TEMPLATE).render(
        version=__version__, environment=validation.environment, summary=_summary(validation), rows=rows)
