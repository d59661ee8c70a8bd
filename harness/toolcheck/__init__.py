"""Tool validation: railcert checks its own computations against analytic and published references.

``railcert validate-tool --out DIR`` runs the suite and writes
``DIR/tool_validation.json`` (one object per check: id, title, quantity, unit,
reference, expected, measured, tolerance, verdict, ...) and
``DIR/tool_validation.html`` (self-contained), plus railcert's version and the
environment: the evidence an assessor asks for a support tool of class T2
(EN 50716:2023 §6.7, EN 50128:2011 §6.7).  Exit status 0 when every check
passes, 1 otherwise.

Families (one module each; each check is a function returning a :class:`Check`,
its tolerance justified in its docstring):

* :mod:`.lidar` -- HDL-64E ring radii on flat ground from the calibration files,
  eq. 6.2 noise (sigma_ray pooled and per laser, per-laser bias, sigma_bias), eq. 6.1 range (the rule and a
  simulated wall);
* :mod:`.depth` -- SR4000 phase wrap ``c / (2 f_mod)``, Kinect eq. 6.4 depth steps
  and a wall's quantised depth;
* :mod:`.weather` -- Koschmieder fog extinction ``ln 20 / MOR``, Marshall-Palmer rain
  extinction, both as applied to LiDAR returns;
* :mod:`.clearance` -- eq. 4.1-4.3 outline against the vehicle built by coordinates,
  EN 14531-1 and ETCS stopping distances against the integrated motion;
* :mod:`.camera` -- :func:`~railcert.sensors.camera.model.project_points` against
  ``cv2.projectPoints``.

The ``railcert validate-tool`` command registers in ``harness/cli/validate_tool.py``.
"""

from __future__ import annotations

import argparse
import importlib

# the names from the light module: the parser of `railcert validate-tool` is built without numpy or the engines
from railcert.harness.defaults import ENGINE_NAMES

#: The family modules, in report order; each registers its checks on import.  They import scipy and the sensor
#: stack (about a second), so they load on first use of the suite, not when the CLI builds its parser.
FAMILIES = ("lidar", "depth", "weather", "clearance", "camera")
#: Public names of the suite and the module that defines each.
_LAZY = {name: "core" for name in ("CHECKS", "COMPARISONS", "Check", "ToolCheckError", "compare", "make_check",
                                   "register", "tolerance_used")}
_LAZY.update({name: "runner" for name in ("HTML_NAME", "JSON_NAME", "ToolValidation", "environment",
                                          "render_html", "run_tool_validation", "select_checks")})


def _load_families() -> None:
    for family in FAMILIES:
        importlib.import_module(f"{__name__}.{family}")


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    _load_families()
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value

__all__ = [
    "CHECKS", "COMPARISONS", "Check", "ToolCheckError", "ToolValidation", "compare", "make_check", "register",
    "tolerance_used",
    "HTML_NAME", "JSON_NAME", "environment", "render_html", "run_tool_validation", "select_checks",
    "DESCRIPTION", "EPILOG", "EXIT_PASS", "EXIT_FAIL", "add_arguments", "main",
]

EXIT_PASS = 0
EXIT_FAIL = 1

DESCRIPTION = "Run railcert's validation suite against analytic and published references and write the report."

EPILOG = """\
Writes DIR/tool_validation.json (one object per check: id, title, quantity,
unit, reference, expected, measured, tolerance, verdict) and
DIR/tool_validation.html, with railcert's version and the environment (Python,
platform, CPU, numpy, mitsuba, drjit, open3d, opencv). Tool-qualification
evidence for EN 50716 / EN 50128 §6.7 (class T2).

exit status: 0 every check passed, 1 some check failed, 2 invalid input.

examples:
  railcert validate-tool --out runs/tool-validation
  railcert validate-tool --out tv --only lidar weather.fog.koschmieder
  railcert validate-tool --out tv --engine open3d
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--out``, ``--only`` and ``--engine`` to the ``validate-tool`` subcommand's parser."""
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="directory for tool_validation.json and tool_validation.html (created if missing)")
    parser.add_argument("--only", nargs="+", default=None, metavar="ID",
                        help=f"only these check ids or families ({', '.join(sorted(FAMILIES))}; default all)")
    parser.add_argument("--engine", choices=ENGINE_NAMES, default=None,
                        help="ray engine for the checks that simulate (default: mitsuba, or open3d where libLLVM "
                             "19 is missing)")


def main(args: argparse.Namespace) -> int:
    """Handler of ``railcert validate-tool``: run, print one line per check, return 0 (all pass) or 1.

    Parameters
    ----------
    args : argparse.Namespace
        ``out``, ``only``, ``engine`` from :func:`add_arguments`; optionally
        ``overrides`` (check id -> keyword arguments, :func:`run_tool_validation`).

    Raises
    ------
    ToolCheckError
        An unknown ``--only`` entry (the CLI prints it and exits with 2).
    """
    # a caller (a test, a script) may set args.overrides to feed wrong inputs, see run_tool_validation
    validation = __getattr__("run_tool_validation")(args.out, only=args.only, engine_name=args.engine,
                                                    overrides=getattr(args, "overrides", None))
    for check in validation.checks:
        mark = "PASS" if check.passed else "FAIL"
        what = f"error: {check.error}" if check.error else \
            f"max deviation {check.max_deviation:.3g} {check.unit} (tolerance {check.tolerance:.3g}" \
            f"{' relative' if check.comparison == 'rel' else ''}; {100 * check.tolerance_used:.3g} % of it used)"
        print(f"{mark} {check.id}: {what}")
    n, failed = len(validation.checks), len(validation.failed)
    print(f"{n - failed} of {n} checks passed (railcert {validation.environment['railcert']}, engine "
          f"{validation.environment['engine']}); wrote {validation.json_path} and {validation.html_path}")
    return EXIT_PASS if validation.passed else EXIT_FAIL
