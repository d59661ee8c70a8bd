"""``railcert expand``: list the cases of a campaign."""

from __future__ import annotations

import argparse
import json
import sys

from railcert.harness.cli.case import scenario, scenario_options
from railcert.harness.defaults import DEFAULT_MAX_CASES
from railcert.harness.outcomes import EXIT_OK


_EXPAND_EPILOG = """\
Lists the cases of a campaign in their deterministic order. With --json, one
JSON object per line with the keys case_id, campaign, scenario, repeat, seed,
requirements and params (non-finite numbers are written as the YAML spellings
".inf", "-.inf", ".nan", since JSON has no infinity).

examples:
  railcert expand scenarios/person_on_track.yaml
  railcert expand scenarios/person_on_track.yaml --json | head -n 3
"""


def register(commands: argparse._SubParsersAction) -> None:
    expand = commands.add_parser("expand", help="list the cases of a campaign", epilog=_EXPAND_EPILOG,
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 description="Expand a scenario file into its cases.")
    expand.add_argument("file", metavar="FILE", help="scenario file (YAML)")
    expand.add_argument("--json", action="store_true", help="one JSON object per line instead of a table")
    expand.add_argument("--max-cases", type=int, default=DEFAULT_MAX_CASES, metavar="N",
                        help=f"refuse expansions with more than N cases (default {DEFAULT_MAX_CASES})")
    scenario_options(expand)
    expand.set_defaults(handler=_expand)


def _expand(args) -> int:
    from railcert.harness.expand import expand  # lazy: only this command loads it

    spec = scenario(args.file, args)
    cases = expand(spec)
    out = sys.stdout
    if args.json:
        for case in cases:
            out.write(json.dumps(case.to_json(), ensure_ascii=False, allow_nan=False) + "\n")
        return EXIT_OK
    axes = [axis.name for axis in spec.axes]
    header = ["case_id", "repeat", *axes]
    rows = [[case.case_id, str(case.repeat), *(_cell(case.params[name]) for name in axes)] for case in cases]
    widths = [max(len(header[i]), *(len(row[i]) for row in rows)) for i in range(len(header))]
    out.write("  ".join(title.ljust(width) for title, width in zip(header, widths)).rstrip() + "\n")
    for row in rows:
        out.write("  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip() + "\n")
    out.write(f"{len(cases)} cases ({spec.campaign}, expand: {spec.expand}, repeats: {spec.repeats}, "
              f"seed: {spec.seed})\n")
    return EXIT_OK


def _cell(value) -> str:
    from railcert.harness.scenario.params import format_scalar  # lazy: only this command loads it

    if isinstance(value, (list, dict)):
        return json.dumps(value, separators=(",", ":"))
    return format_scalar(value)
