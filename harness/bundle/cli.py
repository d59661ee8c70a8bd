"""``railcert bundle | verify | keygen``: descriptions, arguments and handlers (see ``harness/cli/bundle.py``)."""

from __future__ import annotations

import argparse
import sys

__all__ = ["DESCRIPTION_BUNDLE", "EPILOG_BUNDLE", "DESCRIPTION_VERIFY", "EPILOG_VERIFY", "DESCRIPTION_KEYGEN",
           "EPILOG_KEYGEN", "add_arguments_bundle", "add_arguments_verify", "add_arguments_keygen", "main_bundle",
           "main_verify", "main_keygen"]


DESCRIPTION_BUNDLE = ("Pack a finished run (scenario files, cases, records, results, report, environment lock, "
                      "calibration, FMU, tool validation) into one audit bundle an assessor verifies offline.")
EPILOG_BUNDLE = """\
The run must be complete (manifest.json complete: true) and its files must
match its manifest; every problem is listed otherwise. Run it from the folder
the campaign was started in (scenario and calibration paths are relative to
it), or give --base-dir. The same run gives the same bundle bytes.

exit status: 0 written, 2 the run cannot be bundled or the key cannot sign.

examples:
  railcert run scenarios/person_on_track.yaml --cases 578de1a71a07 5ed53d80d40a --out runs/pot
  railcert bundle runs/pot --out pot.tar.zst
  railcert bundle runs/pot --out pot.zip --sign signer.private.pem
"""

DESCRIPTION_VERIFY = ("Verify an audit bundle offline: member hashes, signature, re-expansion of the bundled "
                      "scenario, results against case records, and a replay of drawn cases.")
EPILOG_VERIFY = """\
Reads nothing outside the bundle but railcert's installed code. The replayed
cases are drawn with the bundle's MANIFEST.json hash as seed (the same cases
on every verifier); their values are compared within the per-column
tolerances of railcert.harness.determinism.RESULT_TOLERANCES, verdicts exactly.

exit status: 0 verified, 1 a mismatch (each named by file, case, column and
both values), 2 not a bundle or unreadable.

examples:
  railcert verify pot.tar.zst
  railcert verify pot.tar.zst --replay all --public-key signer.public.pem
  railcert verify pot.zip --replay 0
"""

DESCRIPTION_KEYGEN = "Make an Ed25519 key pair for signing audit bundles (PEM; the private key file mode 0600)."
EPILOG_KEYGEN = """\
Writes PREFIX.private.pem (keep it; `railcert bundle --sign`) and
PREFIX.public.pem (give it to the assessor; `railcert verify --public-key`).
An existing key is never overwritten.

exit status: 0 written, 2 a key file exists or cannot be written.

examples:
  railcert keygen --out signer
  railcert bundle runs/pot --out pot.tar.zst --sign signer.private.pem
"""


def _replay_count(text: str) -> int | str:
    if text == "all":
        return "all"
    try:
        count = int(text)
    except ValueError:
        count = -1
    if count < 0:
        raise argparse.ArgumentTypeError(f"--replay {text!r}: a number of cases >= 0 or 'all'")
    return count


def add_arguments_bundle(parser: argparse.ArgumentParser) -> None:
    """Add RUN_DIR, ``--out``, ``--sign`` and ``--base-dir`` to the ``bundle`` subcommand's parser."""
    parser.add_argument("run_dir", metavar="RUN_DIR", help="the --out folder of a finished `railcert run`")
    parser.add_argument("--out", required=True, metavar="NAME.tar.zst|NAME.zip", help="the bundle to write")
    parser.add_argument("--sign", "--sign-key", dest="sign_key", default=None, metavar="KEY",
                        help="Ed25519 private key (PEM, `railcert keygen`): adds MANIFEST.json.sig")
    parser.add_argument("--base-dir", default=None, metavar="DIR",
                        help="the folder the run was started in (default: the folder its manifest records, "
                             "else the working directory)")


def add_arguments_verify(parser: argparse.ArgumentParser) -> None:
    """Add BUNDLE, ``--replay`` and ``--public-key`` to the ``verify`` subcommand's parser."""
    parser.add_argument("bundle", metavar="BUNDLE", help="a .tar.zst or .zip written by `railcert bundle`")
    parser.add_argument("--replay", type=_replay_count, default=5, metavar="N|all",
                        help="cases to re-run and compare (default 5; 0 none; all every case)")
    parser.add_argument("--public-key", default=None, metavar="FILE",
                        help="the signer's public key (PEM): the signature must verify")


def add_arguments_keygen(parser: argparse.ArgumentParser) -> None:
    """Add ``--out PREFIX`` to the ``keygen`` subcommand's parser."""
    parser.add_argument("--out", required=True, metavar="PREFIX",
                        help="writes PREFIX.private.pem and PREFIX.public.pem")


def main_bundle(args: argparse.Namespace) -> int:
    """Handler of ``railcert bundle``: 0 written, 2 refused (every problem printed)."""
    from railcert.harness.bundle.archive import (  # lazy: only this command loads it
        EXIT_UNREADABLE, EXIT_VERIFIED, BundleError)
    from railcert.harness.bundle.write import write_bundle  # lazy: only this command loads it

    try:
        out = write_bundle(args.run_dir, args.out, sign_key=args.sign_key, base_dir=getattr(args, "base_dir", None))
    except BundleError as error:
        print(str(error), file=sys.stderr)
        return EXIT_UNREADABLE
    print(f"bundle: {out} ({out.stat().st_size} bytes)")
    return EXIT_VERIFIED


def main_verify(args: argparse.Namespace) -> int:
    """Handler of ``railcert verify``: 0 verified, 1 a mismatch, 2 not a bundle (one line, no traceback)."""
    from railcert.harness.bundle.archive import EXIT_UNREADABLE, BundleReadError  # lazy: only this command loads it
    from railcert.harness.bundle.verify import verify_bundle  # lazy: only this command loads it

    try:
        report = verify_bundle(args.bundle, replay=args.replay, public_key=args.public_key)
    except BundleReadError as error:
        print(str(error), file=sys.stderr)
        return EXIT_UNREADABLE
    print(report.render())
    return report.exit_code


def main_keygen(args: argparse.Namespace) -> int:
    """Handler of ``railcert keygen``: 0 written, 2 a key exists or cannot be written."""
    from railcert.harness.bundle.archive import (  # lazy: only this command loads it
        EXIT_UNREADABLE, EXIT_VERIFIED, BundleError)
    from railcert.harness.bundle.keys import keygen  # lazy: only this command loads it

    try:
        private_path, public_path = keygen(args.out)
    except BundleError as error:
        print(str(error), file=sys.stderr)
        return EXIT_UNREADABLE
    print(f"private key: {private_path} (mode 0600; keep it secret)\npublic key: {public_path}")
    return EXIT_VERIFIED
