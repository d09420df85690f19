"""`vantage db backup`: a consistent, complete SQLite copy taken while other connections read and write."""

from __future__ import annotations

import json
import sqlite3
from contextlib import closing
from pathlib import Path

import pytest
from click.testing import CliRunner

from vantage.cli.main import cli
from vantage.settings import Settings, get_settings
from vantage.store.models import BoardSpec, Camera, CameraLocation, Session, View


@pytest.fixture
def sqlite_db(migrated: Settings, db_factory, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A migrated SQLite database with two sessions, and the CLI's settings pointed at it."""
    if not migrated.resolved_database_url.startswith("sqlite"):
        pytest.skip("SQLite backup; PostgreSQL is backed up with pg_dump")
    with db_factory() as db, db.begin():
        for name in ("rail A", "rail B"):
            s = Session(name=name, notes="", board_spec=BoardSpec(cols=11, rows=8, square_mm=15.0),
                        camera=Camera(name="cam"))
            loc = CameraLocation(label="LOC1", d_mm=0.0, is_reference=True)
            loc.views.extend(View(stop_id=f"{i:02d}", delta_y_mm=0.25 * i) for i in range(1, 13))
            s.locations.append(loc)
            db.add(s)
    monkeypatch.setenv("VANTAGE_DATA_DIR", str(migrated.data_dir))
    monkeypatch.delenv("VANTAGE_DATABASE_URL", raising=False)
    get_settings.cache_clear()
    yield migrated.data_dir / "vantage.sqlite3"
    get_settings.cache_clear()


def _rows(path: Path) -> dict[str, list[tuple]]:
    with closing(sqlite3.connect(path)) as conn:
        tables = [r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table' ORDER BY name")]
        return {t: conn.execute(f'SELECT * FROM "{t}" ORDER BY 1').fetchall() for t in tables}


def test_backup_while_others_read_and_write(sqlite_db: Path, tmp_path: Path) -> None:
    committed = _rows(sqlite_db)
    reader = sqlite3.connect(sqlite_db)
    writer = sqlite3.connect(sqlite_db, isolation_level=None)
    try:
        reader.execute("BEGIN")
        assert reader.execute("SELECT count(*) FROM view").fetchone()[0] == 24  # a read transaction is open
        writer.execute("BEGIN IMMEDIATE")  # and a write transaction holds the write lock, uncommitted
        writer.execute("UPDATE view SET delta_y_mm = -99 WHERE stop_id = '01'")
        writer.execute("DELETE FROM view WHERE stop_id = '12'")
        dest = tmp_path / "copy.sqlite3"
        result = CliRunner().invoke(cli, ["db", "backup", str(dest), "--json"])
        assert result.exit_code == 0, result.output
        writer.execute("COMMIT")
    finally:
        reader.close()
        writer.close()
    report = json.loads(result.output)
    assert report["integrity"] == "ok" and report["tables"]["session"] == 2 and report["tables"]["view"] == 24
    with closing(sqlite3.connect(dest)) as conn:
        assert conn.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "delete"  # one self-contained file
    assert _rows(dest) == committed  # exactly what was committed when it started; none of the open write
    assert not list(tmp_path.glob(".copy.sqlite3.partial*"))
    assert _rows(sqlite_db) != committed  # (which did commit afterwards)


def test_backup_refuses_to_overwrite_without_force(sqlite_db: Path, tmp_path: Path) -> None:
    dest = tmp_path / "copy.sqlite3"
    dest.write_bytes(b"precious")
    result = CliRunner().invoke(cli, ["db", "backup", str(dest)])
    assert result.exit_code != 0 and "exists" in result.output and dest.read_bytes() == b"precious"
    result = CliRunner().invoke(cli, ["db", "backup", str(dest), "--force"])
    assert result.exit_code == 0 and "2 session(s), integrity ok" in result.output
    assert _rows(dest) == _rows(sqlite_db)


def test_backup_onto_the_database_itself_is_refused(sqlite_db: Path) -> None:
    result = CliRunner().invoke(cli, ["db", "backup", str(sqlite_db), "--force"])
    assert result.exit_code != 0 and "the database itself" in result.output


def test_backup_of_postgresql_points_at_pg_dump(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("VANTAGE_DATABASE_URL", "postgresql+psycopg://vantage:secret@db.example/vantage")
    get_settings.cache_clear()
    try:
        result = CliRunner().invoke(cli, ["db", "backup", str(tmp_path / "x.sqlite3")])
    finally:
        get_settings.cache_clear()
    assert result.exit_code != 0
    assert "pg_dump" in result.output and "secret" not in result.output
    assert not (tmp_path / "x.sqlite3").exists()
