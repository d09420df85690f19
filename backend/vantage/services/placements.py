"""Past placements: every camera location of every (ready) session, filtered, sorted and paged."""

from __future__ import annotations

import csv
import io
from dataclasses import asdict, dataclass
from datetime import datetime
from typing import Literal

from sqlalchemy import Select, func, or_, select
from sqlalchemy.orm import Session

from vantage.errors import InvalidInputError
from vantage.store.models import BoardSpec, Camera, CameraLocation, SessionStatus
from vantage.store.models import Session as SessionRow

SortKey = Literal["date", "session", "camera", "location", "d_mm", "dy_mean_mm", "abs_dy_mm", "error_mm", "rms_px"]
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
    return cols, rows, square


_COLUMNS = (
    SessionRow.id.label("session_id"), SessionRow.name.label("session"), SessionRow.created_at,
    Camera.name.label("camera"), BoardSpec.cols, BoardSpec.rows, BoardSpec.square_mm,
    CameraLocation.id.label("location_id"), CameraLocation.label.label("location"), CameraLocation.is_reference,
    CameraLocation.d_mm, CameraLocation.delta_y_mean_mm.label("dy_mean_mm"),
    CameraLocation.delta_y_sum_mm.label("dy_sum_mm"), CameraLocation.n_views,
    CameraLocation.overall_error_mm.label("error_mm"), CameraLocation.rms_px,
)


def _query(flt: PlacementFilter) -> Select:
    abs_dy = func.abs(CameraLocation.delta_y_mean_mm)
    # Plain columns, not entities: a page of rows then costs no ORM identity-map work.
    q = (
        select(*_COLUMNS)
        .select_from(CameraLocation)
        .join(SessionRow, CameraLocation.session_id == SessionRow.id)
        .join(Camera, SessionRow.camera_id == Camera.id)
        .join(BoardSpec, SessionRow.board_spec_id == BoardSpec.id)
        .where(SessionRow.status == SessionStatus.READY)
    )
    if flt.session_id is not None:
        q = q.where(SessionRow.id == flt.session_id)
    if flt.camera:
        q = q.where(func.lower(Camera.name).contains(flt.camera.lower(), autoescape=True))
    if flt.board:
        cols, rows, square = _parse_board(flt.board)
        q = q.where(BoardSpec.cols == cols, BoardSpec.rows == rows)
        if square is not None:
            q = q.where(func.abs(BoardSpec.square_mm - square) < 1e-6)
    if flt.date_from is not None:
        q = q.where(SessionRow.created_at >= flt.date_from)
    if flt.date_to is not None:
        q = q.where(SessionRow.created_at <= flt.date_to)
    if flt.max_error_mm is not None:
        q = q.where(CameraLocation.overall_error_mm <= flt.max_error_mm)
    if flt.min_abs_dy_mm is not None:
        q = q.where(abs_dy >= flt.min_abs_dy_mm)
    if flt.max_abs_dy_mm is not None:
        q = q.where(abs_dy <= flt.max_abs_dy_mm)
    if flt.text:
        needle = flt.text.lower()
        q = q.where(or_(
            func.lower(SessionRow.name).contains(needle, autoescape=True),
            func.lower(SessionRow.notes).contains(needle, autoescape=True),
            func.lower(CameraLocation.label).contains(needle, autoescape=True),
        ))
    return q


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
}


def query_placements(
    db: Session, flt: PlacementFilter, sort: str = "date", descending: bool = True,
    offset: int = 0, limit: int | None = 50,
) -> tuple[int, list[PlacementRow]]:
    """(total matching, rows of this page). `limit=None` returns every row (for CSV export)."""
    if sort not in _SORT_COLUMNS:
        raise InvalidInputError(f"sort must be one of {', '.join(SORT_KEYS)}, got {sort!r}")
    if flt.date_from and flt.date_to and flt.date_from > flt.date_to:
        raise InvalidInputError("date_from is after date_to")
    base = _query(flt)
    total = db.scalar(select(func.count()).select_from(base.order_by(None).subquery())) or 0
    column = _SORT_COLUMNS[sort]
    order = column.desc() if descending else column.asc()
    q = base.order_by(order.nulls_last(), CameraLocation.id).offset(offset)
    if limit is not None:
        q = q.limit(limit)
    rows = [
        PlacementRow(
            session_id=r.session_id, session=r.session, created_at=r.created_at, camera=r.camera,
            board=f"{r.cols}x{r.rows}@{r.square_mm:g}mm", location_id=r.location_id, location=r.location,
            is_reference=r.is_reference, d_mm=r.d_mm, dy_mean_mm=r.dy_mean_mm, dy_sum_mm=r.dy_sum_mm,
            n_views=r.n_views, error_mm=r.error_mm, rms_px=r.rms_px,
        )
        for r in db.execute(q).all()
    ]
    return total, rows


CSV_COLUMNS = [
    "session_id", "session", "created_at", "camera", "board", "location_id", "location", "is_reference",
    "d_mm", "dy_mean_mm", "dy_sum_mm", "n_views", "error_mm", "rms_px",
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
