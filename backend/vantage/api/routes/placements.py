"""Past placements across sessions, with the same filters as the placements page."""

from __future__ import annotations

from datetime import UTC, date, datetime, time
from typing import Annotated, Any

import pydantic_core
from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import PlainTextResponse, Response
from starlette.concurrency import run_in_threadpool

from vantage.api.deps import SessionDep
from vantage.api.response_memo import ResponseMemo
from vantage.api.schemas import AUTH_ERRORS, PlacementPage, error_responses
from vantage.errors import InvalidInputError, quoted
from vantage.services.placements import (
    SORT_KEYS,
    PlacementFilter,
    bounded_placements,
    placements_csv,
    query_placements,
)


def _when(name: str, text: str | None, end_of_day: bool) -> datetime | None:
    if not text:
        return None
    try:
        if len(text) == 10:
            d = date.fromisoformat(text)
            value = datetime.combine(d, time.max if end_of_day else time.min)
        else:
            value = datetime.fromisoformat(text)
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)
    except ValueError:
        raise InvalidInputError(f"{name}: {quoted(text, 60)} is not an ISO 8601 date (2026-12-31) or date-time") \
            from None
    except OverflowError:  # 9999-12-31T23:59:59-14:00 is past the last datetime once in UTC
        raise InvalidInputError(f"{name}: {quoted(text, 60)} is outside the years 1 to 9999 in UTC") from None


#: Longest text filter: a session name is at most 200 characters (SQLite refuses LIKE patterns over 50 000 bytes).
MAX_FILTER_CHARS = 200
#: Largest row offset: more rows than any database here holds (SQLite integers end at 2**63 - 1).
MAX_OFFSET = 2**31 - 1


# `async`: it only parses its parameters, so it runs on the event loop (a sync dependency costs a thread
# hop per request, which with the session's two was most of what the API's own part of a request spent).
async def placement_filter(
    camera: Annotated[str | None, Query(max_length=MAX_FILTER_CHARS, description="camera name contains")] = None,
    board: Annotated[str | None, Query(max_length=40, description="COLSxROWS inner corners, optional @square_mm",
                                       examples=["11x8"])] = None,
    date_from: Annotated[str | None, Query(max_length=40, description="created at or after: ISO 8601 date or "
                                                                      "date-time (UTC if no zone)",
                                           examples=["2026-12-01"])] = None,
    date_to: Annotated[str | None, Query(max_length=40, description="created at or before; a date alone includes "
                                                                    "that whole day", examples=["2026-12-31"])] = None,
    max_error_mm: Annotated[float | None, Query(ge=0, allow_inf_nan=False,
                                                description="overall detection error at most, mm")] = None,
    min_abs_delta_y_mm: Annotated[float | None, Query(ge=0, allow_inf_nan=False,
                                                 description="|ΔY| (mean) at least, mm")] = None,
    max_abs_delta_y_mm: Annotated[float | None, Query(ge=0, allow_inf_nan=False,
                                                 description="|ΔY| (mean) at most, mm")] = None,
    q: Annotated[str | None, Query(max_length=MAX_FILTER_CHARS,
                                   description="text in session name, notes or location label")] = None,
    image_filter: Annotated[str | None, Query(max_length=MAX_FILTER_CHARS,
                                              description="the recommended image filter contains, e.g. median")]
    = None,
    max_handeye_error_mm: Annotated[float | None, Query(
        ge=0, allow_inf_nan=False, description="robot-based (hand-eye) overall error at most, mm")] = None,
    board_type: Annotated[str | None, Query(max_length=20, description="the calibration target type",
                                            examples=["charuco"])] = None,
) -> PlacementFilter:
    return PlacementFilter(camera=camera or None, board=board or None, date_from=_when("date_from", date_from, False),
                           date_to=_when("date_to", date_to, True),
                           max_error_mm=max_error_mm, min_abs_delta_y_mm=min_abs_delta_y_mm,
                           max_abs_delta_y_mm=max_abs_delta_y_mm,
                           text=q or None, image_filter=image_filter or None,
                           max_handeye_error_mm=max_handeye_error_mm, board_type=board_type or None)


