"""``railcert history``, ``diff`` and ``nightly``: registration of :mod:`railcert.harness.history.cli`."""

from __future__ import annotations

import argparse


def register(commands: argparse._SubParsersAction) -> None:
    from railcert.harness.history import cli as history_cli  # light: SQLAlchemy/SciPy load when a command runs; lazy

    for name, helptext in (("history", "keep the history of finished runs (SQLite or PostgreSQL)"),
                           ("diff", "compare two runs of a campaign: pass-rate changes, flipped cases, shifts"),
                           ("nightly", "run a night: campaigns, history, diff against the baseline, page, JUnit")):
        sub = commands.add_parser(name, help=helptext, description=getattr(history_cli, f"DESCRIPTION_{name.upper()}"),
                                  epilog=getattr(history_cli, f"EPILOG_{name.upper()}"),
                                  formatter_class=argparse.RawDescriptionHelpFormatter)
        getattr(history_cli, f"add_arguments_{name}")(sub)
        sub.set_defaults(handler=getattr(history_cli, f"main_{name}"))
