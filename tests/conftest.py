"""Shared fixtures: a migrated database in a temporary data dir, an app client, real data paths."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from vantage.api.app import create_app
from vantage.settings import Settings
from vantage.store import migrate
from vantage.store.db import make_engine, make_session_factory

REPO_ROOT = Path(__file__).resolve().parents[1]
#: `../shared/` beside the checkout holds real data; tests that need it skip when it is absent.
SHARED_DIR = Path(os.environ.get("VANTAGE_SHARED_DIR", REPO_ROOT.parent / "shared"))
ARTIFACTS_DIR = REPO_ROOT / "tests" / "artifacts"


def shared_path(*parts: str) -> Path:
    """A path under ../shared, or skip the test saying what is missing."""
    path = SHARED_DIR.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real data not available: {path} is absent (the ../shared folder is not part of the project)")
    return path


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    """Settings pointing at a fresh data dir; VANTAGE_DATABASE_URL (e.g. PostgreSQL) wins if set."""
    url = os.environ.get("VANTAGE_TEST_DATABASE_URL")
    return Settings(data_dir=tmp_path / "data", database_url=url or None)


@pytest.fixture
def migrated(settings: Settings) -> Settings:
    settings.ensure_data_dir()
    migrate.upgrade(settings.resolved_database_url)
    return settings


@pytest.fixture
def db_factory(migrated: Settings) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(migrated.resolved_database_url)
    yield make_session_factory(engine)
    engine.dispose()


@pytest.fixture
def client(migrated: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(migrated)) as c:
        yield c


@pytest.fixture(scope="session")
def simulated(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """`simulated(**kwargs) -> (folder, zip)`: simulated sessions, each rendered once per test run."""
    from tests.sessions_support import make_simulated_session

    root = tmp_path_factory.mktemp("simulated")
    return lambda **kwargs: make_simulated_session(root, **kwargs)
