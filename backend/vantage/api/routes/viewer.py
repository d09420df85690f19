"""Rerun in the dashboard: a session's recording (.rrd) and the web viewer, served same-origin.

The viewer's files come from the installed rerun-sdk (`vantage_viewer.web_assets`), cached once under
``<data_dir>/cache``; the page embeds ``/viewer/?url=<this origin's .rrd URL>&renderer=webgl`` in an
iframe, so there is one port, no CDN and no gRPC listener.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.responses import FileResponse, HTMLResponse, Response
from fastapi.templating import Jinja2Templates
from sqlalchemy.orm import Session

from vantage import __version__
from vantage.api.deps import SessionDep, SessionId, SettingsDep
from vantage.api.schemas import AUTH_ERRORS, error_responses
from vantage.api.security import own_url
from vantage.errors import NotFoundError
from vantage.services.sessions import get_session
from vantage_viewer import web_assets

api_router = APIRouter(prefix="/sessions", tags=["viewer"], responses=error_responses(*AUTH_ERRORS, 422))
router = APIRouter(include_in_schema=False)


def session_recording_bytes(db: Session, session_id: int, data_dir: Path, *, selected: str | None = None) -> bytes:
    """`vantage_viewer.recording.session_recording_bytes`, imported on the first call: it loads the Rerun SDK
    (≈ 56 MB), which a server that is never asked for a recording need not hold."""
    from vantage_viewer.recording import session_recording_bytes as build

    return build(db, session_id, data_dir, selected=selected)


@api_router.get("/{session_id}/recording.rrd", name="session_recording",
                summary="The session as a Rerun recording (.rrd with its blueprint)",
                response_class=Response,
                responses={200: {"content": {"application/octet-stream": {}}},
                           **error_responses(404)})
def session_recording(session_id: SessionId, db: SessionDep, settings: SettingsDep,
                      location: str | None = None) -> Response:
    data = session_recording_bytes(db, session_id, settings.data_dir, selected=location or None)
    return Response(data, media_type="application/octet-stream", headers={
        "Content-Disposition": f'inline; filename="vantage-session-{session_id}.rrd"', "Cache-Control": "no-store"})


@router.get("/sessions/{session_id}/viewer", response_class=HTMLResponse, name="session_viewer_page")
def session_viewer_page(session_id: SessionId, request: Request, db: SessionDep) -> HTMLResponse:
    session = get_session(db, session_id)
    recording_url = own_url(request.scope, str(request.app.url_path_for("session_recording", session_id=session_id)),
                            request.app.state.allowed_hosts)
    templates: Jinja2Templates = request.app.state.templates
    return templates.TemplateResponse(
        request, "session_viewer.html", {"session": session, "recording_url": recording_url, "version": __version__},
    )


def _asset(name: str, settings: SettingsDep) -> FileResponse:
    if name not in web_assets.ASSETS:
        raise NotFoundError(f"the web viewer has no file {name!r} (it serves {', '.join(web_assets.ASSETS)})")
    folder = web_assets.ensure_assets(settings.data_dir / "cache")
    return FileResponse(folder / name, media_type=web_assets.media_type(name),
                        headers={"Cache-Control": "public, max-age=3600"})


@router.get("/viewer/", name="viewer_index", response_model=None)
def viewer_index(request: Request, settings: SettingsDep, url: str | None = None) -> FileResponse | HTMLResponse:
    """The Rerun web viewer for the recording at `url`; without one, a page saying what to open (the viewer alone
    would show an empty canvas)."""
    if not url:
        page: HTMLResponse = request.app.state.templates.TemplateResponse(request, "viewer_index.html",
                                                                           {"version": __version__})
        return page
    return _asset("index.html", settings)


@router.get("/viewer/{name}", name="viewer_asset")
def viewer_asset(name: str, settings: SettingsDep) -> FileResponse:
    return _asset(name, settings)
