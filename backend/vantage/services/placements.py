"""Past placements: every camera location of every (ready) session, filtered, sorted and paged."""

from __future__ import annotations

import csv
import io
import math
import sqlite3
from collections import namedtuple
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from functools import lru_cache
from typing import Any

from sqlalchemy import Boolean, ColumnElement, FunctionElement, Integer, Select, bindparam, func, or_, select
from sqlalchemy.engine import Connection, Dialect
from sqlalchemy.ext.compiler import compiles
from sqlalchemy.orm import QueryableAttribute, Session
from sqlalchemy.sql.compiler import SQLCompiler

from vantage.core import targets
from vantage.errors import InvalidInputError, quoted
from vantage.store.driver_select import BoundedReads, DriverSelect
from vantage.store.models import BoardSpec, Camera, CameraLocation, SessionStatus
from vantage.store.models import Session as SessionRow

#: Largest board side a filter may name (session.json allows 200; beyond SQLite's integers is an error).
MAX_BOARD_CORNERS = 1000

@dataclass(frozen=True)
class PlacementFilter:
    """Filters; lengths in mm. `board` is 'COLSxROWS' (inner corners), optionally '@S' square mm."""

    camera: str | None = None
    board: str | None = None
    date_from: datetime | None = None
    date_to: datetime | None = None
    max_error_mm: float | None = None
    min_abs_delta_y_mm: float | None = None
    max_abs_delta_y_mm: float | None = None
    text: str | None = None
    session_id: int | None = None
    image_filter: str | None = None  # the location's recommended image filter contains this text
    max_handeye_error_mm: float | None = None
    board_type: str | None = None  # the calibration target type: chessboard, charuco, aprilgrid, circlegrid


def _parse_board(spec: str) -> tuple[int, int, float | None]:
    text = spec.lower().replace("×", "x").replace(" ", "")
    square: float | None = None
    if "@" in text:
        text, sq = text.split("@", 1)
        try:
            square = float(sq.removesuffix("mm"))
        except ValueError:
            raise InvalidInputError(f"board filter {spec!r}: square size after '@' must be a number of mm") from None
    try:
        cols, rows = (int(x) for x in text.split("x"))
    except ValueError:
        raise InvalidInputError(
            f"board filter {spec!r}: expected COLSxROWS inner corners, e.g. 11x8 or 11x8@15"
        ) from None
    if not (0 < cols <= MAX_BOARD_CORNERS and 0 < rows <= MAX_BOARD_CORNERS):
        raise InvalidInputError(f"board filter {spec!r}: at most {MAX_BOARD_CORNERS} inner corners a side")
    if square is not None and not (math.isfinite(square) and square > 0):
        raise InvalidInputError(f"board filter {spec!r}: the square size must be a positive number of mm")
    return cols, rows, square


#: A selectable expression: a mapped attribute or any SQL column expression.
_Expr = ColumnElement[Any] | QueryableAttribute[Any]


@dataclass(frozen=True)
class PlacementColumn:
    """One column of the placements: how it is selected, sorted, named and shown. The table below is the one
    place a column is declared; the query, the sort keys, the rows, the CSV, the API schema and the page's
    table are derived from it."""

    name: str  #: the row attribute, the API schema field and the CSV header
    sql: tuple[_Expr, ...]  #: what the page query selects for it (several: see `value`)
    type: type  #: the value's Python type
    description: str  #: the API schema field's description
    nullable: bool = False  #: may be NULL (the database column is nullable): sorts put those rows last
    sorts: tuple[tuple[str, _Expr], ...] = ()  #: (sort key, ORDER BY expression) pairs
    heading: str | None = None  #: the page table's heading; None: in the API and CSV only
    cell: str = "text"  #: how the page shows it: a branch of the `cell` macro in placements.html
    css: str | None = None  #: the page cell's class
    value: Callable[..., Any] | None = None  #: the value from several selected SQL values (default: the one)
    example: Any = None  #: for the API schema


def _board_name(cols: int, rows: int, square_mm: float) -> str:
    return f"{cols}x{rows}@{square_mm:g}mm"


