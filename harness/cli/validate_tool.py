"""``railcert validate-tool``: registration of :mod:`railcert.harness.toolcheck`."""

from __future__ import annotations

import argparse


def register(commands: argparse._SubParsersAction) -> None:
    from railcert.harness import toolcheck  # light: its checks import the sensor stack only when they run

    validate_tool = commands.add_parser("validate-tool", help="validate railcert itself against analytic and "
                                        "published references (EN 50716 §6.7 tool evidence)",
                                        description=toolcheck.DESCRIPTION, epilog=toolcheck.EPILOG,
                                        formatter_class=argparse.RawDescriptionHelpFormatter)
    toolcheck.add_arguments(validate_tool)
    validate_tool.set_defaults(handler=toolcheck.main)
