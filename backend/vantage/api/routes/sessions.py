"""Sessions: import (202 + job), list, get, rename, report, delete, exclude views."""

from __future__ import annotations

import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Query, Request, status
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from starlette.background import BackgroundTask
from starlette.concurrency import run_in_threadpool

from vantage.api.deps import SessionDep, SessionId, SettingsDep
from vantage.api.schemas import (
    AUTH_ERRORS,
    ExcludeIn,
    ImportAccepted,
    LocationSummary,
    Report,
    ResolveAccepted,
    SessionOut,
    SessionPatch,
    error_responses,
)
from vantage.api.upload import receive_zip
from vantage.jobs.active import active_job
from vantage.jobs.cancel import request_cancel, wait_stopped
from vantage.services import cleanup, export, importer, report, report_document, targets
from vantage.services import sessions as svc
from vantage.settings import Settings
from vantage.store.db import transaction
from vantage.store.models import JobStatus
from vantage.store.models import Session as SessionRow

router = APIRouter(prefix="/sessions", tags=["sessions"], responses=error_responses(*AUTH_ERRORS, 422))
BY_ID = error_responses(404)


async def _receive_then(request: Request, settings: Settings,
                        start: Callable[[Path], importer.ImportTicket]) -> importer.ImportTicket:
    """Stream the uploaded zip to the staging folder, then start its job; the file goes on any error."""
    zip_path = importer.new_upload_path(settings)
    await receive_zip(request, zip_path, settings.max_upload_bytes)
    try:  # off the event loop: the zip's directory and layout are read here
        return await run_in_threadpool(start, zip_path)
    except BaseException:
        zip_path.unlink(missing_ok=True)
        raise


def _accepted(request: Request, ticket: importer.ImportTicket) -> ImportAccepted:
    return ImportAccepted(session_id=ticket.session_id, job_id=ticket.job_id,
                          job_url=str(request.app.url_path_for("get_job", job_id=ticket.job_id)),
                          session_url=str(request.app.url_path_for("session_page", session_id=ticket.session_id)))


def _summary(s: SessionRow) -> SessionOut:
    b = s.board_spec
    return SessionOut(
        id=s.id, name=s.name, notes=s.notes, created_at=s.created_at, camera=s.camera.name,
        board=f"{b.cols}x{b.rows}@{b.square_mm:g}mm", is_demo=s.is_demo,
        locations=[LocationSummary(label=loc.label, d_mm=loc.d_mm, is_reference=loc.is_reference,
                                   delta_y_mean_mm=loc.delta_y_mean_mm, delta_y_sum_mm=loc.delta_y_sum_mm,
                                   n_views=loc.n_views, overall_error_mm=loc.overall_error_mm, rms_px=loc.rms_px)
                   for loc in s.locations],
    )


@router.post("/import", status_code=status.HTTP_202_ACCEPTED, response_model=ImportAccepted,
             summary="Upload a session zip (multipart field 'archive', or an application/zip body)",
             responses=error_responses(400, 409, 413))
async def import_session(request: Request, settings: SettingsDep) -> ImportAccepted:
    ticket = await _receive_then(request, settings, lambda zip_path: request.app.state.imports.start(zip_path))
    return _accepted(request, ticket)


@router.post("/{session_id}/extend", status_code=status.HTTP_202_ACCEPTED, response_model=ImportAccepted,
             summary="Add new locations, bursts or tracker readings to a session (a zip; results are recomputed)",
             responses=error_responses(400, 404, 409, 413))
async def extend_session(session_id: SessionId, request: Request, settings: SettingsDep) -> ImportAccepted:
    ticket = await _receive_then(request, settings,
                                 lambda zip_path: request.app.state.imports.extend(zip_path, session_id))
    return _accepted(request, ticket)


@router.get("", response_model=list[SessionOut], summary="Sessions, newest first")
def list_sessions(db: SessionDep) -> list[SessionOut]:
    return [_summary(s) for s in svc.list_sessions(db)]


@router.get("/{session_id}", response_model=SessionOut, responses=BY_ID)
def get_session(session_id: SessionId, db: SessionDep) -> SessionOut:
    return _summary(svc.get_session(db, session_id))


@router.get("/{session_id}/report", summary="Everything the session page shows, as JSON", responses=BY_ID)
def get_report(session_id: SessionId, db: SessionDep,
               with_: Annotated[str | None, Query(alias="with", description="partner location of the two-point f")]
               = None) -> Report:
    return report.build_report(db, session_id, with_)


DUnit = Annotated[str, Query(description="unit of d along the rail in the document: mm or cm")]


def _attachment(name: str) -> dict[str, str]:
    return {"Content-Disposition": f'attachment; filename="{name}"'}


@router.get("/{session_id}/report.html", summary="The report to hand over: one self-contained HTML document",
            response_class=Response, responses={**error_responses(404),
                                                200: {"content": {"text/html": {"schema": {"type": "string"}}}}})
def get_report_html(session_id: SessionId, db: SessionDep, d_unit: DUnit = "mm") -> Response:
    doc = report_document.build_document(db, session_id, d_unit)
    return HTMLResponse(doc.html, headers=_attachment(f"{doc.filename_stem}.html"))


