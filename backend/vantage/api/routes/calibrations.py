"""Per-location calibration downloads and uploads in other tools' formats."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, File, Form, Query, UploadFile
from fastapi.responses import Response
from starlette.concurrency import run_in_threadpool

from vantage.api.deps import SessionDep, SessionId
from vantage.api.schemas import AUTH_ERRORS, FormatName, ReportLocation, error_responses
from vantage.errors import InvalidInputError
from vantage.services import calibrations, report
from vantage.services.calibrations import MAX_CALIBRATION_BYTES

router = APIRouter(prefix="/sessions/{session_id}/locations", tags=["calibrations"],
                   responses=error_responses(*AUTH_ERRORS, 404, 422))


@router.get("/{label}/calibration", summary="Download a location's calibration (with per-view extrinsics)",
            response_class=Response, responses={200: {"content": {
                "text/plain": {}, "application/x-yaml": {}, "application/json": {}}}})
def download_calibration(session_id: SessionId, label: str, db: SessionDep,
                         format: Annotated[FormatName, Query(description="target format")] = "opencv") -> Response:
    text, media, name = calibrations.export_location(db, session_id, label, format)
    return Response(text, media_type=media, headers={"Content-Disposition": f'attachment; filename="{name}"'})


@router.post("", status_code=201, summary="Add a location from a calibration file with per-view extrinsics",
             responses=error_responses(400, 409, 413))
async def add_location(
    session_id: SessionId, db: SessionDep,
    file: Annotated[UploadFile, File(description="a camera model in one of the formats of `format`")],
    label: Annotated[str, Form(examples=["LOC7"])],
    d_mm: Annotated[float, Form(description="distance along the rail from the reference, mm")],
    format: Annotated[FormatName | None, Form(description="default: detected from the content")] = None,
    length_unit: Annotated[Literal["mm", "cm", "m"] | None, Form(description="unit of the file's translations")]
    = None,
    reference: Annotated[bool, Form()] = False,
) -> ReportLocation:
    data = await file.read(MAX_CALIBRATION_BYTES + 1)
    if len(data) > MAX_CALIBRATION_BYTES:
        raise InvalidInputError(f"calibration file over {MAX_CALIBRATION_BYTES >> 20} MiB")

    def add() -> ReportLocation:  # parsing, calibration maths and the database: off the event loop
        location = calibrations.add_location_from_calibration(
            db, session_id, label, d_mm, data, file.filename or "calibration", format, length_unit, reference)
        return report.location_report(location)

    return await run_in_threadpool(add)