_DELTA_Y = CameraLocation.delta_y_mean_mm
#: Every column of the placements, in the order of the API's fields, the CSV and the page's table.
COLUMNS: tuple[PlacementColumn, ...] = (
    PlacementColumn("session_id", (SessionRow.id,), int, "the session's id (the API's and the CLI's)",
                    heading="Session ID", cell="id", css="id"),
    PlacementColumn("session", (SessionRow.name,), str, "the session's name", sorts=(("session", SessionRow.name),),
                    heading="Session", cell="session_link"),
    PlacementColumn("created_at", (SessionRow.created_at,), datetime, "when the session was imported, UTC",
                    sorts=(("date", SessionRow.created_at),), heading="Date (UTC)", cell="datetime"),
    PlacementColumn("camera", (Camera.name,), str, "the camera's name", sorts=(("camera", Camera.name),),
                    heading="Camera"),
    PlacementColumn("board", (BoardSpec.cols, BoardSpec.rows, BoardSpec.square_mm), str,
                    "COLSxROWS inner corners @ square size", heading="Board", value=_board_name,
                    example="11x8@15mm"),
    PlacementColumn("location_id", (CameraLocation.id,), int, "the location's id"),
    PlacementColumn("location", (CameraLocation.label,), str, "the location's label",
                    sorts=(("location", CameraLocation.label),), heading="Location", cell="location"),
    PlacementColumn("is_reference", (CameraLocation.is_reference,), bool, "the session's reference location"),
    PlacementColumn("d_mm", (CameraLocation.d_mm,), float, "distance along the rail from the reference, mm",
                    sorts=(("d_mm", CameraLocation.d_mm),), heading="d (cm)", cell="cm"),
    PlacementColumn("delta_y_mean_mm", (_DELTA_Y,), float, "ΔY, mean over the location's views, mm", nullable=True,
                    sorts=(("delta_y_mean_mm", _DELTA_Y), ("abs_delta_y_mm", func.abs(_DELTA_Y))),
                    heading="ΔY mean (mm)", cell="num3"),
    PlacementColumn("delta_y_sum_mm", (CameraLocation.delta_y_sum_mm,), float, "ΔY, sum over the views, mm",
                    nullable=True),
    PlacementColumn("n_views", (CameraLocation.n_views,), int, "views of the calibration", nullable=True),
    PlacementColumn("overall_error_mm", (CameraLocation.overall_error_mm,), float,
                    "overall detection error against the tracker (mean ‖e‖), mm", nullable=True,
                    sorts=(("overall_error_mm", CameraLocation.overall_error_mm),),
                    heading="Overall error (mm)", cell="num3"),
    PlacementColumn("rms_px", (CameraLocation.rms_px,), float, "the calibration's RMS reprojection error, px",
                    nullable=True, sorts=(("rms_px", CameraLocation.rms_px),), heading="RMS (px)", cell="num3"),
    PlacementColumn("best_filter", (CameraLocation.best_filter,), str,
                    "the image filter the location's filter study recommends, e.g. 'median×8'", nullable=True,
                    heading="Image filter", cell="or_dash"),
    PlacementColumn("handeye_error_mm", (CameraLocation.handeye_overall_mm,), float,
                    "robot-based (hand-eye) overall error, mm", nullable=True,
                    sorts=(("handeye_error_mm", CameraLocation.handeye_overall_mm),),
                    heading="Hand-eye error (mm)", cell="num3", css="handeye-error"),
)
#: The sort keys, in the columns' order, with their ORDER BY expression and whether NULLs are possible.
_SORTS: dict[str, tuple[_Expr, bool]] = {
    key: (expr, c.nullable) for c in COLUMNS for key, expr in c.sorts}
SORT_KEYS: tuple[str, ...] = tuple(_SORTS)
#: Where each column's values sit in a result row of the page query: (column, first, past the last).
_LAYOUT: list[tuple[PlacementColumn, int, int]] = []
for _c in COLUMNS:
    _start = _LAYOUT[-1][2] if _LAYOUT else 0
    _LAYOUT.append((_c, _start, _start + len(_c.sql)))

#: One placement: a camera location of a ready session, with the fields of COLUMNS (read-only, by name). A
#: named tuple: a page of 50 is built in a quarter of the time frozen dataclasses took (≈ 0.1 against 0.3 ms).
PlacementRow = namedtuple("PlacementRow", [c.name for c in COLUMNS])  # type: ignore[misc]
PlacementRow.__module__ = __name__
#: The page query's result row as runs: (first, past the last, None) for columns taken as they are,
#: (first, past the last, value) for a column made from several selected values.
_RUNS: list[tuple[int, int, Callable[..., Any] | None]] = []
for _c, _a, _b in _LAYOUT:
    if _c.value is None and _RUNS and _RUNS[-1][2] is None and _RUNS[-1][1] == _a:
        _RUNS[-1] = (_RUNS[-1][0], _b, None)
    else:
        _RUNS.append((_a, _b, _c.value))


