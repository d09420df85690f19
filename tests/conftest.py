"""Shared fixtures: a migrated database in a temporary data dir, an app client, real data paths."""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from vantage.api.app import create_app
from vantage.settings import Settings
from vantage.store import migrate
from vantage.store.db import make_engine, make_session_factory

REPO_ROOT = Path(__file__).resolve().parents[1]
#: `../shared/` beside the checkout holds real data; tests that need it skip when it is absent.
SHARED_DIR = Path(os.environ.get("VANTAGE_SHARED_DIR", REPO_ROOT.parent / "shared"))
ARTIFACTS_DIR = REPO_ROOT / "tests" / "artifacts"


#: Small real data sets carried by the repository (each folder has its PROVENANCE.md, SHA256SUMS and licence note).
TEST_DATA_DIR = REPO_ROOT / "tests" / "data"


def in_repo_path(*parts: str) -> Path | None:
    """The in-repo copy of a ../shared path, or None: `("datasets", name, ...)` lives at tests/data/name/...."""
    rest = parts[1:] if parts[:1] == ("datasets",) else parts
    if not rest:
        return None
    path = TEST_DATA_DIR.joinpath(*rest)
    return path if path.exists() else None


def shared_path(*parts: str) -> Path:
    """A real-data path: the in-repo copy under tests/data when there is one, else under ../shared.

    Only the larger sets stay in ../shared; when one is absent the test skips naming the set and the path.
    """
    local = in_repo_path(*parts)
    if local is not None:
        return local
    path = SHARED_DIR.joinpath(*parts)
    if not path.exists():
        name = "/".join(parts[:2])
        pytest.skip(f"real data set {name!r} not available: {path} is absent "
                    "(only the small sets are carried in tests/data)")
    return path


#: A PostgreSQL *server* URL (any database the role can connect to, e.g. .../postgres). When set, every test
#: that uses the database gets a fresh database of its own on that server, dropped afterwards.
TEST_DATABASE_URL = os.environ.get("VANTAGE_TEST_DATABASE_URL") or None
#: Fixtures that put a test on the database; such tests get the `db` marker (`pytest -m db` selects them).
DB_FIXTURES = {"settings", "migrated", "db_factory", "client", "database_url"}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if DB_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.db)


@pytest.fixture
def database_url(tmp_path: Path) -> Iterator[str | None]:
    """None (SQLite in the data dir), or the URL of a new, empty PostgreSQL database for this test only."""
    if TEST_DATABASE_URL is None:
        yield None
        return
    server = make_url(TEST_DATABASE_URL)
    name = f"vantage_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(server, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
        yield server.set(database=name).render_as_string(hide_password=False)
        with admin.connect() as conn:
            # FORCE ends connections a test left open (PostgreSQL 13+).
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    finally:
        admin.dispose()


@pytest.fixture
def settings(tmp_path: Path, database_url: str | None) -> Settings:
    """Settings pointing at a fresh data dir and a fresh database (see `database_url`)."""
    return Settings(data_dir=tmp_path / "data", database_url=database_url)


@pytest.fixture(scope="session")
def migrated_template(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A database migrated to the head once per test run, which `migrated` copies for each test: a file on
    SQLite, a template database on PostgreSQL. Running the migrations for every test cost about 0.2 CPU-s each."""
    if TEST_DATABASE_URL is None:
        template = Settings(data_dir=tmp_path_factory.mktemp("migrated-template"), database_url=None)
        migrate.upgrade(template.resolved_database_url)
        yield str(template.data_dir / "vantage.sqlite3")
        return
    server = make_url(TEST_DATABASE_URL)
    name = f"vantage_template_{uuid.uuid4().hex[:12]}"
    admin = create_engine(server, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
        migrate.upgrade(server.set(database=name).render_as_string(hide_password=False))
        yield name
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    finally:
        admin.dispose()


@pytest.fixture
def migrated(settings: Settings, migrated_template: str) -> Settings:
    """`settings` with its database at the migrations' head (a copy of `migrated_template`)."""
    settings.ensure_data_dir()
    if TEST_DATABASE_URL is None:
        shutil.copyfile(migrated_template, settings.data_dir / "vantage.sqlite3")
        return settings
    url = make_url(settings.resolved_database_url)
    admin = create_engine(make_url(TEST_DATABASE_URL), isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:  # the empty database `database_url` made, re-made from the template
            conn.execute(text(f'DROP DATABASE "{url.database}" WITH (FORCE)'))
            conn.execute(text(f'CREATE DATABASE "{url.database}" TEMPLATE "{migrated_template}"'))
    finally:
        admin.dispose()
    return settings


@pytest.fixture
def db_factory(migrated: Settings) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(migrated.resolved_database_url)
    yield make_session_factory(engine)
    engine.dispose()


#: What a script sends with every request to a server without a token (README "Access and security"): a
#: state-changing request needs it (or a same-origin Origin), so no other site's page can make one.
SCRIPT_HEADERS = {"X-Requested-With": "vantage"}  # pass a copy: TestClient adds its user-agent to the dict


@pytest.fixture
def client(migrated: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(migrated), headers=dict(SCRIPT_HEADERS)) as c:
        yield c


@pytest.fixture(scope="session")
def simulated(tmp_path_factory: pytest.TempPathFactory):
    """`simulated(**kwargs) -> (folder, zip)`: simulated sessions, each rendered once per test run."""
    from tests.sessions_support import make_simulated_session

    root = tmp_path_factory.mktemp("simulated")
    return lambda **kwargs: make_simulated_session(root, **kwargs)
