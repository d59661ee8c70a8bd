"""``railcert validate``: check scenario files."""

from __future__ import annotations

import argparse
import sys

from railcert.harness.cli.case import print_error, scenario, scenario_options
from railcert.harness.defaults import DEFAULT_MAX_CASES
from railcert.harness.errors import ScenarioError
from railcert.harness.outcomes import EXIT_INVALID, EXIT_OK


_VALIDATE_EPILOG = """\
Checks each file and everything it extends or includes: YAML, keys, types,
units and ranges, parameter references, axes, constraints and the expansion.
Prints 'FILE: ok, N cases' per valid file; otherwise every problem as
FILE:LINE:COL: field.path=value: rule, and exits with status 2.

examples:
  railcert validate scenarios/*.yaml
  railcert validate --max-cases 5000 scenarios/weather.yaml
"""


def register(commands: argparse._SubParsersAction) -> None:
    validate = commands.add_parser("validate", help="check scenario files", epilog=_VALIDATE_EPILOG,
                                   formatter_class=argparse.RawDescriptionHelpFormatter,
                                   description="Validate scenario files.")
    validate.add_argument("files", nargs="+", metavar="FILE", help="scenario files (YAML)")
    validate.add_argument("--max-cases", type=int, default=DEFAULT_MAX_CASES, metavar="N",
                          help=f"refuse expansions with more than N cases (default {DEFAULT_MAX_CASES})")
    scenario_options(validate)
    validate.set_defaults(handler=_validate)


def _validate(args) -> int:
    from railcert.harness.expand import count_cases  # lazy: only this command loads it

    status = EXIT_OK
    for file in args.files:
        try:
            spec = scenario(file, args)
            # counted without building a million Case objects where it can be; a searched file has no count
            count = None if spec.searched else count_cases(spec)
        except ScenarioError as error:
            print_error(error)
            status = EXIT_INVALID
            continue
        for warning in spec.warnings:
            print(f"warning: {warning}", file=sys.stderr)
        if count is None:
            print(f"{file}: ok, searched over {spec.search_space()} (railcert search {file})")
            continue
        print(f"{file}: ok, {count.cases} cases" + (" (built to count them)" if count.built else ""))
    return status