def _row(values: Any) -> Any:
    """The PlacementRow of one result row of the page query."""
    fields: list[Any] = []
    for a, b, value in _RUNS:
        if value is None:
            fields.extend(values[a:b])
        else:
            fields.append(value(*values[a:b]))
    return PlacementRow._make(fields)


#: Sessions hidden from the placements (an import still running): few at any time, by construction.
#: Each status an equality of its own, not an IN list: SQLite reads them as one IN (the same index probes), and
#: the statement has no expanding parameter, so it too runs on the driver's cursor (`DriverSelect`).
_NOT_READY = select(SessionRow.id).where(or_(*(SessionRow.status == s for s in SessionStatus
                                              if s != SessionStatus.READY)))
_LIKE_ESCAPE = "/"


def _like_pattern(needle: str) -> str:
    """'%needle%' lower-cased, with LIKE's wildcards in it matched literally (escaped with '/')."""
    text = needle.lower()
    for char in (_LIKE_ESCAPE, "%", "_"):
        text = text.replace(char, _LIKE_ESCAPE + char)
    return f"%{text}%"


class _FoldedLike(FunctionElement[bool]):
    """`lower(column) LIKE pattern ESCAPE '/'` for a lower-cased pattern.

    On SQLite this is written `column LIKE pattern`: SQLite's lower() and LIKE both fold ASCII letters only
    (LIKE is case-insensitive for them), so the two match the same rows, and lower() per row was most of a
    camera filter's cost. PostgreSQL's LIKE is case-sensitive and keeps lower().
    """

    type = Boolean()
    name = "folded_like"
    inherit_cache = True


@compiles(_FoldedLike)
def _folded_like(element: _FoldedLike, compiler: SQLCompiler, **kw: Any) -> str:
    column, pattern = (compiler.process(c, **kw) for c in element.clauses)
    return f"lower({column}) LIKE {pattern} ESCAPE '{_LIKE_ESCAPE}'"


@compiles(_FoldedLike, "sqlite")
def _folded_like_sqlite(element: _FoldedLike, compiler: SQLCompiler, **kw: Any) -> str:
    column, pattern = (compiler.process(c, **kw) for c in element.clauses)
    return f"{column} LIKE {pattern} ESCAPE '{_LIKE_ESCAPE}'"


def _contains(column: _Expr, param: str) -> ColumnElement[bool]:
    return _FoldedLike(column, bindparam(param))


def _parameters(flt: PlacementFilter) -> dict[str, Any]:
    """The filter's values as bound parameters; which keys are present decides the statement's shape."""
    p: dict[str, Any] = {}
    if flt.session_id is not None:
        p["session_id"] = flt.session_id
    if flt.camera:
        p["camera"] = _like_pattern(flt.camera)
    if flt.board:
        p["cols"], p["rows"], square = _parse_board(flt.board)
        if square is not None:  # |square_mm − square| < 1e-6 as a range, which the board index serves
            p["square_lo"], p["square_hi"] = square - 1e-6, square + 1e-6
    if flt.board_type:
        if flt.board_type not in targets.TARGET_KINDS:
            raise InvalidInputError(f"board_type filter {quoted(flt.board_type, 40)}: one of "
                                    f"{', '.join(targets.TARGET_KINDS)}")
        p["board_type"] = flt.board_type
    if flt.date_from is not None:
        p["date_from"] = flt.date_from
    if flt.date_to is not None:
        p["date_to"] = flt.date_to
    if flt.max_error_mm is not None:
        p["max_error_mm"] = flt.max_error_mm
    if flt.max_handeye_error_mm is not None:
        p["max_handeye_error_mm"] = flt.max_handeye_error_mm
    # |ΔY| bounds as ranges of ΔY itself (exact: negation is exact), so the ΔY index serves them.
    if flt.min_abs_delta_y_mm is not None:
        p["min_abs_delta_y_mm"], p["min_abs_delta_y_neg"] = flt.min_abs_delta_y_mm, -flt.min_abs_delta_y_mm
    if flt.max_abs_delta_y_mm is not None:
        p["max_abs_delta_y_mm"], p["max_abs_delta_y_neg"] = flt.max_abs_delta_y_mm, -flt.max_abs_delta_y_mm
    if flt.text:
        p["text"] = _like_pattern(flt.text)
    if flt.image_filter:
        p["image_filter"] = _like_pattern(flt.image_filter)
    return p


