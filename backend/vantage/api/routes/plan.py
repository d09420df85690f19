"""Plans: the predicted error map over candidate camera positions, from a cell file or a stored session."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Query, Request
from fastapi.responses import HTMLResponse
from starlette.concurrency import run_in_threadpool

from vantage import __version__
from vantage.api.deps import SessionDep, SessionId
from vantage.api.schemas import AUTH_ERRORS, error_responses
from vantage.services import plan as svc

router = APIRouter(tags=["plan"], responses=error_responses(*AUTH_ERRORS, 422))
pages = APIRouter(include_in_schema=False)
Seed = Annotated[int, Query(ge=0, le=2**31 - 1, description="seed of the cell's stops, as `vantage simulate --seed`")]


@router.post("/plan", name="plan_cell")
async def plan_cell(cell: Annotated[dict[str, Any], Body(description="CELL.json (README, \"Plan\")")],
                    seed: Seed = 4) -> dict[str, Any]:
    """Predicted ΔY and detection error at every candidate of a cell file; 422 names a bad field."""
    return await run_in_threadpool(svc.plan_from_cell, cell, seed)


@router.get("/sessions/{session_id}/plan", name="plan_session", responses=error_responses(404))
def plan_session(session_id: SessionId, db: SessionDep) -> dict[str, Any]:
    """The plan of a stored session: its camera, board, stops and σ; candidates along its locations."""
    return svc.plan_session(db, session_id)


@pages.get("/plan", response_class=HTMLResponse, name="plan_page")
def plan_page(request: Request, session: Annotated[int | None, Query(ge=1, le=2**31 - 1)] = None) -> HTMLResponse:
    """The planner page: a cell file form, or a session's plan (`?session=ID`)."""
    api_url = (str(request.app.url_path_for("plan_session", session_id=session)) if session is not None
               else str(request.app.url_path_for("plan_cell")))
    return request.app.state.templates.TemplateResponse(
        request, "plan.html", {"version": __version__, "session_id": session, "api_url": api_url})
