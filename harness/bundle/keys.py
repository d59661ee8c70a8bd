"""Ed25519 keys of audit bundles: ``railcert keygen``, signing MANIFEST.json, checking its signature.

``cryptography`` is imported only here, when a key is made, a bundle signed or a signature checked.
"""

from __future__ import annotations

import os
from pathlib import Path

from railcert.harness.bundle.archive import BundleError, BundleReadError
from railcert.harness.fileio import atomic_write_bytes

__all__ = ["keygen", "sign_manifest", "check_signature"]


#: Per kind of key (private: True): the option it came from, how to fix an unreadable file, what a file that
#: does not load is not, how to fix that, and the advice after a key of another algorithm.
_KEY_TEXT = {
    True: ("sign_key", "name the private key file `railcert keygen` wrote", "not an unencrypted PEM private key",
           "make one with `railcert keygen`", " (make one with `railcert keygen`)"),
    False: ("public_key", "name the public key file `railcert keygen` wrote", "not a PEM public key",
            "name the .public.pem file `railcert keygen` wrote", ""),
}


def _load_key(path: Path, *, private: bool, error: type[Exception]) -> object:
    """The Ed25519 key (private or public) in the PEM file ``path``; ``error`` says which file and why not."""
    from cryptography.exceptions import UnsupportedAlgorithm  # optional dependency: only keys need it
    from cryptography.hazmat.primitives import serialization  # optional dependency: only keys need it
    from cryptography.hazmat.primitives.asymmetric import ed25519  # optional dependency: only keys need it

    option, fix_unreadable, not_pem, fix_not_pem, fix_algorithm = _KEY_TEXT[private]
    try:
        data = path.read_bytes()
        key = serialization.load_pem_private_key(data, password=None) if private else \
            serialization.load_pem_public_key(data)
    except OSError as exc:
        raise error(f"{option}={path}: cannot be read ({exc.strerror or exc}); {fix_unreadable}") from None
    except (ValueError, TypeError, UnsupportedAlgorithm) as exc:
        raise error(f"{option}={path}: {not_pem} ({exc}); {fix_not_pem}") from None
    if not isinstance(key, ed25519.Ed25519PrivateKey if private else ed25519.Ed25519PublicKey):
        raise error(f"{option}={path}: a {type(key).__name__}; bundles are signed with Ed25519 keys only"
                    f"{fix_algorithm}")
    return key


def sign_manifest(data: bytes, key_path: Path) -> bytes:
    """The Ed25519 signature of ``data`` (MANIFEST.json's bytes) with the private key in ``key_path``.

    Raises
    ------
    BundleError
        The key file cannot be read, is not an unencrypted PEM private key, or not an Ed25519 one.
    """
    return _load_key(key_path, private=True, error=BundleError).sign(data)


def check_signature(manifest_bytes: bytes, signature: bytes, public_key_path: Path) -> str | None:
    """``None`` when ``signature`` is the public key's signature of ``manifest_bytes``, else why not.

    Raises
    ------
    BundleReadError
        The key file cannot be read, is not a PEM public key, or not an Ed25519 one.
    """
    from cryptography.exceptions import InvalidSignature  # optional dependency: only signatures need it

    key = _load_key(public_key_path, private=False, error=BundleReadError)
    try:
        key.verify(signature, manifest_bytes)
    except InvalidSignature:
        return "does not verify with this public key (MANIFEST.json or the signature changed, or another key signed)"
    return None


def keygen(out_prefix: str | os.PathLike) -> tuple[Path, Path]:
    """Make an Ed25519 key pair for signing bundles: ``PREFIX.private.pem`` (mode 0600) and ``PREFIX.public.pem``.

    Raises
    ------
    BundleError
        Either file exists already (a key is never overwritten), or the folder cannot be written.
    """
    from cryptography.hazmat.primitives import serialization  # optional dependency: only keys need it
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey  # optional, as above

    prefix = os.fspath(out_prefix)
    private_path, public_path = Path(prefix + ".private.pem"), Path(prefix + ".public.pem")
    for path in (private_path, public_path):
        if path.exists():
            raise BundleError(f"out={path}: exists already; keygen never overwrites a key (a lost private key "
                              "cannot sign again): name another prefix or remove the old pair")
    key = Ed25519PrivateKey.generate()
    private_pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                    serialization.NoEncryption())
    public_pem = key.public_key().public_bytes(serialization.Encoding.PEM,
                                               serialization.PublicFormat.SubjectPublicKeyInfo)
    try:
        # created 0600 before any byte is written: the private key is never readable by others, whatever the umask
        descriptor = os.open(private_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(descriptor, "wb") as handle:
            os.fchmod(handle.fileno(), 0o600)
            handle.write(private_pem)
        atomic_write_bytes(public_path, public_pem)
    except OSError as exc:
        raise BundleError(f"out={prefix}: the key files cannot be written ({exc.strerror or exc}); name a "
                          "writable folder") from None
    return private_path, public_path
