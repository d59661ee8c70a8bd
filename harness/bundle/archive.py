"""The audit bundle's format: member names, errors, deterministic archives (``.tar.zst``, ``.zip``), hashes.

The layout of a bundle is described in :mod:`railcert.harness.bundle`; this module is what writing
(:mod:`railcert.harness.bundle`) and verifying (:mod:`railcert.harness.bundle.verify`) share.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import stat
import tarfile
import zipfile
from pathlib import Path
from typing import Iterable, Mapping

from railcert.harness.errors import RailcertError
from railcert.harness.fileio import atomic_write_bytes

__all__ = ["BUNDLE_FORMAT", "BUNDLE_FORMAT_VERSION", "MANIFEST_NAME", "SIGNATURE_NAME", "LOCK_NAME",
           "RUN_MANIFEST_NAME", "SCENARIO_DIR", "CALIBRATION_DIR", "FMU_DIR", "TOOL_VALIDATION_DIR",
           "EXIT_VERIFIED", "EXIT_MISMATCH", "EXIT_UNREADABLE", "BundleError", "BundleReadError",
           "pack_members", "read_bundle_members"]

#: ``format`` of MANIFEST.json: a bundle of another tool (or none) is refused outright.
BUNDLE_FORMAT = "railcert-audit-bundle"
#: ``format_version`` of MANIFEST.json; a verifier refuses versions it does not know.
BUNDLE_FORMAT_VERSION = 1
MANIFEST_NAME = "MANIFEST.json"
SIGNATURE_NAME = "MANIFEST.json.sig"
LOCK_NAME = "environment.lock.json"
RUN_MANIFEST_NAME = "manifest.json"
SCENARIO_DIR = "scenario"
CALIBRATION_DIR = "inputs/calibration"
FMU_DIR = "inputs/fmu"
TOOL_VALIDATION_DIR = "tool_validation"

EXIT_VERIFIED, EXIT_MISMATCH, EXIT_UNREADABLE = 0, 1, 2

#: 2000-01-01T00:00:00Z: the mtime of every tar member (a fixed time makes the bytes reproducible).
_TAR_MTIME = 946684800
#: The earliest time a zip entry can hold (DOS time); fixed for the same reason.
_ZIP_DATE_TIME = (1980, 1, 1, 0, 0, 0)
_MEMBER_MODE = 0o644
#: zstd level: 19 gives run directories (parquet already zstd inside, JSON, HTML) near-minimal size in
#: about a second per 10 MB; single-threaded, so the frame bytes do not depend on the host's cores.
_ZSTD_LEVEL = 19
_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
_ZIP_MAGICS = (b"PK\x03\x04", b"PK\x05\x06")
_SUFFIXES = (".tar.zst", ".zip")

class BundleError(RailcertError):
    """A run directory cannot be bundled (incomplete, or its files do not match its manifest), or a bundle
    cannot be written; ``problems`` lists every problem found."""

    exit_code = EXIT_UNREADABLE

    def __init__(self, message: str, problems: Iterable[str] = ()) -> None:
        self.problems = tuple(problems)
        super().__init__(message)


class BundleReadError(RailcertError):
    """The file is not a railcert audit bundle, or it is truncated or unreadable (``railcert verify`` exit 2)."""

    exit_code = EXIT_UNREADABLE


# --- archives -----------------------------------------------------------------------------------------

def _archive_kind(path: Path) -> str:
    name = path.name.lower()
    for suffix in _SUFFIXES:
        if name.endswith(suffix):
            return suffix
    raise BundleError(f"out={path}: a bundle is NAME.tar.zst or NAME.zip; name the file with one of these "
                      "suffixes")


def _tar_bytes(members: Mapping[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    # POSIX.1-2001: tarfile adds an extended header only for a name or value ustar cannot hold, and never
    # atime/ctime; owner names are emptied, so nothing of the bundling host enters the bytes
    with tarfile.open(fileobj=buffer, mode="w", format=tarfile.PAX_FORMAT) as archive:
        for name in sorted(members):
            data = members[name]
            info = tarfile.TarInfo(name)
            info.size, info.mtime, info.mode = len(data), _TAR_MTIME, _MEMBER_MODE
            info.uid = info.gid = 0
            info.uname = info.gname = ""
            info.type = tarfile.REGTYPE
            archive.addfile(info, io.BytesIO(data))
    return buffer.getvalue()


def _zip_bytes(members: Mapping[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, mode="w") as archive:
        for name in sorted(members):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.create_system = 3  # Unix, so that external_attr holds a Unix mode on every host
            info.external_attr = (stat.S_IFREG | _MEMBER_MODE) << 16
            archive.writestr(info, members[name], compresslevel=9)
    return buffer.getvalue()


def pack_members(members: Mapping[str, bytes], out_path: str | os.PathLike) -> Path:
    """Write ``members`` (name -> bytes) as a deterministic archive, its kind from ``out_path``'s suffix.

    Raises
    ------
    BundleError
        The suffix is neither ``.tar.zst`` nor ``.zip``.
    """
    import zstandard  # optional dependency: only .tar.zst bundles need it

    out = Path(out_path)
    if _archive_kind(out) == ".zip":
        data = _zip_bytes(members)
    else:
        data = zstandard.ZstdCompressor(level=_ZSTD_LEVEL, write_content_size=True, threads=0).compress(
            _tar_bytes(members))
    return atomic_write_bytes(out, data)


def _safe_member_name(name: str) -> bool:
    """A relative POSIX path without ``..``, empty or absolute parts: it cannot land outside a folder."""
    if not name or name.startswith("/") or "\\" in name or "\x00" in name:
        return False
    parts = name.split("/")
    return all(part not in ("", ".", "..") for part in parts)


def read_bundle_members(path: str | os.PathLike) -> dict[str, bytes]:
    """Every member of a bundle archive, name -> bytes.

    Raises
    ------
    BundleReadError
        The file is missing, is neither a zstd-compressed tar nor a zip, is truncated, or holds a member
        that is not a regular file with a safe relative name, or the same name twice.
    """
    import zstandard  # optional dependency: only .tar.zst bundles need it

    path = Path(path)
    try:
        with open(path, "rb") as handle:
            data = handle.read()
    except OSError as exc:
        raise BundleReadError(f"bundle={path}: cannot be read ({exc.strerror or exc}); name an existing "
                              "bundle file") from None
    members: dict[str, bytes] = {}

    def add(name: str, content: bytes) -> None:
        if not _safe_member_name(name):
            raise BundleReadError(f"bundle={path}: member {name!r} is not a relative path inside the bundle; "
                                  "a railcert bundle holds no such member (not a bundle, or tampered with)")
        if name in members:
            raise BundleReadError(f"bundle={path}: member {name!r} occurs twice; a railcert bundle names each "
                                  "member once (not a bundle, or tampered with)")
        members[name] = content

    try:
        if data.startswith(_ZSTD_MAGIC):
            tar_data = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data), read_across_frames=True).read()
            with tarfile.open(fileobj=io.BytesIO(tar_data), mode="r:") as archive:
                for info in archive:
                    if info.isdir():
                        continue
                    if not info.isfile():
                        raise BundleReadError(f"bundle={path}: member {info.name!r} is not a regular file (a "
                                              "link or device); a railcert bundle holds regular files only")
                    handle = archive.extractfile(info)
                    content = handle.read() if handle is not None else b""
                    if len(content) != info.size:
                        raise EOFError(f"member {info.name!r} is cut short")
                    add(info.name, content)
        elif data.startswith(_ZIP_MAGICS):
            with zipfile.ZipFile(io.BytesIO(data)) as archive:
                for info in archive.infolist():
                    if info.is_dir():
                        continue
                    if stat.S_ISLNK(info.external_attr >> 16):
                        raise BundleReadError(f"bundle={path}: member {info.filename!r} is a symbolic link; a "
                                              "railcert bundle holds regular files only")
                    add(info.filename, archive.read(info))
        else:
            raise BundleReadError(f"bundle={path}: not a railcert bundle (neither a .tar.zst nor a .zip archive: "
                                  f"it starts with {data[:4].hex() or 'nothing'}); name a file written by "
                                  "`railcert bundle`")
    except BundleReadError:
        raise
    except (zstandard.ZstdError, tarfile.TarError, zipfile.BadZipFile, EOFError, OSError, ValueError,
            zipfile.LargeZipFile, NotImplementedError) as exc:
        raise BundleReadError(f"bundle={path}: the archive is truncated or damaged ({type(exc).__name__}: {exc}); "
                              "copy the bundle again from its source") from None
    if MANIFEST_NAME not in members:
        raise BundleReadError(f"bundle={path}: holds no {MANIFEST_NAME}; not a railcert bundle (a railcert bundle "
                              f"lists its members in {MANIFEST_NAME})")
    return members


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _json_bytes(value) -> bytes:
    return (json.dumps(value, indent=1, sort_keys=True, ensure_ascii=False, allow_nan=False) + "\n").encode()


def _resolve(base: Path, stored: str) -> Path:
    path = Path(stored)
    return path if path.is_absolute() else base / path


def _read_parquet_rows(source) -> list[dict]:
    import pyarrow.parquet as pq  # pyarrow: only when tables are read (keeps `railcert --help` fast)

    return pq.read_table(source).to_pylist()


