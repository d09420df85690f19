"""Past placements: every camera location of every (ready) session, filtered, sorted and paged."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import asdict, dataclass
from datetime import datetime
from functools import lru_cache
from typing import Any, Literal

from sqlalchemy import Boolean, ColumnElement, FunctionElement, Integer, Select, bindparam, func, or_, select
from sqlalchemy.ext.compiler import compiles
from sqlalchemy.orm import InstrumentedAttribute, Session
from sqlalchemy.sql.compiler import SQLCompiler

from vantage.errors import InvalidInputError
from vantage.store.models import BoardSpec, Camera, CameraLocation, SessionStatus
from vantage.store.models import Session as SessionRow

#: Largest board side a filter may name (session.json allows 200; beyond SQLite's integers is an error).
MAX_BOARD_CORNERS = 1000

SortKey = Literal["date", "session", "camera", "location", "d_mm", "dy_mean_mm", "abs_dy_mm", "error_mm", "rms_px",
                  "handeye_error_mm"]
SORT_KEYS: tuple[str, ...] = SortKey.__args__  # type: ignore[attr-defined]


@dataclass(frozen=True)
class PlacementFilter:
    """Filters; lengths in mm. `board` is 'COLSxROWS' (inner corners), optionally '@S' square mm."""

    camera: str | None = None
    board: str | None = None
    date_from: datetime | None = None
    date_to: datetime | None = None
    max_error_mm: float | None = None
    min_abs_dy_mm: float | None = None
    max_abs_dy_mm: float | None = None
    text: str | None = None
    session_id: int | None = None
    image_filter: str | None = None  # the location's recommended image filter contains this text
    max_handeye_error_mm: float | None = None


@dataclass(frozen=True)
class PlacementRow:
    session_id: int
    session: str
    created_at: datetime
    camera: str
    board: str
    location_id: int
    location: str
    is_reference: bool
    d_mm: float
    dy_mean_mm: float | None
    dy_sum_mm: float | None
    n_views: int | None
    error_mm: float | None
    rms_px: float | None
    best_filter: str | None = None
    handeye_error_mm: float | None = None  # robot-based (hand-eye) overall error, mm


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


_COLUMNS = (
    SessionRow.id.label("session_id"), SessionRow.name.label("session"), SessionRow.created_at,
    Camera.name.label("camera"), BoardSpec.cols, BoardSpec.rows, BoardSpec.square_mm,
    CameraLocation.id.label("location_id"), CameraLocation.label.label("location"), CameraLocation.is_reference,
    CameraLocation.d_mm, CameraLocation.delta_y_mean_mm.label("dy_mean_mm"),
    CameraLocation.delta_y_sum_mm.label("dy_sum_mm"), CameraLocation.n_views,
    CameraLocation.overall_error_mm.label("error_mm"), CameraLocation.rms_px, CameraLocation.best_filter,
    CameraLocation.handeye_overall_mm.label("handeye_error_mm"),
)
#: Sessions hidden from the placements (an import still running): few at any time, by construction.
_NOT_READY = select(SessionRow.id).where(SessionRow.status.in_([s for s in SessionStatus if s != SessionStatus.READY]))
_SORT_COLUMNS = {
    "date": SessionRow.created_at,
    "session": SessionRow.name,
    "camera": Camera.name,
    "location": CameraLocation.label,
    "d_mm": CameraLocation.d_mm,
    "dy_mean_mm": CameraLocation.delta_y_mean_mm,
    "abs_dy_mm": func.abs(CameraLocation.delta_y_mean_mm),
    "error_mm": CameraLocation.overall_error_mm,
    "rms_px": CameraLocation.rms_px,
    "handeye_error_mm": CameraLocation.handeye_overall_mm,
}
_NULLABLE_SORTS = frozenset({"dy_mean_mm", "abs_dy_mm", "error_mm", "rms_px", "handeye_error_mm"})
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


def _contains(column: ColumnElement[str] | InstrumentedAttribute[str], param: str) -> ColumnElement[bool]:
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
    if flt.date_from is not None:
        p["date_from"] = flt.date_from
    if flt.date_to is not None:
        p["date_to"] = flt.date_to
    if flt.max_error_mm is not None:
        p["max_error_mm"] = flt.max_error_mm
    if flt.max_handeye_error_mm is not None:
        p["max_handeye_error_mm"] = flt.max_handeye_error_mm
    # |ΔY| bounds as ranges of ΔY itself (exact: negation is exact), so the ΔY index serves them.
    if flt.min_abs_dy_mm is not None:
        p["min_abs_dy_mm"], p["min_abs_dy_neg"] = flt.min_abs_dy_mm, -flt.min_abs_dy_mm
    if flt.max_abs_dy_mm is not None:
        p["max_abs_dy_mm"], p["max_abs_dy_neg"] = flt.max_abs_dy_mm, -flt.max_abs_dy_mm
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
    board: list[ColumnElement[bool]]
    text: bool  # matched in session name, notes or location label


def _terms(keys: frozenset[str]) -> _Terms:
    t = _Terms([], [], [], [], "text" in keys)
    dy = CameraLocation.delta_y_mean_mm
    for key, kind, term in (
        ("session_id", t.session, lambda: SessionRow.id == bindparam("session_id")),
        ("camera", t.camera, lambda: _contains(Camera.name, "camera")),
        ("cols", t.board, lambda: BoardSpec.cols == bindparam("cols")),
        ("rows", t.board, lambda: BoardSpec.rows == bindparam("rows")),
        ("square_lo", t.board, lambda: BoardSpec.square_mm > bindparam("square_lo")),
        ("square_hi", t.board, lambda: BoardSpec.square_mm < bindparam("square_hi")),
        ("date_from", t.session, lambda: SessionRow.created_at >= bindparam("date_from")),
        ("date_to", t.session, lambda: SessionRow.created_at <= bindparam("date_to")),
        ("max_error_mm", t.location, lambda: CameraLocation.overall_error_mm <= bindparam("max_error_mm")),
        ("max_handeye_error_mm", t.location,
         lambda: CameraLocation.handeye_overall_mm <= bindparam("max_handeye_error_mm")),
        ("min_abs_dy_mm", t.location,
         lambda: or_(dy >= bindparam("min_abs_dy_mm"), dy <= bindparam("min_abs_dy_neg"))),
        ("max_abs_dy_mm", t.location, lambda: dy >= bindparam("max_abs_dy_neg")),
        ("max_abs_dy_mm", t.location, lambda: dy <= bindparam("max_abs_dy_mm")),
        ("image_filter", t.location, lambda: _contains(CameraLocation.best_filter, "image_filter")),  # type: ignore[arg-type]
    ):
        if key in keys:
            kind.append(term())
    return t


def _text_term() -> ColumnElement[bool]:
    return or_(_contains(SessionRow.name, "text"), _contains(SessionRow.notes, "text"),
               _contains(CameraLocation.label, "text"))


def _page_statement(t: _Terms, sort: str, descending: bool, paged: bool) -> Select:
    # Plain columns, not entities: a page of rows then costs no ORM identity-map work.
    column = _SORT_COLUMNS[sort]
    order = column.desc() if descending else column.asc()
    if sort in _NULLABLE_SORTS:  # NULLS LAST on a NOT NULL column would keep PostgreSQL from its index order
        order = order.nulls_last()
    q = (
        select(*_COLUMNS)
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


def _count_statement(t: _Terms, excluding: bool) -> Select:
    """count(*) of the matching placements, reading index entries only (no row of a joined table is built).

    `status = 'ready'` is not a term: SQLite has no statistics and takes that equality, which nearly every
    row matches, for the selective one, and walks every session. Instead the caller looks up the sessions
    still importing (usually none) and, with `excluding`, passes their ids as `:hidden`, a per-row check that
    no planner drives from. Board terms are a join (the board index leads); camera terms an IN list of
    camera ids (a camera name is scanned once per camera, not once per location).
    """
    q = select(func.count()).select_from(CameraLocation)
    if t.session or t.camera or t.board or t.text:
        q = q.join(SessionRow, CameraLocation.session_id == SessionRow.id)
    if t.board:
        q = q.join(BoardSpec, SessionRow.board_spec_id == BoardSpec.id)
    q = q.where(*t.location, *t.session, *t.board)
    if t.camera:
        q = q.where(SessionRow.camera_id.in_(select(Camera.id).where(*t.camera)))
    if t.text:
        q = q.where(_text_term())
    if excluding:
        q = q.where(CameraLocation.session_id.not_in(bindparam("hidden", expanding=True)))
    return q


@lru_cache(maxsize=256)
def _statements(keys: frozenset[str], sort: str, descending: bool, paged: bool) -> tuple[Select, Select, Select]:
    """(page, count, count excluding `:hidden` sessions) of one filter shape, built once: a request only
    binds its values, and SQLAlchemy finds the compiled form by the statement's memoised cache key."""
    t = _terms(keys)
    return _page_statement(t, sort, descending, paged), _count_statement(t, False), _count_statement(t, True)


