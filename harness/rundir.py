"""The run directory's guards: one run at a time, records that prove their own integrity, honest full disks.

* :class:`RunLock` -- ``DIR/.lock`` holds the PID, host, start time and
  command of the run using the directory, locked with ``fcntl.flock`` for the
  run's lifetime.  The kernel drops the lock when its process dies, however it
  dies, so a lock file whose lock nobody holds is stale by construction and is
  taken over (with a notice); a live one refuses the second run by name.
* :func:`seal_record` / :func:`open_record` -- every case record carries the
  SHA-256 of the canonical JSON of its content, so a truncated, empty or
  edited record is recognised instead of being trusted.
* :func:`write_file` / :func:`writing` -- writes that turn "no space left on
  device" (``ENOSPC``, ``EDQUOT``) into a :class:`RunWriteError` naming the
  file, instead of a traceback.
* :func:`make_run_dir` -- the ``--out`` directory is created and proved
  writable before any case runs.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import socket
import sys
import tempfile
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterator

from railcert.harness.errors import RailcertError
from railcert.harness.fileio import atomic_write_bytes

__all__ = ["RunDirectoryError", "RunWriteError", "CaseRecordError", "EXIT_WRITE_FAILED", "RunLock", "make_run_dir",
           "writing", "write_file", "canonical_json", "seal_record", "open_record", "RECORD_CHECKSUM_KEY"]

#: Exit status of a run stopped by a full disk: the same as a crashed case (the run did not finish).
EXIT_WRITE_FAILED = 3
#: The key of a case record that holds the SHA-256 of the rest of the record.
RECORD_CHECKSUM_KEY = "sha256"
LOCK_NAME = ".lock"

_NO_SPACE = {errno.ENOSPC, errno.EDQUOT}
# pyarrow reports a full disk as an OSError without errno, only with the C library's message
_NO_SPACE_TEXT = {"No space left on device": errno.ENOSPC, "Disk quota exceeded": errno.EDQUOT}


class RunDirectoryError(RailcertError):
    """The output directory cannot hold this run (another run's settings, a file, read-only, in use)."""


class RunWriteError(RailcertError):
    """A file of the run could not be written because the disk (or the quota) is full."""

    exit_code = EXIT_WRITE_FAILED

    def __init__(self, path, error_number: int = errno.ENOSPC) -> None:
        self.path, self.errno = str(path), error_number
        reason = "no space left on device" if error_number != errno.EDQUOT else \
            "no space left on device (disk quota exceeded)"
        super().__init__(f"{reason} writing {self.path}: the run stopped before it finished and wrote no "
                         "manifest; free space (or use an --out on a larger disk) and run the same command "
                         "again to resume the missing cases")

    def __reduce__(self):  # sent from a worker process to the driver
        return type(self), (self.path, self.errno)


class CaseRecordError(RailcertError):
    """A case record is unreadable, truncated or does not match its checksum."""


# --- writes ---------------------------------------------------------------------

def _no_space_errno(exc: OSError) -> int | None:
    if exc.errno in _NO_SPACE:
        return exc.errno
    text = str(exc)
    return next((code for message, code in _NO_SPACE_TEXT.items() if message in text), None)


@contextmanager
def writing(path: str | os.PathLike) -> Iterator[None]:
    """Turn a full disk while writing ``path`` into :class:`RunWriteError`; other errors pass unchanged."""
    try:
        yield
    except OSError as exc:
        code = _no_space_errno(exc)
        if code is None:
            raise
        raise RunWriteError(path, code) from exc


def write_file(path: str | os.PathLike, data: bytes) -> Path:
    """:func:`railcert.harness.fileio.atomic_write_bytes` that raises :class:`RunWriteError` on a full disk."""
    with writing(path):
        return atomic_write_bytes(path, data)


def make_run_dir(out: str | os.PathLike) -> Path:
    """Create the run directory ``out`` (with its parents) and prove that files can be written in it.

    Raises
    ------
    RunDirectoryError
        ``out`` (or a parent) is a file, the file system is read-only, permission
        is denied, or the disk is full -- said before any case runs.
    """
    out = Path(out)
    where = f"--out={out}"
    if out.exists() and not out.is_dir():
        raise RunDirectoryError(f"{where}: is a file, not a directory; a run directory holds cases/, the results "
                                "and the report: name a new or an existing run directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test.", dir=out)
        os.close(fd)
        os.unlink(probe)
    except (FileExistsError, NotADirectoryError):
        raise RunDirectoryError(f"{where}: a parent of it is a file, not a directory; name a directory "
                                "whose parents are directories") from None
    except OSError as exc:
        if exc.errno == errno.EROFS:
            reason = "is on a read-only file system"
        elif exc.errno in (errno.EACCES, errno.EPERM):
            reason = "is not writable (permission denied)"
        elif _no_space_errno(exc) is not None:
            reason = "has no space left on its device"
        else:
            reason = f"cannot be written ({exc.strerror or exc})"
        raise RunDirectoryError(f"{where}: {reason}; a run writes its cases, results and report there: "
                                "name a writable directory") from None
    return out


# --- case records -----------------------------------------------------------------

def canonical_json(value: Any) -> bytes:
    """The one serialisation a checksum is taken of: sorted keys, no spaces, strict JSON, UTF-8."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode()


def seal_record(content: dict) -> bytes:
    """The bytes of a case record: ``content`` (strict-JSON values) with the SHA-256 of its canonical JSON
    (:func:`canonical_json`) under :data:`RECORD_CHECKSUM_KEY`."""
    if RECORD_CHECKSUM_KEY in content:
        raise ValueError(f"a record's content may not hold the key {RECORD_CHECKSUM_KEY!r}")
    digest = hashlib.sha256(canonical_json(content)).hexdigest()
    # stored in the content's own key order (a row's columns keep their order); the checksum does not depend on it
    return json.dumps({**content, RECORD_CHECKSUM_KEY: digest}, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False).encode() + b"\n"


def open_record(path: str | os.PathLike, *, object_hook: Callable | None = None) -> dict:
    """The content of a sealed case record (without its checksum).

    Raises
    ------
    CaseRecordError
        The file is empty, unreadable, not JSON (truncated), has no checksum, or
        its content does not match the checksum (edited).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CaseRecordError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if not data.strip():
        raise CaseRecordError(f"{path}: is empty")
    try:
        record = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CaseRecordError(f"{path}: is not valid JSON (truncated?): {exc}") from None
    if not isinstance(record, dict) or not isinstance(record.get(RECORD_CHECKSUM_KEY), str):
        raise CaseRecordError(f"{path}: has no {RECORD_CHECKSUM_KEY} checksum (not written by this railcert, "
                              "or edited)")
    stored = record.pop(RECORD_CHECKSUM_KEY)
    actual = hashlib.sha256(canonical_json(record)).hexdigest()
    if actual != stored:
        raise CaseRecordError(f"{path}: content does not match its {RECORD_CHECKSUM_KEY} checksum (edited or "
                              f"damaged: stored {stored[:12]}, content {actual[:12]})")
    if object_hook is not None:
        record = json.loads(data, object_hook=object_hook)
        record.pop(RECORD_CHECKSUM_KEY)
    return record


# --- the lock ---------------------------------------------------------------------

def _now_iso() -> str:
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def _describe(holder: dict | None) -> str:
    if holder is None:
        return "railcert run (it has not yet written its pid)"
    if not holder:
        return "railcert run (its lock file is unreadable)"
    return (f"{holder.get('program', 'railcert run')}, pid {holder.get('pid', '?')} on host "
            f"{holder.get('host', '?')} since {holder.get('since', '?')}")


class RunLock:
    """``DIR/.lock``, held with ``fcntl.flock`` from :meth:`acquire` to :meth:`release` (or the process's end).

    The file is never deleted: unlinking a lock file lets a third run lock a
    new inode while the second still holds the old one.  A released lock is an
    empty file; one with a holder in it that nobody locks was left by a process
    that died, and is taken over with a notice.

    Use as ``with RunLock(out, notice=print):``.
    """

    def __init__(self, out_dir, *, notice: Callable[[str], None] | None = None, program: str = "railcert run") -> None:
        self.out_dir, self.path = Path(out_dir), Path(out_dir) / LOCK_NAME
        self.notice, self.program = notice, program
        self._fd: int | None = None

    def acquire(self) -> "RunLock":
        """Take the lock, or raise :class:`RunDirectoryError` naming the run that holds it."""
        with writing(self.path):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = self._read(fd)
            os.close(fd)
            raise RunDirectoryError(f"--out={self.out_dir} is in use by {_describe(holder)}; wait for it or use "
                                    "another --out") from None
        try:
            previous = self._read(fd)
            if previous is not None and self.notice is not None:
                self.notice(f"--out={self.out_dir}: taking over the stale lock of {_describe(previous)} "
                            "(that process ended without releasing it)")
            holder = {"program": self.program, "pid": os.getpid(), "host": socket.gethostname(),
                      "since": _now_iso(), "command": " ".join(sys.argv)}
            data = json.dumps(holder, sort_keys=True).encode() + b"\n"
            with writing(self.path):
                os.ftruncate(fd, 0)
                os.pwrite(fd, data, 0)
                os.fsync(fd)
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd
        return self

    def release(self) -> None:
        """Empty the lock file (a clean end) and unlock it; a no-op when not held."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            os.ftruncate(fd, 0)
        finally:
            os.close(fd)  # closing the descriptor drops the flock

    @property
    def held(self) -> bool:
        return self._fd is not None

    @staticmethod
    def _read(fd: int) -> dict | None:
        """The holder recorded in the lock file; ``{}`` for an unreadable one, ``None`` for an empty one."""
        size = os.fstat(fd).st_size
        if size == 0:
            return None
        try:
            holder = json.loads(os.pread(fd, min(size, 1 << 16), 0))
        except (UnicodeDecodeError, json.JSONDecodeError):
            return {}
        return holder if isinstance(holder, dict) else {}

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
