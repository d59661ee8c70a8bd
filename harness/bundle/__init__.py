"""Audit bundles an assessor verifies offline: ``railcert bundle``, ``railcert verify``, ``railcert keygen``.

A bundle (``.tar.zst`` or ``.zip``) holds, at fixed member names::

    MANIFEST.json             format and version, the run's document id, SHA-256 of every other member
    MANIFEST.json.sig         Ed25519 signature over MANIFEST.json's bytes (only with ``--sign KEY``)
    manifest.json             the run's manifest, as written by the run
    run.json, cases.parquet, cases/<id>.json, results.parquet, timings.parquet, junit.xml,
    report.html, report.pdf, artefacts/...
                              every file the run's manifest lists, at its name in the run directory
    scenario/...              the scenario files exactly as read: the top file and every ``extends`` /
                              ``include``, under their common ancestor folder (so ``extends`` resolves)
    environment.lock.json     every installed distribution, Python and platform (identity.environment_lock)
    inputs/calibration/...    the calibration files the rig read
    inputs/fmu/...            the closed loop's FMU binary (its source hash is in MANIFEST.json)
    tool_validation/...       the tool-validation report (railcert.harness.toolcheck)

Archives are deterministic: members sorted by name, mtime, uid, gid and mode fixed, so the same run (with
its ``tool_validation/`` in the run directory) gives the same bundle bytes.

``railcert verify`` reads nothing outside the bundle but railcert's installed code: it re-hashes every
member, checks the signature, re-expands the bundled scenario, compares every results row with its case
record, and replays a reproducible draw of cases, comparing values within
:data:`railcert.harness.determinism.RESULT_TOLERANCES`.

Modules: :mod:`~railcert.harness.bundle.archive` (member names, archives, errors), :mod:`~railcert.harness.bundle.write`
(:func:`write_bundle`), :mod:`~railcert.harness.bundle.keys` (Ed25519), :mod:`~railcert.harness.bundle.verify`
(:func:`verify_bundle`) and :mod:`~railcert.harness.bundle.cli`; the ``railcert bundle | verify | keygen`` commands
register in ``harness/cli/bundle.py``.
"""

from __future__ import annotations

import importlib

#: public name -> the module that defines it; they load on first use, so that building the command line's
#: parser (harness/cli/bundle.py reads the descriptions and arguments in .cli) imports no archive, key or
#: determinism code
_LAZY = {
    **{name: "archive" for name in ("BUNDLE_FORMAT", "BUNDLE_FORMAT_VERSION", "EXIT_MISMATCH", "EXIT_UNREADABLE",
                                    "EXIT_VERIFIED", "LOCK_NAME", "MANIFEST_NAME", "SIGNATURE_NAME", "BundleError",
                                    "BundleReadError", "_json_bytes", "_sha256", "pack_members",
                                    "read_bundle_members")},
    **{name: "cli" for name in ("DESCRIPTION_BUNDLE", "DESCRIPTION_KEYGEN", "DESCRIPTION_VERIFY", "EPILOG_BUNDLE",
                                "EPILOG_KEYGEN", "EPILOG_VERIFY", "add_arguments_bundle", "add_arguments_keygen",
                                "add_arguments_verify", "main_bundle", "main_keygen", "main_verify")},
    "keygen": "keys",
    **{name: "verify" for name in ("Mismatch", "VerifyReport", "replay_draw", "run_document_id", "values_equal",
                                   "verify_bundle")},
    **{name: "write" for name in ("check_run_dir", "write_bundle")},
}

__all__ = ["BUNDLE_FORMAT", "BUNDLE_FORMAT_VERSION", "MANIFEST_NAME", "SIGNATURE_NAME", "LOCK_NAME",
           "BundleError", "BundleReadError", "Mismatch", "VerifyReport", "write_bundle", "verify_bundle", "keygen",
           "read_bundle_members", "pack_members", "check_run_dir", "run_document_id", "replay_draw", "values_equal",
           "EXIT_VERIFIED", "EXIT_MISMATCH", "EXIT_UNREADABLE",
           "DESCRIPTION_BUNDLE", "EPILOG_BUNDLE", "DESCRIPTION_VERIFY", "EPILOG_VERIFY",
           "DESCRIPTION_KEYGEN", "EPILOG_KEYGEN", "add_arguments_bundle", "add_arguments_verify",
           "add_arguments_keygen", "main_bundle", "main_verify", "main_keygen"]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'railcert.harness.bundle' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"railcert.harness.bundle.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(__all__)
