"""Liveness: answered on the event loop, its one database check in a thread of its own.

The API's other routes share one thread pool; a health check waiting there behind 50 recording downloads
would tell a load balancer the server is dead. So `health` is async and runs its `SELECT 1` in a
dedicated single-thread executor with a deadline: 200 while the database answers, 503 once it does not.
"""

from __future__ import annotations

import asyncio
from concurrent.futures import ThreadPoolExecutor
from typing import Literal

from fastapi import APIRouter, Request
from pydantic import BaseModel, Field
from sqlalchemy import Engine, text

from vantage import __version__
from vantage.api.schemas import error_responses
from vantage.errors import UnavailableError

router = APIRouter(tags=["health"])
#: Longest wait for the database's answer to the health check, seconds.
HEALTH_DB_TIMEOUT_S = 3.0
_EXECUTOR = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vantage-health")


class Health(BaseModel):
    status: Literal["ok"] = Field(examples=["ok"])
    version: str = Field(examples=["0.1.0"])
    database: Literal["sqlite", "postgresql"] = Field(examples=["sqlite"])


def _ping(engine: Engine) -> None:
    with engine.connect() as conn:
        conn.execute(text("SELECT 1"))


@router.get("/health", response_model=Health, summary="Liveness and database check", responses=error_responses(503))
async def health(request: Request) -> Health:
    engine = request.app.state.engine
    try:
        await asyncio.wait_for(asyncio.get_running_loop().run_in_executor(_EXECUTOR, _ping, engine),
                               HEALTH_DB_TIMEOUT_S)
    except TimeoutError:
        raise UnavailableError(f"the database did not answer within {HEALTH_DB_TIMEOUT_S:g} s",
                               retry_after_s=5) from None
    return Health(status="ok", version=__version__, database=engine.dialect.name)
