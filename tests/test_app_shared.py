"""Apps made by `create_app` in one process share their routes and page templates, not their state."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from tests.conftest import SCRIPT_HEADERS
from vantage.api.app import create_app
from vantage.settings import Settings
from vantage.store import migrate
from vantage.store.models import BoardSpec, Camera, CameraLocation, Session, SessionStatus


def test_apps_sharing_routes_each_answer_from_their_own_database(migrated: Settings, db_factory,
                                                                 tmp_path: Path) -> None:
    with db_factory() as db, db.begin():
        session = Session(name="only in the first", notes="", board_spec=BoardSpec(cols=9, rows=6, square_mm=25),
                          camera=Camera(name="cam"), status=SessionStatus.READY)
        session.locations.append(CameraLocation(label="LOC1", d_mm=0.0, is_reference=True, delta_y_mean_mm=1.0))
        db.add(session)
    other = Settings(data_dir=tmp_path / "other", database_url=None)  # SQLite either way: a database of its own
    other.ensure_data_dir()
    migrate.upgrade(other.resolved_database_url)
    with TestClient(create_app(migrated), headers=dict(SCRIPT_HEADERS)) as a, \
            TestClient(create_app(other), headers=dict(SCRIPT_HEADERS)) as b:
        assert a.app.router.routes[-1] is b.app.router.routes[-1]  # the routes are shared...
        url = a.app.url_path_for("list_placements")
        first, second = a.get(url).json(), b.get(url).json()
    assert (first["total"], [r["session"] for r in first["rows"]]) == (1, ["only in the first"])
    assert (second["total"], second["rows"]) == (0, [])  # ...each app's database is its own