@dataclass(frozen=True)
class _Terms:
    """The WHERE terms of a filter shape, by the table they test (values are bound parameters)."""

    location: list[ColumnElement[bool]]
    session: list[ColumnElement[bool]]
    camera: list[ColumnElement[bool]]
    board: list[ColumnElement[bool]]  # on board_spec (the page: its plan walks sessions newest first)
    board_copy: list[ColumnElement[bool]]  # the same on the location's copy of its board (the count)
    text: bool  # matched in session name, notes or location label


def _terms(keys: frozenset[str]) -> _Terms:
    t = _Terms([], [], [], [], [], "text" in keys)
    dy = CameraLocation.delta_y_mean_mm
    term: Callable[[], ColumnElement[bool]]
    for key, kind, term in (
        ("session_id", t.session, lambda: SessionRow.id == bindparam("session_id")),
        ("camera", t.camera, lambda: _contains(Camera.name, "camera")),
        ("cols", t.board, lambda: BoardSpec.cols == bindparam("cols")),
        ("rows", t.board, lambda: BoardSpec.rows == bindparam("rows")),
        ("square_lo", t.board, lambda: BoardSpec.square_mm > bindparam("square_lo")),
        ("square_hi", t.board, lambda: BoardSpec.square_mm < bindparam("square_hi")),
        ("cols", t.board_copy, lambda: CameraLocation.board_cols == bindparam("cols")),
        ("rows", t.board_copy, lambda: CameraLocation.board_rows == bindparam("rows")),
        ("square_lo", t.board_copy, lambda: CameraLocation.board_square_mm > bindparam("square_lo")),
        ("square_hi", t.board_copy, lambda: CameraLocation.board_square_mm < bindparam("square_hi")),
        ("board_type", t.session, lambda: SessionRow.board_spec_id.in_(
            select(BoardSpec.id).where(BoardSpec.target_type == bindparam("board_type")))),
        ("date_from", t.session, lambda: SessionRow.created_at >= bindparam("date_from")),
        ("date_to", t.session, lambda: SessionRow.created_at <= bindparam("date_to")),
        ("max_error_mm", t.location, lambda: CameraLocation.overall_error_mm <= bindparam("max_error_mm")),
        ("max_handeye_error_mm", t.location,
         lambda: CameraLocation.handeye_overall_mm <= bindparam("max_handeye_error_mm")),
        ("min_abs_delta_y_mm", t.location,
         lambda: or_(dy >= bindparam("min_abs_delta_y_mm"), dy <= bindparam("min_abs_delta_y_neg"))),
        ("max_abs_delta_y_mm", t.location, lambda: dy >= bindparam("max_abs_delta_y_neg")),
        ("max_abs_delta_y_mm", t.location, lambda: dy <= bindparam("max_abs_delta_y_mm")),
        ("image_filter", t.location, lambda: _contains(CameraLocation.best_filter, "image_filter")),
    ):
        if key in keys:
            kind.append(term())
    return t


def _text_term() -> ColumnElement[bool]:
    return or_(_contains(SessionRow.name, "text"), _contains(SessionRow.notes, "text"),
               _contains(CameraLocation.label, "text"))


def _page_statement(t: _Terms, sort: str, descending: bool, paged: bool) -> Select[*tuple[Any, ...]]:
    # Plain columns, not entities: a page of rows then costs no ORM identity-map work.
    column, nullable = _SORTS[sort]
    order = column.desc() if descending else column.asc()
    if nullable:  # NULLS LAST on a NOT NULL column would keep PostgreSQL from its index order
        order = order.nulls_last()
    q = (
        select(*(e for c in COLUMNS for e in c.sql))
        .select_from(CameraLocation)
        .join(SessionRow, CameraLocation.session_id == SessionRow.id)
        .join(Camera, SessionRow.camera_id == Camera.id)
        .join(BoardSpec, SessionRow.board_spec_id == BoardSpec.id)
        .where(SessionRow.status == SessionStatus.READY, *t.location, *t.session, *t.camera, *t.board)
        .order_by(order, CameraLocation.id)
        .offset(bindparam("offset", type_=Integer))
    )
    if t.text:
        q = q.where(_text_term())
    return q.limit(bindparam("limit", type_=Integer)) if paged else q


