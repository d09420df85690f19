"""Server-rendered pages: sessions, upload, one session's dashboard, past placements."""

from __future__ import annotations

import re
from importlib.metadata import version
from pathlib import Path
from typing import Annotated, Literal

import plotly
from fastapi import APIRouter, Query, Request
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.templating import Jinja2Templates
from sqlalchemy import select

from vantage import __version__
from vantage.api import finite_json
from vantage.api.deps import SessionDep, SessionId
from vantage.api.routes.placements import MAX_OFFSET, FilterDep
from vantage.api.security import own_url
from vantage.core import targets
from vantage.errors import InvalidInputError, NotFoundError
from vantage.services import analysis, report
from vantage.services import sessions as svc
from vantage.services.placements import COLUMNS, SORT_KEYS, query_placements
from vantage.settings import PROJECT_ROOT
from vantage.store.models import Image

router = APIRouter(include_in_schema=False)
PLOTLY_JS = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"
PAGE_SIZE = 50
HELP_IMAGES = PROJECT_ROOT / "docs" / "img"
#: The unit d is shown in on a page (`?d_unit=`, remembered by d_unit.js); cm unless asked (the paper's rail is in cm).
DUnitQ = Annotated[Literal["mm", "cm"], Query(description="unit of d on the page")]


def _render(request: Request, template: str, **context: object) -> HTMLResponse:
    templates: Jinja2Templates = request.app.state.templates
    return templates.TemplateResponse(request, template, {"version": __version__, **context})


def _script_json(data: object) -> str:
    """JSON safe to inline in a <script> element (no '</script>' or '<!--' can end it early, no NaN or
    Infinity that JSON.parse refuses)."""
    return finite_json.dumps(data, default=str).replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


@router.get("/", response_class=HTMLResponse, name="sessions_page")
def sessions_page(request: Request, db: SessionDep, d_unit: DUnitQ = "cm") -> HTMLResponse:
    sessions = svc.list_sessions(db)
    latest = sessions[0] if sessions else None
    headline = report.prediction_dict(latest) if latest else None
    recommendation = report.recommendation_dict(latest) if latest else None
    positions = {s.id: (recommendation if s is latest else report.recommendation_dict(s)) for s in sessions}
    return _render(request, "sessions.html", sessions=sessions, latest=latest, headline=headline,
                   recommendation=recommendation, positions=positions, d_unit=d_unit)


@router.get("/upload", response_class=HTMLResponse, name="upload_page")
def upload_page(request: Request) -> HTMLResponse:
    return _render(request, "upload.html")


@router.get("/sessions/{session_id}", response_class=HTMLResponse, name="session_page")
def session_page(request: Request, session_id: SessionId, db: SessionDep,
                 with_: Annotated[str | None, Query(alias="with")] = None, d_unit: DUnitQ = "cm") -> HTMLResponse:
    data = report.build_report(db, session_id, with_).model_dump(mode="json", by_alias=True)
    recording = str(request.app.url_path_for("session_recording", session_id=session_id))
    target = targets.describe(analysis.board_from_spec(svc.get_session(db, session_id).board_spec))
    return _render(request, "session.html", r=data, report_json=_script_json(data), d_unit=d_unit, target=target,
                   board_svg=str(request.app.url_path_for("board_svg", session_id=session_id)),
                   recording_url=own_url(request.scope, recording, request.app.state.allowed_hosts))


@router.get("/placements", response_class=HTMLResponse, name="placements_page")
def placements_page(request: Request, db: SessionDep, flt: FilterDep, sort: str = "date", desc: bool = True,
                    page: Annotated[int, Query(ge=1, le=MAX_OFFSET // PAGE_SIZE)] = 1) -> HTMLResponse:
    total, rows = query_placements(db, flt, sort, desc, (page - 1) * PAGE_SIZE, PAGE_SIZE)
    query = request.url.query
    return _render(request, "placements.html", rows=rows, total=total, page=page, page_size=PAGE_SIZE,
                   pages=max(1, -(-total // PAGE_SIZE)), flt=flt, sort=sort, desc=desc, sort_keys=SORT_KEYS,
                   columns=COLUMNS, query=query, params=dict(request.query_params))


# The package version in the URL: a new plotly gets a new URL, so the file can be cached as immutable.
@router.get(f"/static/vendor/plotly-{version('plotly')}.min.js", name="plotly_js")
def plotly_js() -> FileResponse:
    """plotly.js from the installed `plotly` package (no CDN: Vantage runs offline)."""
    return FileResponse(PLOTLY_JS, media_type="text/javascript",
                        headers={"Cache-Control": "public, max-age=31536000, immutable"})


@router.get("/help/img/{name}", name="help_image")
def help_image(name: str) -> FileResponse:
    """A screenshot of docs/img/ (the README's, shown by /readme too); only plain PNG names."""
    path = HELP_IMAGES / name
    if not re.fullmatch(r"[a-z0-9-]{1,64}\.png", name) or not path.is_file():
        raise NotFoundError(f"no help image {name!r} (docs/img/ holds the README's screenshots, NAME.png)")
    return FileResponse(path, media_type="image/png", headers={"Cache-Control": "public, max-age=3600"})


@router.get("/images/{sha256}", name="image_file")
def image_file(sha256: str, db: SessionDep, request: Request) -> FileResponse:
    """A stored image, addressed by its content hash only (never by an uploaded file name)."""
    if len(sha256) != 64 or any(c not in "0123456789abcdef" for c in sha256):
        raise InvalidInputError("image id must be a 64-character lower-case hex SHA-256")
    row = db.scalar(select(Image).where(Image.sha256 == sha256))
    if row is None:
        raise NotFoundError(f"image {sha256} does not exist")
    path = request.app.state.settings.data_dir / row.path
    return FileResponse(path, media_type=row.media_type,
                        headers={"Cache-Control": "public, max-age=31536000, immutable"})

