"""A Core SELECT compiled once and run on the driver's own cursor: the same SQL, values and rows as
`Connection.execute`, without SQLAlchemy's per-execution work (its execution context, cursor result and
row objects: ≈ 0.2 ms of a 50-row page on SQLite, more than SQLite's own 0.3 ms).

Only for statements whose compiled form is positional and fixed (SQLite's `?` parameters, no expanding
`IN` lists, no literal rendering per call): `DriverSelect.of` answers None for any other, and the caller
runs the statement through SQLAlchemy as usual. The bound values go through each parameter's type's bind
processor and the selected values through each column's result processor (a stored `UTCDateTime` comes
back an aware UTC datetime, a Boolean a bool), so a row equals the one SQLAlchemy would return, and a driver
error is raised as SQLAlchemy's (`sqlalchemy.exc.OperationalError` for a locked database).

`BoundedReads` runs such statements on a SQLite connection of its own within a budget of SQLite's virtual-machine
steps, so that a caller on an event loop can answer a short read there, without a hop to a worker thread (which
cost a never-asked placements page more than its SQL did), and hand anything longer to the thread pool.
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any, TypeVar

from sqlalchemy import Connection, Dialect, Engine, Select
from sqlalchemy.exc import DBAPIError
from sqlalchemy.types import TypeEngine

from vantage.store.model_base import UTCDateTime

T = TypeVar("T")


def _utc_datetime_reader(general: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """`general` (SQLAlchemy's result processor of a `UTCDateTime` on SQLite: `datetime.fromisoformat` of the
    stored text, then UTC given to a naive value) in one parse for the text SQLAlchemy writes
    ('YYYY-MM-DD HH:MM:SS.ffffff', UTC wall-clock digits): read with a '+00:00' offset it is that same aware
    datetime (tzinfo `datetime.UTC`), without the `replace` that was most of a row's conversion. Any other
    value (another form of text, NULL, a non-text value) gets `general`."""
    parse = datetime.fromisoformat

    def read(value: Any) -> Any:
        if type(value) is str and len(value) == 26 and value[10] == " " and value[19] == ".":
            try:
                return parse(value + "+00:00")
            except ValueError:
                pass
        return general(value)

    return read


def _result_processor(column_type: TypeEngine[Any], dialect: Dialect) -> Callable[[Any], Any] | None:
    """The result processor SQLAlchemy gives values of `column_type` on `dialect` (or one equal to it)."""
    proc = column_type.dialect_impl(dialect).result_processor(dialect, None)
    return _utc_datetime_reader(proc) if proc is not None and isinstance(column_type, UTCDateTime) else proc


@dataclass(frozen=True)
class DriverSelect:
    """One compiled SELECT: its SQL text, parameter order with bind processors, and result processors."""

    sql: str
    compiled: Any  # the SQLCompiler: `construct_params` fills the statement's own bound values
    names: tuple[str, ...]  # the positional parameters' names, in order
    binds: tuple[Callable[[Any], Any] | None, ...]  # each one's bind processor
    results: tuple[tuple[int, Callable[[Any], Any]], ...]  # (column index, result processor) where there is one

    @staticmethod
    def of(statement: Select[Any], dialect: Dialect) -> DriverSelect | None:
        """`statement` compiled for `dialect`, or None where the driver path does not apply (module docstring)."""
        if dialect.name != "sqlite" or dialect.paramstyle != "qmark":
            return None
        compiled: Any = statement.compile(dialect=dialect)
        names = tuple(compiled.positiontup or ())
        if any(compiled.binds[n].expanding for n in names) or compiled.literal_execute_params:
            return None
        binds = tuple(compiled.binds[n].type.dialect_impl(dialect).bind_processor(dialect) for n in names)
        results = tuple((i, proc) for i, column in enumerate(statement.selected_columns)
                        if (proc := _result_processor(column.type, dialect)) is not None)
        return DriverSelect(compiled.string, compiled, names, binds, results)

    def parameters(self, params: Mapping[str, Any]) -> list[Any]:
        """The driver's positional values for `params` (the statement's own bound values filled in)."""
        values = self.compiled.construct_params(params)
        return [value if proc is None else proc(value)
                for value, proc in zip((values[n] for n in self.names), self.binds, strict=True)]

    def all(self, conn: Connection | sqlite3.Connection, params: Mapping[str, Any]) -> list[Sequence[Any]]:
        """Every row of the statement at `params`, read on `conn`'s driver connection (in its transaction), or
        on a `sqlite3.Connection` itself (`BoundedReads`; its errors are then raised as sqlite3's)."""
        values = self.parameters(params)
        if isinstance(conn, sqlite3.Connection):
            return self._converted(conn.execute(self.sql, values).fetchall())
        dbapi_error = conn.dialect.loaded_dbapi.Error
        cursor = conn.connection.dbapi_connection.cursor()  # type: ignore[union-attr]
        try:
            rows: list[Any] = cursor.execute(self.sql, values).fetchall()
        except dbapi_error as e:  # as SQLAlchemy raises it (a locked database: OperationalError, the API's 503)
            raise DBAPIError.instance(self.sql, values, e, dbapi_error, dialect=conn.dialect) from e
        finally:
            cursor.close()
        return self._converted(rows)

    def _converted(self, rows: list[Any]) -> list[Sequence[Any]]:
        """`rows` with each column's result processor applied."""
        if not self.results:
            return rows
        out: list[Sequence[Any]] = []
        for row in rows:
            values = list(row)
            for i, proc in self.results:
                values[i] = proc(values[i])
            out.append(values)
        return out


#: SQLite virtual-machine steps a bounded read may take (page, count and check together): the benchmark's
#: board-and-error page takes ≈ 17 000 (≈ 0.5 ms), a count over 60 000 locations ≈ 60 000.
MAX_STEPS = 50_000
#: Steps between two looks at the budget (SQLite calls the progress handler every this many, or every step of
#: a smaller budget).
STEP_CHECK = 1_000


class BoundedReads:
    """Reads on a SQLite connection of its own (never writing; busy → no answer, not a wait), each within a
    budget of `max_steps` virtual-machine steps, in one read transaction (one snapshot of the data).

    `run(read)` answers `read(connection)`, or None where no answer could be had cheaply: not a SQLite file
    database, the connection in use (another thread), the budget spent, the database busy, or any SQLite
    error — the caller then reads the usual way (which raises the error properly, if it persists). `read` may
    itself answer None (it needs what the bounded path does not do). Meant for the event loop: a read costs
    its SQL and no thread hop, and the loop is held for at most the budget's steps.
    """

    def __init__(self, engine: Engine, max_steps: int = MAX_STEPS) -> None:
        self._lock = threading.Lock()
        self._conn: sqlite3.Connection | None = None
        self._ticks_left = 0
        self._every = max(1, min(STEP_CHECK, max_steps))
        self._max_ticks = max_steps // self._every
        self.dialect = engine.dialect
        url = engine.url
        if url.get_backend_name() == "sqlite" and url.database and url.database != ":memory:" and not url.query:
            # timeout=0: a busy database answers None at once; autocommit, so BEGIN … ROLLBACK is the transaction.
            self._conn = sqlite3.connect(url.database, timeout=0, isolation_level=None, check_same_thread=False)
            self._conn.execute("PRAGMA query_only=1")
            self._conn.set_progress_handler(self._tick, self._every)

    def _tick(self) -> int:
        self._ticks_left -= 1
        return 1 if self._ticks_left < 0 else 0  # non-zero: SQLite interrupts the statement

    def run(self, read: Callable[[sqlite3.Connection], T | None]) -> T | None:
        """`read(connection)` within the budget, or None (see the class docstring)."""
        conn = self._conn
        if conn is None or not self._lock.acquire(blocking=False):
            return None
        try:
            self._ticks_left = self._max_ticks
            conn.execute("BEGIN")
            try:
                return read(conn)
            finally:
                self._end(conn)
        except sqlite3.Error:  # interrupted (over budget), busy, or the database gone: no answer here
            return None
        finally:
            self._lock.release()

    def _end(self, conn: sqlite3.Connection) -> None:
        """End the read transaction; a connection that cannot is closed, never left holding an old snapshot."""
        self._ticks_left = self._max_ticks  # the budget spent must not interrupt the ROLLBACK itself
        try:
            conn.execute("ROLLBACK")
        finally:
            if conn.in_transaction:
                conn.close()
                self._conn = None

    def close(self) -> None:
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None
