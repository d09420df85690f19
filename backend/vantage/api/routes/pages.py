"""Server-rendered pages."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse
from sqlalchemy import select

from vantage import __version__
from vantage.api.deps import SessionDep
from vantage.store.models import Session as SessionRow

router = APIRouter(include_in_schema=False)


@router.get("/", response_class=HTMLResponse, name="sessions_page")
def sessions_page(request: Request, db: SessionDep) -> HTMLResponse:
    sessions = db.scalars(select(SessionRow).order_by(SessionRow.created_at.desc())).all()
    return request.app.state.templates.TemplateResponse(
        request, "sessions.html", {"sessions": sessions, "version": __version__},
    )