def query_placements(
    db: Session, flt: PlacementFilter, sort: str = "date", descending: bool = True,
    offset: int = 0, limit: int | None = 50,
) -> tuple[int, list[PlacementRow]]:
    """(total matching, rows of this page). `limit=None` returns every row (for CSV export)."""
    if sort not in _SORT_COLUMNS:
        raise InvalidInputError(f"sort must be one of {', '.join(SORT_KEYS)}, got {sort!r}")
    if flt.date_from and flt.date_to and flt.date_from > flt.date_to:
        raise InvalidInputError("date_from is after date_to")
    params = _parameters(flt)
    page, count, count_excluding = _statements(frozenset(params), sort, descending, limit is not None)
    # Core execution: the statement selects plain columns, so the ORM has nothing to add per row.
    conn = db.connection()
    result = conn.execute(page, {**params, "offset": offset, "limit": limit})
    rows = [
        PlacementRow(
            session_id=sid, session=name, created_at=created_at, camera=camera, board=f"{cols}x{n_rows}@{sq:g}mm",
            location_id=lid, location=label, is_reference=ref, d_mm=d_mm, dy_mean_mm=dy_mean, dy_sum_mm=dy_sum,
            n_views=n_views, error_mm=error_mm, rms_px=rms_px, best_filter=best_filter, handeye_error_mm=handeye_mm,
        )
        for (sid, name, created_at, camera, cols, n_rows, sq, lid, label, ref, d_mm, dy_mean, dy_sum, n_views,
             error_mm, rms_px, best_filter, handeye_mm) in result.all()
    ]
    # A page that ends before its limit is the end of the result: the total is known without counting.
    if (limit is None or len(rows) < limit) and (rows or offset == 0):
        return offset + len(rows), rows
    hidden = conn.execute(_NOT_READY).scalars().all()
    if hidden:
        return conn.execute(count_excluding, {**params, "hidden": hidden}).scalar_one(), rows
    return conn.execute(count, params).scalar_one(), rows


CSV_COLUMNS = [
    "session_id", "session", "created_at", "camera", "board", "location_id", "location", "is_reference",
    "d_mm", "dy_mean_mm", "dy_sum_mm", "n_views", "error_mm", "rms_px", "best_filter", "handeye_error_mm",
]


def placements_csv(rows: list[PlacementRow]) -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        d = asdict(row)
        d["created_at"] = row.created_at.isoformat()
        writer.writerow(d)
    return out.getvalue()
