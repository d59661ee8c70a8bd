"""``railcert bundle``, ``verify`` and ``keygen``: registration of :mod:`railcert.harness.bundle`."""

from __future__ import annotations

import argparse


def register(commands: argparse._SubParsersAction) -> None:
    from railcert.harness.bundle import cli as bundle  # lazy, light: archives, keys, verification load in handlers

    for name, helptext in (("bundle", "pack a finished run into an audit bundle"),
                           ("verify", "verify an audit bundle offline (hashes, signature, expansion, replay)"),
                           ("keygen", "make an Ed25519 key pair for signing bundles")):
        sub = commands.add_parser(name, help=helptext, description=getattr(bundle, f"DESCRIPTION_{name.upper()}"),
                                  epilog=getattr(bundle, f"EPILOG_{name.upper()}"),
                                  formatter_class=argparse.RawDescriptionHelpFormatter)
        getattr(bundle, f"add_arguments_{name}")(sub)
        sub.set_defaults(handler=getattr(bundle, f"main_{name}"))
