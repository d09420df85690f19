"""The placements page read on the driver's cursor and serialised without per-row models: the same rows and the
same bytes as SQLAlchemy's execution and `PlacementPage`'s JSON, for every filter, sort and page."""

from __future__ import annotations

import itertools
import sqlite3
from datetime import UTC, datetime

import pytest
from sqlalchemy import create_engine, select
from sqlalchemy.exc import OperationalError

from tests.test_placements import placements_seed, seeded  # noqa: F401 (fixtures)
from vantage.api.schemas import PlacementPage
from vantage.services import placements as pl
from vantage.store.driver_select import DriverSelect
from vantage.store.models import BoardSpec, Camera, CameraLocation, Session, SessionStatus

#: Filters of every kind (each a different statement shape), with the API's names.
FILTERS: list[dict[str, object]] = [
    {}, {"board": "11x8"}, {"board": "9x6@25", "max_error_mm": 2.0}, {"camera": "basler"}, {"q": "thermal"},
    {"date_from": "2026-03-01", "date_to": "2026-09-30"}, {"max_abs_delta_y_mm": 40, "min_abs_delta_y_mm": 5},
    {"image_filter": "median"}, {"board_type": "chessboard", "max_error_mm": 3.0}, {"q": "ünï"},
]


@pytest.fixture
def awkward(seeded, db_factory) -> None:  # noqa: F811
    """One more ready session whose values test the serialiser: text needing escapes, a whole-second time,
    tiny, huge, negative-zero and infinite figures, NULLs."""
    with db_factory() as db, db.begin():
        s = Session(name='ünï "quoted" \\ back\nline\x01', notes="tab\there", status=SessionStatus.READY,
                    board_spec=BoardSpec(cols=11, rows=8, square_mm=15.0), camera=Camera(name="Basler ✓"),
                    created_at=datetime(2026, 6, 1, 12, 0, 0, tzinfo=UTC))
        for k, (d, dy, err) in enumerate(((1e-7, -0.0, 1e16), (float("inf"), 1 / 3, None), (0.1 + 0.2, None, 5e-324))):
            s.locations.append(CameraLocation(label=f"LOC{k + 1}</b>", d_mm=d, delta_y_mean_mm=dy, overall_error_mm=err,
                                              is_reference=k == 0, best_filter="median×8" if k else None))
        db.add(s)


def _core_rows(monkeypatch: pytest.MonkeyPatch, db, flt, *args) -> tuple[int, list]:
    """`query_placements` run through SQLAlchemy's execution only (the driver path switched off)."""
    with monkeypatch.context() as m:
        m.setattr(pl, "driver_statements", lambda *_: (None, None, None, None))
        return pl.query_placements(db, flt, *args)


def _filter(client, params: dict[str, object]) -> pl.PlacementFilter:
    """The PlacementFilter the API builds from `params` (through the route's own dependency)."""
    from vantage.api.routes.placements import _when

    return pl.PlacementFilter(
        camera=params.get("camera"), board=params.get("board"),  # type: ignore[arg-type]
        date_from=_when("date_from", params.get("date_from"), False),  # type: ignore[arg-type]
        date_to=_when("date_to", params.get("date_to"), True),  # type: ignore[arg-type]
        max_error_mm=params.get("max_error_mm"), min_abs_delta_y_mm=params.get("min_abs_delta_y_mm"),  # type: ignore[arg-type]
        max_abs_delta_y_mm=params.get("max_abs_delta_y_mm"), text=params.get("q"),  # type: ignore[arg-type]
        image_filter=params.get("image_filter"), board_type=params.get("board_type"))  # type: ignore[arg-type]


def test_every_page_is_the_bytes_of_the_validated_model(client, awkward, db_factory, monkeypatch) -> None:
    """Against the code before: rows through SQLAlchemy, validated into `PlacementPage`, its JSON. Covers counted
    and short pages, a page past the end, the hidden importing session (the count that excludes it), every sort."""
    url = client.app.url_path_for("list_placements")
    pages = [(params, "date", True, page) for params in FILTERS for page in ((0, 50), (7, 3), (290, 20), (10_000, 5))]
    pages += [(params, sort, desc, (7, 3)) for params in FILTERS[:3] for sort in pl.SORT_KEYS for desc in (True, False)]
    for params, sort, desc, (offset, limit) in pages:  # every filter on four pages; every sort on three filters
        body = client.get(url, params={**params, "sort": sort, "desc": str(desc).lower(), "offset": offset,
                                       "limit": limit}).content
        with db_factory() as db:
            total, rows = _core_rows(monkeypatch, db, _filter(client, params), sort, desc, offset, limit)
        expected = PlacementPage.model_validate({"total": total, "offset": offset, "limit": limit, "rows": rows},
                                                from_attributes=True).model_dump_json().encode()
        assert body == expected, (params, sort, desc, offset, limit)
    assert b'"d_mm":null' in client.get(url, params={"q": "ünï"}).content  # +inf, as the model writes it


