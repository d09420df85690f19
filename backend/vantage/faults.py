"""Infrastructure faults told apart from bugs: a full disk, a locked database, a read-only data folder.

`fault_of(exc)` names such a fault as an `UnavailableError` (HTTP 507 for a full disk, else 503, with a
retry hint) whose message says what happened and what to do, or returns None for anything else. The API's
error handler and the job runner use it, so neither shows a raw ``OSError: [Errno 28]`` or
``OperationalError … database is locked``.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

from vantage.errors import UnavailableError

_FULL = (errno.ENOSPC, errno.EDQUOT)
#: A read-only file system, or a folder the server's user may not write (mode bits, an immutable flag).
_READ_ONLY = (errno.EROFS, errno.EACCES, errno.EPERM)
#: Substrings of database messages (SQLite's and PostgreSQL's) and what they mean.
_DB_MESSAGES = (
    ("database is locked", "locked"), ("database table is locked", "locked"), ("database is busy", "locked"),
    ("lock timeout", "locked"), ("could not obtain lock", "locked"),
    ("database or disk is full", "full"), ("no space left on device", "full"), ("disk quota exceeded", "full"),
    ("readonly database", "read-only"), ("read-only file system", "read-only"),
    ("unable to open database file", "read-only"),
)


def _chain(exc: BaseException) -> list[BaseException]:
    seen: list[BaseException] = []
    current: BaseException | None = exc
    while current is not None and current not in seen and len(seen) < 10:
        seen.append(current)
        current = current.__cause__ or current.__context__
    return seen


def fault_of(exc: BaseException) -> UnavailableError | None:
    """The infrastructure fault behind `exc` (or any exception it was raised from), or None."""
    for e in _chain(exc):
        if isinstance(e, UnavailableError):
            return e
        if isinstance(e, OSError) and e.errno in _FULL:
            return full_disk(e.strerror or "no space left on device")
        if isinstance(e, OSError) and e.errno in _READ_ONLY:
            return read_only(getattr(e, "filename", None))
        text = str(getattr(e, "orig", None) or e).lower() if type(e).__name__ in (
            "OperationalError", "InternalError", "DiskFull", "LockNotAvailable") else ""
        for needle, kind in _DB_MESSAGES:
            if needle in text:
                if kind == "locked":
                    return UnavailableError(
                        "the database is locked by another process or connection (a backup, a second server, a "
                        "tool holding a write transaction); nothing was changed — retry in a few seconds",
                        retry_after_s=5)
                return full_disk("the database's disk is full") if kind == "full" else read_only(None)
    return None


def full_disk(reason: str) -> UnavailableError:
    return UnavailableError(f"the disk of the data folder is full ({reason}); nothing was stored — free some space "
                            "(`vantage db gc` deletes unused images) and retry", retry_after_s=300,
                            insufficient_storage=True)


def read_only(path: str | None) -> UnavailableError:
    where = f" ({path})" if path else ""
    return UnavailableError(f"the data folder cannot be written{where}: it is read-only or not the server's user's; "
                            "nothing was stored — make VANTAGE_DATA_DIR writable and retry", retry_after_s=300)


def check_writable(folder: Path) -> None:
    """Create `folder` if needed and write and remove a file in it; `UnavailableError` in one sentence if that
    fails (a read-only folder, a full disk), so a server does not start on a folder it cannot use."""
    probe = folder / f".vantage-write-check-{os.getpid()}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with open(probe, "wb") as out:
            out.write(b"ok")
            out.flush()
            os.fsync(out.fileno())
        probe.unlink()
    except OSError as exc:
        fault = fault_of(exc)
        reason = exc.strerror or type(exc).__name__
        raise UnavailableError(f"the data folder {folder} cannot be written ({reason}); "
                               + ("free some space" if fault is not None and fault.insufficient_storage else
                                  "make VANTAGE_DATA_DIR a folder the server's user may write")
                               + ", or point VANTAGE_DATA_DIR elsewhere") from None
