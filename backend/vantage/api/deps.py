"""Request-scoped dependencies: the database session (one transaction per request) and settings."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Path, Request
from sqlalchemy.orm import Session

from vantage.settings import Settings


def get_db(request: Request) -> Iterator[Session]:
    """A session whose transaction commits when the route returns and rolls back if it raises."""
    factory = request.app.state.session_factory
    with factory() as session, session.begin():
        yield session


def get_settings_dep(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


#: Largest primary key the schema can hold (PostgreSQL INTEGER); larger path ids would overflow the driver.
MAX_ROW_ID = 2**31 - 1

SessionDep = Annotated[Session, Depends(get_db)]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
SessionId = Annotated[int, Path(ge=1, le=MAX_ROW_ID, description="session id", examples=[12])]
