"""The database's data version: a number that changes whenever any connection, in any process, commits.

SQLite keeps one per connection (`PRAGMA data_version`): it changes when *another* connection has
committed since the connection last asked, never for the connection's own commits. `DataVersion` asks on a
connection of its own that never writes, so every commit of the application's pool, of a job thread or of
another process changes it. One question costs a few microseconds (a read of the WAL index, no page read).

Read the version *before* reading the data it stands for: a commit that lands in between then shows in the
data and in the next version read, so what was read is never kept under a version it does not belong to.

PostgreSQL has no such counter that is both cheap and tied to what a new snapshot sees, and an in-memory
SQLite database has no second connection: there `read()` returns None, meaning "unknown" (callers do not
cache).
"""

from __future__ import annotations

import sqlite3
import threading

from sqlalchemy import Engine


class DataVersion:
    """`read()`: the database's current data version, or None where it cannot be known (module docstring)."""

    def __init__(self, engine: Engine) -> None:
        self._lock = threading.Lock()
        self._conn: sqlite3.Connection | None = None
        url = engine.url
        if url.get_backend_name() == "sqlite" and url.database and url.database != ":memory:" and not url.query:
            # timeout=0: a busy database answers "unknown" at once instead of blocking the caller (the event
            # loop); autocommit, so no read transaction is held between questions.
            self._conn = sqlite3.connect(url.database, timeout=0, isolation_level=None, check_same_thread=False)

    def read(self) -> int | None:
        """The data version now (an int that differs from every earlier one after any other commit), or None."""
        with self._lock:
            if self._conn is None:
                return None
            try:
                row = self._conn.execute("PRAGMA data_version").fetchone()
            except sqlite3.Error:  # busy (a checkpoint restarting the WAL) or gone: unknown, not an error
                return None
            return int(row[0])

    def close(self) -> None:
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None
