"""``railcert report``: regenerate the report of a run."""

from __future__ import annotations

import argparse

from railcert.harness.outcomes import EXIT_OK


_REPORT_EPILOG = """\
Regenerates DIR/report.html from DIR/results.parquet, DIR/cases.parquet,
DIR/manifest.json and the artefacts of a run.

examples:
  railcert report runs/person-on-track
"""


def register(commands: argparse._SubParsersAction) -> None:
    report = commands.add_parser("report", help="regenerate the report of a run", epilog=_REPORT_EPILOG,
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 description="Regenerate DIR/report.html.")
    report.add_argument("dir", metavar="DIR", help="run directory")
    report.add_argument("--pdf", action="store_true", help="also write DIR/report.pdf (print layout)")
    report.add_argument("--allow-modified", action="store_true",
                        help="render a run whose files differ from its manifest; the report says which differ")
    report.set_defaults(handler=_report)


def _report(args) -> int:
    from pathlib import Path

    from railcert.harness.campaign import rewrite_report  # lazy: only this command loads it

    out = Path(args.dir)
    report = rewrite_report(out, pdf=args.pdf, allow_modified=args.allow_modified)
    print(f"report: {report}")
    if args.pdf:
        print(f"pdf: {out / 'report.pdf'}")
    return EXIT_OK
