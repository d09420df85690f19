"""The placements query: a filter (`PlacementFilter`) as bound values and a statement shape, and each shape's
page and count statements, built once (and compiled once for SQLite's own cursor). Lengths in mm."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from functools import lru_cache
from typing import Any

from sqlalchemy import Boolean, ColumnElement, FunctionElement, Integer, Select, bindparam, func, or_, select
from sqlalchemy.engine import Dialect
from sqlalchemy.ext.compiler import compiles
from sqlalchemy.sql.compiler import SQLCompiler

from vantage.core import targets
from vantage.errors import InvalidInputError, quoted
from vantage.services.placements_columns import COLUMNS, SORT_KEYS, SORTS, Expr
from vantage.store.driver_select import DriverSelect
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


#: Sessions hidden from the placements (an import still running): few at any time, by construction.
#: Each status an equality of its own, not an IN list: SQLite reads them as one IN (the same index probes), and
#: the statement has no expanding parameter, so it too runs on the driver's cursor (`DriverSelect`).
NOT_READY = select(SessionRow.id).where(or_(*(SessionRow.status == s for s in SessionStatus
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


def _contains(column: Expr, param: str) -> ColumnElement[bool]:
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


def terms(keys: frozenset[str]) -> _Terms:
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
    column, nullable = SORTS[sort]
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


def count_statement(t: _Terms, excluding: bool) -> Select[int]:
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
def statements(keys: frozenset[str], sort: str, descending: bool,
                paged: bool) -> tuple[Select[*tuple[Any, ...]], Select[int], Select[int]]:
    """(page, count, count excluding `:hidden` sessions) of one filter shape, built once: a request only
    binds its values, and SQLAlchemy finds the compiled form by the statement's memoised cache key."""
    t = terms(keys)
    return _page_statement(t, sort, descending, paged), count_statement(t, False), count_statement(t, True)


@lru_cache(maxsize=256)
def driver_statements(keys: frozenset[str], sort: str, descending: bool, paged: bool,
                       dialect: Dialect) -> tuple[DriverSelect | None, ...]:
    """`statements` and `NOT_READY` compiled for the driver's own cursor (`DriverSelect`; None where that
    does not apply, e.g. PostgreSQL or the expanding `:hidden` list): (page, count, count excluding, hidden)."""
    return (*(DriverSelect.of(q, dialect) for q in statements(keys, sort, descending, paged)),
            DriverSelect.of(NOT_READY, dialect))




def shape_of(flt: PlacementFilter, sort: str, descending: bool,
           limit: int | None) -> tuple[dict[str, Any], tuple[frozenset[str], str, bool, bool]]:
    """The filter's bound values and its statement shape; InvalidInputError for a bad sort, dates or value."""
    if sort not in SORTS:
        raise InvalidInputError(f"sort must be one of {', '.join(SORT_KEYS)}, got {sort!r}")
    if flt.date_from and flt.date_to and flt.date_from > flt.date_to:
        raise InvalidInputError("date_from is after date_to")
    params = _parameters(flt)
    return params, (frozenset(params), sort, descending, limit is not None)


@lru_cache(maxsize=64)
def listed_count(keys: frozenset[str], n: int, dialect: Dialect) -> DriverSelect | None:
    """The count excluding `:hidden` with the ids as n parameters `:hidden_0` … (no expanding list), compiled
    for the driver's cursor: what `count_statement(…, excluding=True)` counts."""
    q = count_statement(terms(keys), False)
    return DriverSelect.of(q.where(CameraLocation.session_id.not_in([bindparam(f"hidden_{i}") for i in range(n)])),
                           dialect)