@router.get("/{session_id}/report.pdf", summary="The report to hand over, as PDF (the HTML document printed)",
            response_class=Response, responses={**error_responses(404), 200: {"content": {
                "application/pdf": {"schema": {"type": "string", "format": "binary"}}}}})
def get_report_pdf(session_id: SessionId, db: SessionDep, d_unit: DUnit = "mm") -> Response:
    doc = report_document.build_document(db, session_id, d_unit)
    return Response(report_document.render_pdf(doc.html), media_type="application/pdf",
                    headers=_attachment(f"{doc.filename_stem}.pdf"))


@router.get("/{session_id}/export.zip", summary="The session as a zip in the import layout (re-importable)",
            response_class=FileResponse, responses=error_responses(404))
def export_session(session_id: SessionId, db: SessionDep, settings: SettingsDep) -> FileResponse:
    dest = importer.new_upload_path(settings).with_name(f"export-{session_id}-{uuid.uuid4().hex}.zip")
    try:
        export.write_session_zip(db, settings.data_dir, session_id, dest)
    except BaseException:
        dest.unlink(missing_ok=True)
        raise
    return FileResponse(dest, media_type="application/zip", filename=f"vantage-session-{session_id}.zip",
                        background=BackgroundTask(dest.unlink, missing_ok=True))


@router.get("/{session_id}/board.svg", summary="The session's calibration target, printable at its true size",
            response_class=Response, responses={**BY_ID, 200: {"content": {"image/svg+xml": {}}}})
def board_svg(session_id: SessionId, db: SessionDep) -> Response:
    return Response(targets.session_board_svg(db, session_id), media_type="image/svg+xml",
                    headers={"Content-Disposition": f'inline; filename="vantage-board-{session_id}.svg"'})


@router.patch("/{session_id}", response_model=SessionOut, summary="Rename a session and/or edit its notes",
              responses=error_responses(400, 404))
def update_session(session_id: SessionId, body: SessionPatch, db: SessionDep) -> SessionOut:
    return _summary(svc.update_session(db, session_id, name=body.name, notes=body.notes))


@router.delete("/{session_id}", status_code=status.HTTP_204_NO_CONTENT,
               responses={**error_responses(404, 409), 202: {"description": "its running job is being cancelled"}})
def delete_session(session_id: SessionId, request: Request, settings: SettingsDep) -> Response:
    """Delete the session; then, after the response, collect the images nothing uses any more (best-effort).

    While a job of the session runs in this server, the job is asked to stop (as `DELETE /api/v1/jobs/{id}`)
    and the request waits up to VANTAGE_CANCEL_WAIT_S for it to reach its next stage boundary, then deletes;
    a job still running then answers 202 naming the job (DELETE again once it has ended). A queued job, or
    one run by another process, answers 409 naming it (cancel it with `DELETE /api/v1/jobs/{id}`)."""
    factory = request.app.state.session_factory
    queue, runner = request.app.state.queue, request.app.state.jobs
    with transaction(factory) as db:  # committed here: the job must see the cancellation at once
        svc.get_session(db, session_id, allow_importing=True)
        job = active_job(db, session_id)
        job_id = job.id if job is not None and job.status == JobStatus.RUNNING and runner.is_active(job.id) else None
        if job_id is not None:
            request_cancel(db, job_id)
        else:
            svc.delete_session(db, session_id, queue)
    if job_id is not None:
        if wait_stopped(factory, job_id, settings.cancel_wait_s) is None:
            return JSONResponse(status_code=status.HTTP_202_ACCEPTED, content={
                "detail": f"session {session_id}: its job {job_id} was asked to stop and is still running; "
                          "it stops at its next stage; DELETE the session again once the job has ended",
                "job_id": job_id, "job_url": str(request.app.url_path_for("get_job", job_id=job_id))})
        with transaction(factory) as db:  # an import's own cleanup has removed its hidden session
            if db.get(SessionRow, session_id) is not None:
                svc.delete_session(db, session_id, queue)
    return Response(status_code=status.HTTP_204_NO_CONTENT,
                    background=BackgroundTask(cleanup.collect_quietly, factory, settings.data_dir))


@router.put("/{session_id}/locations/{label}/excluded", status_code=status.HTTP_202_ACCEPTED,
            response_model=ResolveAccepted, summary="Exclude views of a location and re-solve it (a job)",
            responses=error_responses(400, 404, 409))
def set_excluded(session_id: SessionId, label: str, body: ExcludeIn, request: Request) -> ResolveAccepted:
    """Queue the re-solve with exactly `stops` excluded; 409 while a job of the session is queued or running.
    The job commits the new results whole, or (failed) changes nothing."""
    ticket = request.app.state.resolves.start(session_id, label, list(dict.fromkeys(body.stops)))
    return ResolveAccepted(session_id=ticket.session_id, label=ticket.label, excluded=ticket.exclude,
                           job_id=ticket.job_id,
                           job_url=str(request.app.url_path_for("get_job", job_id=ticket.job_id)),
                           session_url=str(request.app.url_path_for("session_page", session_id=ticket.session_id)))
