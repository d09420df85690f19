"""The placements' column table: each column's SQL, type, sort keys, API field and page cell, and the row a
page query's result row becomes (`PlacementRow`). Lengths in mm, reprojection errors in px."""

from __future__ import annotations

from collections import namedtuple
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from functools import lru_cache
from typing import Any

from sqlalchemy import ColumnElement, func
from sqlalchemy.orm import QueryableAttribute

from vantage.store.models import BoardSpec, Camera, CameraLocation
from vantage.store.models import Session as SessionRow

#: A selectable expression: a mapped attribute or any SQL column expression.
Expr = ColumnElement[Any] | QueryableAttribute[Any]


@dataclass(frozen=True)
class PlacementColumn:
    """One column of the placements: how it is selected, sorted, named and shown. The table below is the one
    place a column is declared; the query, the sort keys, the rows, the CSV, the API schema and the page's
    table are derived from it."""

    name: str  #: the row attribute, the API schema field and the CSV header
    sql: tuple[Expr, ...]  #: what the page query selects for it (several: see `value`)
    type: type  #: the value's Python type
    description: str  #: the API schema field's description
    nullable: bool = False  #: may be NULL (the database column is nullable): sorts put those rows last
    sorts: tuple[tuple[str, Expr], ...] = ()  #: (sort key, ORDER BY expression) pairs
    heading: str | None = None  #: the page table's heading; None: in the API and CSV only
    cell: str = "text"  #: how the page shows it: a branch of the `cell` macro in placements.html
    css: str | None = None  #: the page cell's class
    value: Callable[..., Any] | None = None  #: the value from several selected SQL values (default: the one)
    example: Any = None  #: for the API schema


@lru_cache(maxsize=256)  # a handful of boards; the f-string with `:g` was ≈ 1 µs a row
def board_name(cols: int, rows: int, square_mm: float) -> str:
    """'COLSxROWS@Smm' of a board of cols × rows inner corners and squares of `square_mm` mm."""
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
                    "COLSxROWS inner corners @ square size", heading="Board", value=board_name,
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
SORTS: dict[str, tuple[Expr, bool]] = {
    key: (expr, c.nullable) for c in COLUMNS for key, expr in c.sorts}
SORT_KEYS: tuple[str, ...] = tuple(SORTS)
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


def row_of(values: Any) -> Any:
    """The PlacementRow of one result row of the page query."""
    fields: list[Any] = []
    for a, b, value in _RUNS:
        if value is None:
            fields.extend(values[a:b])
        else:
            fields.append(value(*values[a:b]))
    return PlacementRow._make(fields)


#: The rows' field names, in the column table's order (the API's fields).
FIELDS: tuple[str, ...] = tuple(c.name for c in COLUMNS)


def record_of(values: Any) -> dict[str, Any]:
    """One result row of the page query as a dict of field → value (a `PlacementRow`'s values by name, as the
    JSON writer takes them: built directly, without the named tuple in between)."""
    fields: list[Any] = []
    for a, b, value in _RUNS:
        if value is None:
            fields += values[a:b]
        else:
            fields.append(value(*values[a:b]))
    return dict(zip(FIELDS, fields, strict=True))

