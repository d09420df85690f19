"""Infrastructure faults told apart from bugs: a full disk, a locked database, a read-only data folder.

`fault_of(exc)` names such a fault as an `UnavailableError` (HTTP 507 for a full disk, else 503, with a
retry hint) whose message says what happened and what to do, or returns None for anything else. The API's
error handler and the job runner use it, so neither shows a raw ``OSError: [Errno 28]`` or
``OperationalError … database is locked``.
"""

from __future__ import annotations

import errno

from vantage.errors import UnavailableError

_FULL = (errno.ENOSPC, errno.EDQUOT)
_READ_ONLY = (errno.EROFS,)
#: Substrings of database messages (SQLite's and PostgreSQL's) and what they mean.
_DB_MESSAGES = (
    ("database is locked", "locked"), ("database table is locked", "locked"), ("database is busy", "locked"),
    ("lock timeout", "locked"), ("could not obtain lock", "locked"),
    ("database or disk is full", "full"), ("no space left on device", "full"), ("disk quota exceeded", "full"),
    ("readonly database", "read-only"), ("read-only file system", "read-only"),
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
    return UnavailableError(f"the data folder{where} is read-only; nothing was stored — make VANTAGE_DATA_DIR "
                            "writable for the server's user and retry", retry_after_s=300)