def _count_statement(t: _Terms, excluding: bool) -> Select[int]:
    """count(*) of the matching placements, reading index entries only (no row of a joined table is built).

    `status = 'ready'` is not a term: SQLite has no statistics and takes that equality, which nearly every
    row matches, for the selective one, and walks every session. Instead the caller looks up the sessions
    still importing (usually none) and, with `excluding`, passes their ids as `:hidden`, a per-row check that
    no planner drives from. Board terms test the location's copy of its board (with an error range: one
    range of `ix_camera_location_board_cols_board_rows_overall_error_mm`); camera terms an IN list of
    camera ids (a camera name is scanned once per camera, not once per location).
    """
    q = select(func.count()).select_from(CameraLocation)
    if t.session or t.camera or t.text:
        q = q.join(SessionRow, CameraLocation.session_id == SessionRow.id)
    q = q.where(*t.location, *t.board_copy, *t.session)
    if t.camera:
        q = q.where(SessionRow.camera_id.in_(select(Camera.id).where(*t.camera)))
    if t.text:
        q = q.where(_text_term())
    if excluding:
        q = q.where(CameraLocation.session_id.not_in(bindparam("hidden", expanding=True)))
    return q


@lru_cache(maxsize=256)
def _statements(keys: frozenset[str], sort: str, descending: bool,
                paged: bool) -> tuple[Select[*tuple[Any, ...]], Select[int], Select[int]]:
    """(page, count, count excluding `:hidden` sessions) of one filter shape, built once: a request only
    binds its values, and SQLAlchemy finds the compiled form by the statement's memoised cache key."""
    t = _terms(keys)
    return _page_statement(t, sort, descending, paged), _count_statement(t, False), _count_statement(t, True)


@lru_cache(maxsize=256)
def _driver_statements(keys: frozenset[str], sort: str, descending: bool, paged: bool,
                       dialect: Dialect) -> tuple[DriverSelect | None, ...]:
    """`_statements` and `_NOT_READY` compiled for the driver's own cursor (`DriverSelect`; None where that
    does not apply, e.g. PostgreSQL or the expanding `:hidden` list): (page, count, count excluding, hidden)."""
    return (*(DriverSelect.of(q, dialect) for q in _statements(keys, sort, descending, paged)),
            DriverSelect.of(_NOT_READY, dialect))


#: How a page's statements are run: (which of `_driver_statements`, the statement, its values) → its rows.
_Run = Callable[[int, Select[Any], dict[str, Any]], list[Any]]


def _shape(flt: PlacementFilter, sort: str, descending: bool,
           limit: int | None) -> tuple[dict[str, Any], tuple[frozenset[str], str, bool, bool]]:
    """The filter's bound values and its statement shape; InvalidInputError for a bad sort, dates or value."""
    if sort not in _SORTS:
        raise InvalidInputError(f"sort must be one of {', '.join(SORT_KEYS)}, got {sort!r}")
    if flt.date_from and flt.date_to and flt.date_from > flt.date_to:
        raise InvalidInputError("date_from is after date_to")
    params = _parameters(flt)
    return params, (frozenset(params), sort, descending, limit is not None)


def _read(run: _Run, shape: tuple[frozenset[str], str, bool, bool], params: dict[str, Any], offset: int,
          limit: int | None) -> tuple[int, list[Any]]:
    """(total matching, rows of this page), the statements of `shape` run by `run`."""
    page, count, count_excluding = _statements(*shape)
    rows = [_row(values) for values in run(0, page, {**params, "offset": offset, "limit": limit})]
    # A page that ends before its limit is the end of the result: the total is known without counting.
    if (limit is None or len(rows) < limit) and (rows or offset == 0):
        return offset + len(rows), rows
    hidden = [h for h, in run(3, _NOT_READY, {})]
    if hidden:
        return int(run(2, count_excluding, {**params, "hidden": hidden})[0][0]), rows
    return int(run(1, count, params)[0][0]), rows


def query_placements(
    db: Session | Connection, flt: PlacementFilter, sort: str = "date", descending: bool = True,
    offset: int = 0, limit: int | None = 50,
) -> tuple[int, list[Any]]:
    """(total matching, rows of this page). `limit=None` returns every row (for CSV export)."""
    params, shape = _shape(flt, sort, descending, limit)
    # The statements select plain columns, so the ORM has nothing to add per row; on SQLite they run on the
    # driver's cursor (`DriverSelect`: the same rows without SQLAlchemy's per-execution work).
    conn = db.connection() if isinstance(db, Session) else db
    drivers = _driver_statements(*shape, conn.dialect)

    def run(which: int, statement: Select[Any], values: dict[str, Any]) -> list[Any]:
        driver = drivers[which]
        return list(conn.execute(statement, values).all()) if driver is None else driver.all(conn, values)

    return _read(run, shape, params, offset, limit)


