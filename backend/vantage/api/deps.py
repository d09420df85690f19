"""Request-scoped dependencies: the database session (one transaction per request) and settings."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from vantage.settings import Settings


def get_db(request: Request) -> Iterator[Session]:
    """A session whose transaction commits when the route returns and rolls back if it raises."""
    factory = request.app.state.session_factory
    with factory() as session, session.begin():
        yield session


def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


SessionDep = Annotated[Session, Depends(get_db)]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
