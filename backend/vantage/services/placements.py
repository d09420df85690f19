"""Past placements: every camera location of every (ready) session, filtered, sorted and paged.

The column table is `placements_columns`, the filter and its statements `placements_query`, the CSV writer
`placements_csv`; this module reads a page with them (through SQLAlchemy, or SQLite's own cursor, or a bounded
read on the event loop) and names what the interfaces use.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable
from typing import Any

from sqlalchemy import Select
from sqlalchemy.engine import Connection
from sqlalchemy.orm import Session

from vantage.services.placements_columns import (
    COLUMNS,
    FIELDS,
    SORT_KEYS,
    PlacementColumn,
    PlacementRow,
    record_of,
    row_of,
)
from vantage.services.placements_csv import CSV_COLUMNS, CSV_DECIMALS, csv_number, placements_csv, spreadsheet_safe
from vantage.services.placements_query import (
    MAX_BOARD_CORNERS,
    NOT_READY,
    PlacementFilter,
    driver_statements,
    listed_count,
    shape_of,
    statements,
)
from vantage.store.driver_select import BoundedReads

__all__ = ["COLUMNS", "CSV_COLUMNS", "CSV_DECIMALS", "FIELDS", "MAX_BOARD_CORNERS", "MAX_LISTED_HIDDEN", "SORT_KEYS",
           "PlacementColumn", "PlacementFilter", "PlacementRow", "bounded_placements", "csv_number",
           "placements_csv", "query_placements", "spreadsheet_safe"]

#: How a page's statements are run: (which of `driver_statements`, the statement, its values) → its rows.
_Run = Callable[[int, Select[Any], dict[str, Any]], list[Any]]


def _read(run: _Run, shape: tuple[frozenset[str], str, bool, bool], params: dict[str, Any], offset: int,
          limit: int | None, make: Callable[[Any], Any]) -> tuple[int, list[Any]]:
    """(total matching, rows of this page, each result row made by `make`), the statements of `shape` run by
    `run`."""
    page, count, count_excluding = statements(*shape)
    rows = [make(values) for values in run(0, page, {**params, "offset": offset, "limit": limit})]
    # A page that ends before its limit is the end of the result: the total is known without counting.
    if (limit is None or len(rows) < limit) and (rows or offset == 0):
        return offset + len(rows), rows
    hidden = [h for h, in run(3, NOT_READY, {})]
    if hidden:
        return int(run(2, count_excluding, {**params, "hidden": hidden})[0][0]), rows
    return int(run(1, count, params)[0][0]), rows


def query_placements(
    db: Session | Connection, flt: PlacementFilter, sort: str = "date", descending: bool = True,
    offset: int = 0, limit: int | None = 50, *, records: bool = False,
) -> tuple[int, list[Any]]:
    """(total matching, rows of this page): `PlacementRow`s, or with `records` dicts of field → value (the
    JSON writer's rows, `FIELDS`). `limit=None` returns every row (for CSV export)."""
    params, shape = shape_of(flt, sort, descending, limit)
    # The statements select plain columns, so the ORM has nothing to add per row; on SQLite they run on the
    # driver's cursor (`DriverSelect`: the same rows without SQLAlchemy's per-execution work).
    conn = db.connection() if isinstance(db, Session) else db
    drivers = driver_statements(*shape, conn.dialect)

    def run(which: int, statement: Select[Any], values: dict[str, Any]) -> list[Any]:
        driver = drivers[which]
        return list(conn.execute(statement, values).all()) if driver is None else driver.all(conn, values)

    return _read(run, shape, params, offset, limit, record_of if records else row_of)


#: Sessions still importing that the bounded read leaves out of its count as a list of its own parameters
#: (`listed_count`); with more, the page is read the usual way.
MAX_LISTED_HIDDEN = 16


class _NotBounded(Exception):
    """A statement the bounded read cannot run (no driver form: the expanding list of hidden sessions)."""


def bounded_placements(reads: BoundedReads, flt: PlacementFilter, sort: str = "date", descending: bool = True,
                       offset: int = 0, limit: int = 50) -> tuple[int, list[Any]] | None:
    """`query_placements`' answer with `records` read by `reads` (SQLite's own connection, one snapshot, within
    its step budget; `BoundedReads`), or None where it cannot be had so: the caller then calls
    `query_placements`. A bad filter raises InvalidInputError as there."""
    params, shape = shape_of(flt, sort, descending, limit)
    drivers = driver_statements(*shape, reads.dialect)

    def read(conn: sqlite3.Connection) -> tuple[int, list[Any]] | None:
        def run(which: int, _statement: Select[Any], values: dict[str, Any]) -> list[Any]:
            driver = drivers[which]
            if driver is None and which == 2 and len(values["hidden"]) <= MAX_LISTED_HIDDEN:
                driver = listed_count(shape[0], len(values["hidden"]), reads.dialect)
                values = {**values, **{f"hidden_{i}": h for i, h in enumerate(values["hidden"])}}
            if driver is None:
                raise _NotBounded
            return driver.all(conn, values)

        try:
            return _read(run, shape, params, offset, limit, record_of)
        except _NotBounded:
            return None

    return reads.run(read)