#: Sessions still importing that the bounded read leaves out of its count as a list of its own parameters
#: (`_listed_count`); with more, the page is read the usual way.
MAX_LISTED_HIDDEN = 16


@lru_cache(maxsize=64)
def _listed_count(keys: frozenset[str], n: int, dialect: Dialect) -> DriverSelect | None:
    """The count excluding `:hidden` with the ids as n parameters `:hidden_0` … (no expanding list), compiled
    for the driver's cursor: what `_count_statement(…, excluding=True)` counts."""
    q = _count_statement(_terms(keys), False)
    return DriverSelect.of(q.where(CameraLocation.session_id.not_in([bindparam(f"hidden_{i}") for i in range(n)])),
                           dialect)


class _NotBounded(Exception):
    """A statement the bounded read cannot run (no driver form: the expanding list of hidden sessions)."""


def bounded_placements(reads: BoundedReads, flt: PlacementFilter, sort: str = "date", descending: bool = True,
                       offset: int = 0, limit: int = 50) -> tuple[int, list[Any]] | None:
    """`query_placements`' answer read by `reads` (SQLite's own connection, one snapshot, within its step
    budget; `BoundedReads`), or None where it cannot be had so: the caller then calls `query_placements`.
    A bad filter raises InvalidInputError as there."""
    params, shape = _shape(flt, sort, descending, limit)
    drivers = _driver_statements(*shape, reads.dialect)

    def read(conn: sqlite3.Connection) -> tuple[int, list[Any]] | None:
        def run(which: int, _statement: Select[Any], values: dict[str, Any]) -> list[Any]:
            driver = drivers[which]
            if driver is None and which == 2 and len(values["hidden"]) <= MAX_LISTED_HIDDEN:
                driver = _listed_count(shape[0], len(values["hidden"]), reads.dialect)
                values = {**values, **{f"hidden_{i}": h for i, h in enumerate(values["hidden"])}}
            if driver is None:
                raise _NotBounded
            return driver.all(conn, values)

        try:
            return _read(run, shape, params, offset, limit)
        except _NotBounded:
            return None

    return reads.run(read)


CSV_COLUMNS = [c.name for c in COLUMNS]

#: Decimals a CSV number keeps, by the unit its column name ends in: a length to 0.001 mm (1 µm, finer than
#: any tracker Vantage reads), pixels to 0.0001 px, angles to 0.0001 deg. docs/interfaces.md states the rule.
CSV_DECIMALS = {"mm": 3, "px": 4, "deg": 4}


def csv_number(name: str, value: float) -> str:
    """`value` of column `name` (unit in its suffix: `_mm`, `_px`, `_deg`) written to its resolution
    (`CSV_DECIMALS`), fixed-point, without a negative zero; KeyError for a column of no known unit."""
    digits = CSV_DECIMALS[name.rsplit("_", 1)[-1]]
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def _csv_cell(name: str, value: object) -> object:
    # Numbers are formatted here and never pass spreadsheet_safe: "-1.250" is a number, not a formula.
    if isinstance(value, float):
        return csv_number(name, value)
    return value.isoformat() if isinstance(value, datetime) else spreadsheet_safe(value)


#: First characters that make a spreadsheet read a cell as a formula (or, for tab and CR, that a spreadsheet
#: strips before looking for one): `=HYPERLINK(…)`, `+cmd|…`, `-2+3`, `@SUM(…)`.
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def spreadsheet_safe(value: object) -> object:
    """A text cell that a spreadsheet would run as a formula, prefixed with `'` (OWASP's advice: shown as
    text, the `'` hidden by Excel, LibreOffice and Google Sheets); numbers, times and other text as they are."""
    if isinstance(value, str) and value.startswith(FORMULA_STARTS):
        return "'" + value
    return value


def placements_csv(rows: list[Any]) -> str:
    """`rows` (PlacementRow) as CSV with a header of COLUMNS' names; numbers to their unit's resolution
    (`csv_number`: mm to 0.001, px to 0.0001, deg to 0.0001); times in ISO 8601; text cells that
    start like a formula prefixed with `'` (`spreadsheet_safe`). Lines end in CRLF (RFC 4180), so a cell
    holding a CR or LF is quoted (with "\\n" alone Python's csv leaves a bare CR unquoted: a row split)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\r\n")
    writer.writerow(CSV_COLUMNS)
    for row in rows:
        writer.writerow(_csv_cell(name, getattr(row, name)) for name in CSV_COLUMNS)
    return out.getvalue()
