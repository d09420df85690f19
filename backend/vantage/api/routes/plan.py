"""Plans: the predicted error map over candidate camera positions, from a cell file or a stored session."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Annotated, Any

import anyio
from fastapi import APIRouter, Body, Query, Request
from fastapi.responses import HTMLResponse
from fastapi.templating import Jinja2Templates

from vantage import __version__
from vantage.api.deps import SessionId
from vantage.api.routes.pages import DUnitQ
from vantage.api.schemas import AUTH_ERRORS, error_responses
from vantage.core.planner import PlanBudget
from vantage.services import plan as svc

router = APIRouter(tags=["plan"], responses=error_responses(*AUTH_ERRORS, 422, 503))
pages = APIRouter(include_in_schema=False)
Seed = Annotated[int, Query(ge=0, le=2**31 - 1, description="seed of the cell's stops, as `vantage simulate --seed`")]


#: How often a running plan looks whether its client is still there, seconds.
DISCONNECT_POLL_S = 0.25


async def bounded_plan(request: Request, work: Callable[[PlanBudget], dict[str, Any]]) -> dict[str, Any]:
    """Run `work(budget)` in a worker thread, at most VANTAGE_PLAN_CONCURRENCY at once (the others wait
    their turn), with VANTAGE_PLAN_* bounds: checked before it starts (422), then between batches of
    candidates it stops (503) once VANTAGE_PLAN_TIMEOUT_S has passed (the wait for a turn included) or
    its client has gone away."""
    gone = threading.Event()
    budget = svc.budget_of(request.app.state.settings, timed=True, cancelled=gone.is_set)

    async def watch() -> None:
        while not await request.is_disconnected():
            await anyio.sleep(DISCONNECT_POLL_S)
        gone.set()

    result: dict[str, Any] | None = None
    error: Exception | None = None
    async with anyio.create_task_group() as tasks:
        tasks.start_soon(watch)
        try:
            result = await anyio.to_thread.run_sync(work, budget, limiter=request.app.state.plan_limiter)
        except Exception as exc:  # raised outside the task group: an error, not an exception group
            error = exc
        finally:
            tasks.cancel_scope.cancel()
    if error is not None:
        raise error
    assert result is not None
    return result


@router.post("/plan", name="plan_cell")
async def plan_cell(request: Request, cell: Annotated[dict[str, Any], Body(description="CELL.json (README, \"Plan\")")],
                    seed: Seed = 4) -> dict[str, Any]:
    """Predicted ΔY and detection error at every candidate of a cell file; 422 names a bad field or a passed
    bound, 503 a plan stopped at its time limit."""
    return await bounded_plan(request, lambda budget: svc.plan_from_cell(cell, seed, budget))


@router.get("/sessions/{session_id}/plan", name="plan_session", responses=error_responses(404))
async def plan_session(request: Request, session_id: SessionId) -> dict[str, Any]:
    """The plan of a stored session: its camera, board, stops and σ; candidates along its locations."""
    factory = request.app.state.session_factory

    def work(budget: PlanBudget) -> dict[str, Any]:
        with factory() as db, db.begin():
            return svc.plan_session(db, session_id, budget=budget)

    return await bounded_plan(request, work)


@pages.get("/plan", response_class=HTMLResponse, name="plan_page")
def plan_page(request: Request, session: Annotated[int | None, Query(ge=1, le=2**31 - 1)] = None,
              d_unit: DUnitQ = "cm") -> HTMLResponse:
    """The planner page: a cell file form, or a session's plan (`?session=ID`)."""
    api_url = (str(request.app.url_path_for("plan_session", session_id=session)) if session is not None
               else str(request.app.url_path_for("plan_cell")))
    templates: Jinja2Templates = request.app.state.templates
    return templates.TemplateResponse(
        request, "plan.html", {"version": __version__, "session_id": session, "api_url": api_url,
                             "d_unit": d_unit})
