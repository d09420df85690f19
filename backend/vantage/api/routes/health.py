from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Request
from pydantic import BaseModel, Field
from sqlalchemy import text

from vantage import __version__
from vantage.api.deps import SessionDep

router = APIRouter(tags=["health"])


class Health(BaseModel):
    status: Literal["ok"] = Field(examples=["ok"])
    version: str = Field(examples=["0.1.0"])
    database: Literal["sqlite", "postgresql"] = Field(examples=["sqlite"])


@router.get("/health", response_model=Health, summary="Liveness and database check")
def health(request: Request, db: SessionDep) -> Health:
    db.execute(text("SELECT 1"))
    return Health(status="ok", version=__version__, database=request.app.state.engine.dialect.name)
