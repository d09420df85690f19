"""A Core SELECT compiled once and run on the driver's own cursor: the same SQL, values and rows as
`Connection.execute`, without SQLAlchemy's per-execution work (its execution context, cursor result and
row objects: ≈ 0.2 ms of a 50-row page on SQLite, more than SQLite's own 0.3 ms).

Only for statements whose compiled form is positional and fixed (SQLite's `?` parameters, no expanding
`IN` lists, no literal rendering per call): `DriverSelect.of` answers None for any other, and the caller
runs the statement through SQLAlchemy as usual. The bound values go through each parameter's type's bind
processor and the selected values through each column's result processor (a stored `UTCDateTime` comes
back an aware UTC datetime, a Boolean a bool), so a row equals the one SQLAlchemy would return, and a driver
error is raised as SQLAlchemy's (`sqlalchemy.exc.OperationalError` for a locked database).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Connection, Dialect, Select
from sqlalchemy.exc import DBAPIError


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
                        if (proc := column.type.dialect_impl(dialect).result_processor(dialect, None)) is not None)
        return DriverSelect(compiled.string, compiled, names, binds, results)

    def parameters(self, params: Mapping[str, Any]) -> list[Any]:
        """The driver's positional values for `params` (the statement's own bound values filled in)."""
        values = self.compiled.construct_params(params)
        return [value if proc is None else proc(value)
                for value, proc in zip((values[n] for n in self.names), self.binds, strict=True)]

    def all(self, conn: Connection, params: Mapping[str, Any]) -> list[Sequence[Any]]:
        """Every row of the statement at `params`, read on `conn`'s driver connection (in its transaction)."""
        values = self.parameters(params)
        dbapi_error = conn.dialect.loaded_dbapi.Error
        cursor = conn.connection.dbapi_connection.cursor()  # type: ignore[union-attr]
        try:
            rows: list[Any] = cursor.execute(self.sql, values).fetchall()
        except dbapi_error as e:  # as SQLAlchemy raises it (a locked database: OperationalError, the API's 503)
            raise DBAPIError.instance(self.sql, values, e, dbapi_error, dialect=conn.dialect) from e
        finally:
            cursor.close()
        if not self.results:
            return rows
        out: list[Sequence[Any]] = []
        for row in rows:
            values = list(row)
            for i, proc in self.results:
                values[i] = proc(values[i])
            out.append(values)
        return out
