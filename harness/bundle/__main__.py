"""``python -m railcert.harness.bundle bundle|verify|keygen``: the three commands without the ``railcert`` CLI."""

from __future__ import annotations

import argparse
import sys

from railcert.harness.bundle import cli


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m railcert.harness.bundle")
    commands = parser.add_subparsers(dest="command", required=True)
    for name in ("bundle", "verify", "keygen"):
        sub = commands.add_parser(name, description=getattr(cli, f"DESCRIPTION_{name.upper()}"),
                                  epilog=getattr(cli, f"EPILOG_{name.upper()}"),
                                  formatter_class=argparse.RawDescriptionHelpFormatter)
        getattr(cli, f"add_arguments_{name}")(sub)
        sub.set_defaults(handler=getattr(cli, f"main_{name}"))
    return parser



if __name__ == "__main__":
    _arguments = _parser().parse_args()
    sys.exit(_arguments.handler(_arguments))