FilterDep = Annotated[PlacementFilter, Depends(placement_filter)]
router = APIRouter(prefix="/placements", tags=["placements"], responses=error_responses(*AUTH_ERRORS, 422))
# A plain str (checked by the service, whose 422 names the choices) whose schema still lists them.
SortQ = Annotated[str, Query(description="the column to sort by", json_schema_extra={"enum": list(SORT_KEYS)})]


class CSVResponse(PlainTextResponse):
    media_type = "text/csv"


def _json(total: int, offset: int, limit: int, records: list[dict[str, Any]]) -> bytes:
    """The JSON body of one page of placements: byte for byte `PlacementPage`'s JSON of the same rows.

    The records (`query_placements(…, records=True)`) already hold `PlacementOut`'s fields with its types (ints,
    floats, str, bool, aware UTC datetimes, None), so they are serialised by pydantic-core as they are, without
    building and validating a model per row first (the same serialiser, so the same number, date and string
    forms; NaN and ±inf as null, as the model's)."""
    return pydantic_core.to_json({"total": total, "offset": offset, "limit": limit, "rows": records},
                                 inf_nan_mode="null")


def _page_json(request: Request, flt: PlacementFilter, sort: str, desc: bool, offset: int, limit: int) -> bytes:
    """`_json` of the page read through the engine's pool (in a worker thread)."""
    # A Core connection, opened here in the route's own thread: no ORM session, and no `SessionDep` (a sync
    # generator dependency: two more thread hops per request).
    with request.app.state.engine.connect() as conn:
        total, rows = query_placements(conn, flt, sort, desc, offset, limit, records=True)
    return _json(total, offset, limit, rows)


#: Rows a page may have to be read on the event loop (`bounded_placements`); longer pages go to a thread.
BOUNDED_MAX_ROWS = 100


def _bounded_page_json(request: Request, flt: PlacementFilter, sort: str, desc: bool, offset: int,
                       limit: int) -> bytes | None:
    """`_json` of the page read on the event loop within SQLite's step budget, or None (read it in a thread)."""
    if limit > BOUNDED_MAX_ROWS:
        return None
    page = bounded_placements(request.app.state.bounded_reads, flt, sort, desc, offset, limit)
    return None if page is None else _json(page[0], offset, limit, page[1])


@router.get("", response_model=PlacementPage, summary="Every camera location of every session, filtered")
async def list_placements(request: Request, flt: FilterDep, sort: SortQ = "date", desc: bool = True,
                          offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
                          limit: Annotated[int, Query(ge=1, le=1000)] = 50) -> Response:
    # A page is a pure function of its query and the stored data: built once per data version of the
    # database (`ResponseMemo`); a page already built is answered from the event loop. A new page short enough
    # is read there too, on SQLite's own connection within a step budget (no thread hop: that hop cost a
    # never-asked page more than its SQL); any other in the thread pool.
    pages: ResponseMemo = request.app.state.placement_pages
    key, version = (flt, sort, desc, offset, limit), pages.version()  # the version before the data
    memo = pages.get(key, version)
    if memo is None:
        body = _bounded_page_json(request, flt, sort, desc, offset, limit)
        if body is None:
            body = await run_in_threadpool(_page_json, request, flt, sort, desc, offset, limit)
        memo = pages.put(key, version, body)
    return Response(memo.body, media_type="application/json", headers={"ETag": memo.etag})


# response_class=Response (no media type of its own) keeps the error responses documented as JSON, which they are.
@router.get(".csv", summary="The same rows as CSV (all pages)", response_class=Response, responses={
    200: {"description": "one row per placement", "content": {"text/csv": {"schema": {"type": "string"}}}}})
def placements_as_csv(db: SessionDep, flt: FilterDep, sort: SortQ = "date", desc: bool = True) -> CSVResponse:
    _, rows = query_placements(db, flt, sort, desc, 0, None)
    return CSVResponse(placements_csv(rows),
                             headers={"Content-Disposition": 'attachment; filename="placements.csv"'})