def test_driver_rows_equal_sqlalchemys(client, awkward, db_factory, monkeypatch) -> None:
    """The same values and types, row by row, for every filter and for the CSV's unpaged read."""
    with db_factory() as db:
        for params, limit in itertools.product(FILTERS, (50, None)):
            flt = _filter(client, params)
            got = pl.query_placements(db, flt, "date", True, 0, limit)
            want = _core_rows(monkeypatch, db, flt, "date", True, 0, limit)
            assert got == want
            assert [[type(v) for v in r] for r in got[1]] == [[type(v) for v in r] for r in want[1]]
        assert any(r.created_at == datetime(2026, 6, 1, 12, tzinfo=UTC) and r.created_at.tzinfo is UTC
                   for r in pl.query_placements(db, pl.PlacementFilter(text="ünï"))[1])


def test_the_driver_path_is_taken_on_sqlite_only_and_not_for_expanding_lists(client) -> None:
    engine = client.app.state.engine
    page = select(CameraLocation.id, Session.created_at).join(Session).where(Session.status == SessionStatus.READY)
    driver = DriverSelect.of(page, engine.dialect)
    if engine.dialect.name != "sqlite":
        assert driver is None
        return
    assert driver is not None and driver.names == ("status_1",) and driver.parameters({}) == ["ready"]
    assert DriverSelect.of(page.where(Session.id.in_([1, 2])), engine.dialect) is None  # expanding IN
    assert DriverSelect.of(page, create_engine("postgresql+psycopg://").dialect) is None


def test_a_driver_error_is_sqlalchemys(tmp_path) -> None:
    """As `Connection.execute` raises it, so the API's handlers answer it (a locked database: 503, not 500)."""
    engine = create_engine(f"sqlite:///{tmp_path / 'empty.db'}")  # no tables
    driver = DriverSelect.of(select(CameraLocation.id).where(CameraLocation.d_mm > 0), engine.dialect)
    assert driver is not None
    with engine.connect() as conn, pytest.raises(OperationalError, match="no such table: camera_location"):
        driver.all(conn, {"d_mm_1": 1.0})
    engine.dispose()


def test_a_short_new_page_is_read_on_the_event_loop_and_others_in_a_thread(client, awkward, monkeypatch) -> None:
    """A page of ≤ 100 rows whose SQL stays within the step budget costs no thread hop, its count leaving out the
    session still importing by a list of parameters; a page over the budget, or longer, or with more importing
    sessions than that list holds, is read in the thread pool — the same bytes either way (and on PostgreSQL
    always there)."""
    from vantage.api.response_memo import ResponseMemo
    from vantage.api.routes import placements as route
    from vantage.store.data_version import DataVersion
    from vantage.store.driver_select import BoundedReads

    hops: list[str] = []
    run_in_threadpool = route.run_in_threadpool

    async def counted(fn, *args):  # type: ignore[no-untyped-def]
        hops.append(fn.__name__)
        return await run_in_threadpool(fn, *args)

    monkeypatch.setattr(route, "run_in_threadpool", counted)
    url = client.app.url_path_for("list_placements")
    sqlite = client.app.state.engine.dialect.name == "sqlite"
    on_loop = client.get(url, params={"board": "11x8", "limit": 2}).content  # counted without a hidden session
    assert hops == ([] if sqlite else ["_page_json"])
    with monkeypatch.context() as m:  # more sessions importing than the bounded count lists: read in a thread
        m.setattr(pl, "MAX_LISTED_HIDDEN", 0)
        client.get(url, params={"board": "11x8", "limit": 3})
    assert hops[-1:] == ["_page_json"]
    hops.clear()
    client.get(url, params={"board": "11x8", "limit": 101})
    assert hops[-1:] == ["_page_json"]
    hops.clear()
    state = client.app.state
    kept = state.bounded_reads, state.placement_pages
    state.bounded_reads = BoundedReads(state.engine, max_steps=1)  # every read over its budget
    state.placement_pages = ResponseMemo(DataVersion(state.engine))  # nothing kept yet: the page is read again
    try:
        in_thread = client.get(url, params={"board": "11x8", "limit": 2}).content
    finally:
        state.bounded_reads.close()
        state.placement_pages.close()
        state.bounded_reads, state.placement_pages = kept
    assert hops == ["_page_json"] and in_thread == on_loop


