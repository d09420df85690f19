"""A placements page is built once per data version of the database and answered again until any commit."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from sqlalchemy import create_engine, event

from vantage.api.response_memo import ResponseMemo
from vantage.store.data_version import DataVersion
from vantage.store.driver_select import DriverSelect
from vantage.store.models import BoardSpec, Camera, CameraLocation, Session, SessionStatus


@pytest.fixture
def two_sessions(db_factory) -> list[int]:
    ids = []
    with db_factory() as db, db.begin():
        for i, err in enumerate((0.2, 0.4)):
            s = Session(name=f"run {i}", notes="", board_spec=BoardSpec(cols=11, rows=8, square_mm=15.0),
                        camera=Camera(name="cam"), status=SessionStatus.READY)
            s.locations.append(CameraLocation(label="LOC1", d_mm=0.0, delta_y_mean_mm=0.1, overall_error_mm=err))
            db.add(s)
            db.flush()
            ids.append(s.id)
    return ids


@contextmanager
def _statements(engine: Any) -> Iterator[list[str]]:
    """The SQL statements `engine` runs inside the block, through SQLAlchemy or on the driver's cursor
    (`DriverSelect`, which SQLAlchemy's events do not see)."""
    seen: list[str] = []

    def count(_conn: Any, _cursor: Any, statement: str, *_args: Any) -> None:
        seen.append(statement)

    def driver_all(self: DriverSelect, conn: Any, params: Any) -> Any:
        seen.append(self.sql)
        return driver_select_all(self, conn, params)

    driver_select_all = DriverSelect.all
    event.listen(engine, "before_cursor_execute", count)
    DriverSelect.all = driver_all  # type: ignore[method-assign]
    try:
        yield seen
    finally:
        DriverSelect.all = driver_select_all  # type: ignore[method-assign]
        event.remove(engine, "before_cursor_execute", count)


def _is_sqlite(client) -> bool:
    return bool(client.app.state.engine.dialect.name == "sqlite")


def test_a_repeated_page_is_answered_without_a_query_and_with_its_etag(client, two_sessions) -> None:
    url = client.app.url_path_for("list_placements")
    first = client.get(url, params={"board": "11x8"})
    assert first.status_code == 200 and first.json()["total"] == 2
    with _statements(client.app.state.engine) as seen:
        again = client.get(url, params={"board": "11x8"})
    assert again.content == first.content and again.headers["etag"] == first.headers["etag"]
    # SQLite: kept under its data version; PostgreSQL has none here, so every page is read again.
    assert (seen == []) if _is_sqlite(client) else any("camera_location" in s for s in seen)
    unchanged = client.get(url, params={"board": "11x8"}, headers={"If-None-Match": first.headers["etag"]})
    assert unchanged.status_code == 304 and unchanged.content == b""
    with _statements(client.app.state.engine) as seen:
        other = client.get(url, params={"board": "11x8", "limit": 1})  # another key: its own page, read
    assert any("camera_location" in s for s in seen)
    assert other.json()["rows"] == first.json()["rows"][:1]


def test_every_commit_shows_on_the_next_page(client, db_factory, two_sessions, migrated) -> None:
    """A commit from another engine, through the API, and from another process each change the answer."""
    url = client.app.url_path_for("list_placements")
    params = {"max_error_mm": 0.3, "sort": "overall_error_mm", "desc": "false"}
    assert [r["session"] for r in client.get(url, params=params).json()["rows"]] == ["run 0"]

    with db_factory() as db, db.begin():  # another engine (another pool), as a job's thread writes
        loc = db.query(CameraLocation).filter(CameraLocation.session_id == two_sessions[1]).one()
        loc.overall_error_mm = 0.25
    assert [r["session"] for r in client.get(url, params=params).json()["rows"]] == ["run 0", "run 1"]

    patched = client.patch(f"/api/v1/sessions/{two_sessions[0]}", json={"name": "renamed"})  # the app's own pool
    assert patched.status_code == 200, patched.text
    assert [r["session"] for r in client.get(url, params=params).json()["rows"]] == ["renamed", "run 1"]

    if _is_sqlite(client):  # a process of its own (a worker) commits
        path = client.app.state.engine.url.database
        subprocess.run([sys.executable, "-c", "import sqlite3, sys\nc = sqlite3.connect(sys.argv[1])\n"
                        "c.execute('UPDATE camera_location SET overall_error_mm = 0.1 WHERE session_id = ?', "
                        "(int(sys.argv[2]),))\nc.commit()", path, str(two_sessions[1])], check=True, timeout=60)
        rows = client.get(url, params=params).json()["rows"]
        assert [(r["session"], r["overall_error_mm"]) for r in rows] == [("run 1", 0.1), ("renamed", 0.2)]


def test_the_data_version_changes_with_every_other_connections_commit(tmp_path) -> None:
    path = tmp_path / "v.sqlite"
    writer = sqlite3.connect(path, isolation_level=None)
    writer.execute("CREATE TABLE t (x INTEGER)")
    engine = create_engine(f"sqlite:///{path}")
    versions = DataVersion(engine)
    try:
        seen = [versions.read()]
        assert seen[0] is not None and versions.read() == seen[0]  # asking changes nothing
        for x in range(3):
            writer.execute("INSERT INTO t VALUES (?)", (x,))
            seen.append(versions.read())
        assert len(set(seen)) == 4
        writer.execute("BEGIN")
        writer.execute("INSERT INTO t VALUES (9)")
        assert versions.read() == seen[-1]  # not committed yet
        writer.execute("COMMIT")
        assert versions.read() != seen[-1]
    finally:
        versions.close()
        writer.close()
        engine.dispose()
    assert versions.read() is None  # closed: unknown


@pytest.mark.parametrize("url", ["sqlite://", "sqlite:///:memory:", "postgresql+psycopg://u@localhost/db"])
def test_no_data_version_where_it_cannot_be_known(url: str) -> None:
    engine = create_engine(url)
    versions = DataVersion(engine)
    assert versions.read() is None
    memo = ResponseMemo(versions)
    memo.put("k", versions.read(), b"body")
    assert len(memo) == 0 and memo.get("k", None) is None


class _Fixed:
    """A stand-in DataVersion for the memo's own rules."""

    def read(self) -> int | None:
        return 1

    def close(self) -> None:
        pass


def test_the_memo_keeps_one_version_within_its_byte_budget() -> None:
    memo = ResponseMemo(_Fixed(), max_bytes=10)  # type: ignore[arg-type]
    assert memo.put("a", 5, b"aaaa").body == b"aaaa"
    memo.put("b", 5, b"bbbb")
    assert memo.get("a", 5) is not None  # now the most recently used
    memo.put("c", 5, b"cccc")  # 12 bytes: the least recently used goes
    assert memo.get("b", 5) is None and memo.get("a", 5) is not None and memo.get("c", 5) is not None
    assert memo.get("a", 6) is None  # a newer version: nothing kept is current
    memo.put("stale", 4, b"s")  # read before the kept version: not kept
    assert memo.get("stale", 4) is None and memo.get("a", 5) is not None
    memo.put("d", 6, b"dd")  # the data changed: the old version's answers go
    assert len(memo) == 1 and memo.get("d", 6) is not None and memo.get("a", 5) is None
    big = memo.put("e", 6, b"x" * 11)  # over the budget alone: answered, not kept
    assert big.body == b"x" * 11 and memo.get("e", 6) is None
