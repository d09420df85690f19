"""The foundation: migrations, settings, health, the first page, foreign keys."""

from __future__ import annotations

from pathlib import Path

import pytest
from alembic import command
from alembic.util.exc import CommandError
from sqlalchemy import inspect, select, text
from sqlalchemy.exc import IntegrityError

from vantage.settings import PROJECT_ROOT, Settings
from vantage.store import migrate
from vantage.store.db import make_engine
from vantage.store.models import Base, BoardSpec, Camera, CameraLocation, Session, View


def test_upgrade_downgrade_upgrade_and_check(settings: Settings) -> None:
    url = settings.resolved_database_url
    settings.ensure_data_dir()
    migrate.upgrade(url)
    engine = make_engine(url)
    tables = set(inspect(engine).get_table_names())
    assert set(Base.metadata.tables) <= tables
    migrate.downgrade(url, "base")
    assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
    migrate.upgrade(url)
    assert set(Base.metadata.tables) <= set(inspect(engine).get_table_names())
    engine.dispose()
    # `alembic check` raises if the models and the migrations differ.
    command.check(migrate.alembic_config(url))


def test_alembic_check_detects_a_model_change(migrated: Settings) -> None:
    """The check above can fail: a column the migrations lack is reported."""
    from sqlalchemy import Column, Integer

    col = Column("probe_only_in_model", Integer, nullable=True)
    BoardSpec.__table__.append_column(col)
    try:
        with pytest.raises(CommandError, match="New upgrade operations detected"):
            command.check(migrate.alembic_config(migrated.resolved_database_url))
    finally:
        BoardSpec.__table__._columns.remove(col)


def test_sqlite_pragmas(migrated: Settings) -> None:
    if not migrated.resolved_database_url.startswith("sqlite"):
        pytest.skip("SQLite-only pragmas")
    engine = make_engine(migrated.resolved_database_url)
    with engine.connect() as conn:
        assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert conn.execute(text("PRAGMA busy_timeout")).scalar() >= 5000
    engine.dispose()


def _make_session(db, name: str = "s") -> Session:
    board = BoardSpec(cols=11, rows=8, square_mm=15.0)
    camera = Camera(name="cam")
    session = Session(name=name, board_spec=board, camera=camera)
    session.locations.append(CameraLocation(label="LOC1", d_mm=0.0, is_reference=True))
    db.add(session)
    db.flush()
    return session


def test_foreign_keys_enforced(db_factory) -> None:
    with db_factory() as db, db.begin():
        db.add(View(location_id=987654, stop_id="01"))
        with pytest.raises(IntegrityError):
            db.flush()


def test_deleting_a_session_cascades_to_its_locations_and_views(db_factory) -> None:
    with db_factory() as db, db.begin():
        session = _make_session(db)
        session.locations[0].views.append(View(stop_id="01", delta_y_mm=1.0))
        sid = session.id
    with db_factory() as db, db.begin():
        # Delete at the SQL level: the cascade is the database's, not the ORM's.
        db.execute(text("DELETE FROM session WHERE id = :id"), {"id": sid})
    with db_factory() as db:
        assert db.scalars(select(CameraLocation)).all() == []
        assert db.scalars(select(View)).all() == []


def test_deleting_a_board_in_use_is_refused(db_factory) -> None:
    with db_factory() as db, db.begin():
        board_id = _make_session(db).board_spec_id
    with db_factory() as db, pytest.raises(IntegrityError), db.begin():
        db.execute(text("DELETE FROM board_spec WHERE id = :id"), {"id": board_id})


def test_health(client) -> None:
    response = client.get(client.app.url_path_for("health"))
    assert response.status_code == 200
    body = response.json()
    assert body["status"] == "ok"
    assert body["database"] in {"sqlite", "postgresql"}
    assert body["version"]


def test_sessions_page_empty_then_listed(client, db_factory) -> None:
    page = client.get(client.app.url_path_for("sessions_page"))
    assert page.status_code == 200
    assert 'id="no-sessions"' in page.text
    with db_factory() as db, db.begin():
        _make_session(db, name="Rail test 7")
    page = client.get("/")
    assert "Rail test 7" in page.text and 'id="no-sessions"' not in page.text


def test_openapi_lists_health(client) -> None:
    spec = client.get("/openapi.json").json()
    assert "/api/v1/health" in spec["paths"]


def test_settings_defaults(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("VANTAGE_DATA_DIR", "VANTAGE_DATABASE_URL", "VANTAGE_HOST", "VANTAGE_PORT"):
        monkeypatch.delenv(name, raising=False)
    s = Settings()
    assert s.data_dir == PROJECT_ROOT / "var"
    assert s.host == "127.0.0.1" and s.port == 8000
    assert s.resolved_database_url == f"sqlite:///{(PROJECT_ROOT / 'var' / 'vantage.sqlite3').as_posix()}"


def test_settings_from_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("VANTAGE_DATA_DIR", str(tmp_path / "d"))
    monkeypatch.setenv("VANTAGE_HOST", "0.0.0.0")
    monkeypatch.setenv("VANTAGE_PORT", "18000")
    s = Settings()
    assert s.data_dir == tmp_path / "d" and s.host == "0.0.0.0" and s.port == 18000
    assert s.resolved_database_url.endswith(f"{tmp_path}/d/vantage.sqlite3")
    monkeypatch.setenv("VANTAGE_DATABASE_URL", "postgresql+psycopg://u:p@h/db")
    assert Settings().resolved_database_url == "postgresql+psycopg://u:p@h/db"


def test_settings_reject_bad_port(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VANTAGE_PORT", "99999")
    with pytest.raises(ValueError, match="port"):
        Settings()