def test_bounded_reads_answer_nothing_over_budget_busy_or_failing_and_hold_no_snapshot(tmp_path) -> None:
    from vantage.store.driver_select import STEP_CHECK, BoundedReads

    path = tmp_path / "b.db"  # a rollback-journal database: a writer's exclusive lock keeps readers out
    writer = sqlite3.connect(path, isolation_level=None)
    writer.execute("CREATE TABLE t (x INTEGER)")
    with writer:  # one transaction
        writer.execute("BEGIN")
        writer.executemany("INSERT INTO t VALUES (?)", [(i,) for i in range(20_000)])
    engine = create_engine(f"sqlite:///{path}")
    reads = BoundedReads(engine, max_steps=10 * STEP_CHECK)
    conn = reads._conn
    assert conn is not None
    try:
        assert reads.run(lambda c: c.execute("SELECT count(*) FROM t WHERE x < 5").fetchone()) is None  # 20 000 rows
        assert reads.run(lambda c: c.execute("SELECT x FROM t WHERE rowid = 7").fetchone()) == (6,)
        assert reads.run(lambda c: None) is None  # the read itself declines
        assert not conn.in_transaction
        writer.execute("BEGIN EXCLUSIVE")
        assert reads.run(lambda c: c.execute("SELECT x FROM t WHERE rowid = 7").fetchone()) is None  # busy: no wait
        writer.execute("ROLLBACK")
        with pytest.raises(ZeroDivisionError):  # not a database error: raised, the transaction still ended
            reads.run(lambda c: (c.execute("SELECT 1").fetchone(), 1 / 0))
        assert not conn.in_transaction
        with pytest.raises(sqlite3.OperationalError, match="readonly"):  # the connection never writes
            conn.execute("INSERT INTO t VALUES (1)")
    finally:
        reads.close()
        writer.close()
        engine.dispose()
    assert reads.run(lambda c: 1) is None  # closed
    assert BoundedReads(create_engine("sqlite://")).run(lambda c: 1) is None  # no file: nothing bounded


def test_the_driver_reads_a_stored_utc_time_as_sqlalchemy_does() -> None:
    """`UTCDateTime` on SQLite: the one-parse reader equals SQLAlchemy's processor (fromisoformat, then UTC for a
    naive value) on the text SQLAlchemy writes, and hands everything else to it: text with an offset of its own,
    a date alone, NULL, non-text, and text no parse takes (raised as SQLAlchemy raises it)."""
    from vantage.store.driver_select import _result_processor, _utc_datetime_reader
    from vantage.store.model_base import UTCDateTime

    dialect = create_engine("sqlite://").dialect
    general = UTCDateTime().dialect_impl(dialect).result_processor(dialect, None)
    assert general is not None
    fast = _result_processor(UTCDateTime(), dialect)
    assert fast is not None and fast is not general
    calls: list[object] = []
    counted = _utc_datetime_reader(lambda v: (calls.append(v), general(v))[1])
    written = [datetime(2026, 11, 30, 12, 34, 56, 123456, tzinfo=UTC), datetime(2026, 6, 1, 12, tzinfo=UTC),
               datetime(1, 1, 1, tzinfo=UTC), datetime(9999, 12, 31, 23, 59, 59, 999999, tzinfo=UTC)]
    processor = UTCDateTime().dialect_impl(dialect).bind_processor(dialect)
    assert processor is not None
    stored = [processor(d) for d in written]
    assert stored[1] == "2026-06-01 12:00:00.000000"  # SQLAlchemy's form: every digit, a space, no offset
    for text, want in zip(stored, written, strict=True):
        got = fast(text)
        assert got == want == general(text) and got.tzinfo is UTC and type(got) is datetime
    assert counted(stored[0]) == written[0] and calls == []  # its own form: one parse, no fallback
    others = ["2026-11-30 12:34:56.123456+02:00", "2026-11-30T10:34:56.123456", "2026-11-30T10:34:56Z",
              "2026-11-30", "2026-11-30 12:34", "2026-11-30 12:34:56.12345Z", None, 7]
    for value in others[:-1]:
        got, want = counted(value), general(value)
        assert got == want and (got is None or got.tzinfo is UTC), value
    assert calls == others[:-1]
    with pytest.raises(TypeError):  # not text: as SQLAlchemy's own processor raises
        fast(7)
    with pytest.raises(ValueError):
        fast("30/11/2026")
