"""Corner and residual arrays in binary columns: exact round trips, NaN/inf kept, the migration both ways."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from sqlalchemy import LargeBinary, select, text, type_coerce

from tests.factories import make_synthetic_session
from vantage.settings import Settings
from vantage.store import migrate
from vantage.store.arrays import points_from_blob, points_to_blob
from vantage.store.db import make_engine, make_session_factory
from vantage.store.models import View
from vantage_viewer.reader import read_session

BEFORE_BINARY = "2858de4fbcfa"  # the revision whose view.corners_px / residuals_px were JSON


def test_blob_round_trip_is_exact_and_little_endian() -> None:
    pts = np.random.default_rng(1).normal(0, 500, (88, 2))
    blob = points_to_blob(pts)
    assert len(blob) == 88 * 16
    assert blob[:8] == np.float64(pts[0, 0]).astype("<f8").tobytes()
    assert np.array_equal(points_from_blob(blob), pts)
    assert points_from_blob(points_to_blob(pts.tolist())).tolist() == pts.tolist()
    assert points_from_blob(points_to_blob([])).shape == (0, 2)


@pytest.mark.parametrize("bad", [[1.0, 2.0, 3.0], [[1.0, 2.0, 3.0]], np.zeros((2, 2, 2))])
def test_blob_refuses_what_is_not_n_by_2(bad: object) -> None:
    with pytest.raises(ValueError, match="N×2"):
        points_to_blob(bad)


def _first_view_id(factory) -> int:
    with factory() as db:
        return db.scalars(select(View.id).order_by(View.id).limit(1)).one()


def test_orm_round_trip_keeps_lists_nan_and_inf(migrated: Settings, db_factory) -> None:
    make_synthetic_session(db_factory, migrated.data_dir)
    vid = _first_view_id(db_factory)
    odd = [[1.5, math.nan], [math.inf, -math.inf], [0.1 + 0.2, -0.0]]
    with db_factory() as db, db.begin():
        v = db.get(View, vid)
        v.corners_px, v.residuals_px = odd, np.array(odd)  # a list or an array may be assigned
    with db_factory() as db:
        v = db.get(View, vid)
        for stored in (v.corners_px, v.residuals_px):
            assert isinstance(stored, list) and isinstance(stored[0], list)
            assert stored[0][0] == 1.5 and math.isnan(stored[0][1])
            assert stored[1] == [math.inf, -math.inf] and stored[2][0] == 0.1 + 0.2
            assert math.copysign(1.0, stored[2][1]) == -1.0  # the exact bits, sign of zero included
        raw = db.scalar(select(type_coerce(View.corners_px, LargeBinary)).where(View.id == vid))
        assert bytes(raw) == np.array(odd, "<f8").tobytes()


def test_reader_gets_the_stored_arrays(migrated: Settings) -> None:
    engine = make_engine(migrated.resolved_database_url)
    factory = make_session_factory(engine)
    try:
        truth = make_synthetic_session(factory, migrated.data_dir)
        with factory() as db:
            rows = {(v.location.label, v.stop_id): v for v in db.scalars(select(View))}
            session = read_session(db, truth.session_id, migrated.data_dir)
            for loc in session.locations:
                for vd in loc.views:
                    row = rows[(loc.label, vd.stop)]
                    assert vd.corners_px.shape == (len(row.corners_px), 2)
                    assert np.array_equal(vd.corners_px, np.array(row.corners_px))
                    assert np.array_equal(vd.residuals_px, np.array(row.residuals_px))
    finally:
        engine.dispose()


def test_migration_converts_existing_rows_both_ways(migrated: Settings) -> None:
    """Rows written as binary go back to the same JSON lists on downgrade and come back bit for bit; on SQLite
    (whose JSON text could hold them) a NaN and an inf survive both conversions."""
    url = migrated.resolved_database_url
    engine = make_engine(url)
    factory = make_session_factory(engine)
    try:
        make_synthetic_session(factory, migrated.data_dir)
        vid = _first_view_id(factory)
        sqlite = engine.dialect.name == "sqlite"
        if sqlite:
            with factory() as db, db.begin():
                v = db.get(View, vid)
                v.residuals_px = [[math.nan, 1.0], [math.inf, 2.0], *v.residuals_px[2:]]
        with factory() as db:
            before = {v.id: (v.corners_px, v.residuals_px) for v in db.scalars(select(View))}
        engine.dispose()
        migrate.downgrade(url, BEFORE_BINARY)
        with engine.connect() as conn:
            rows = conn.execute(text("SELECT id, CAST(corners_px AS TEXT), CAST(residuals_px AS TEXT) FROM view")).all()
        assert len(rows) == len(before)
        for vid_, corners, residuals in rows:
            assert json.loads(corners) == before[vid_][0]
            got = json.loads(residuals)  # Python's json reads the NaN/Infinity tokens the JSON column wrote
            assert np.array_equal(np.array(got), np.array(before[vid_][1]), equal_nan=True)
        if sqlite:
            assert dict((r[0], r[2]) for r in rows)[vid].startswith("[[NaN, 1.0], [Infinity, 2.0]")
        engine.dispose()
        migrate.upgrade(url)
        with factory() as db:
            after = {v.id: (v.corners_px, v.residuals_px) for v in db.scalars(select(View))}
        assert after.keys() == before.keys()
        for k, (corners, residuals) in after.items():
            assert corners == before[k][0]
            assert np.array_equal(np.array(residuals), np.array(before[k][1]), equal_nan=True)
    finally:
        engine.dispose()
