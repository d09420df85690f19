"""The ΔY spelling migration (d4e1a7c0b953): view.dy_mm ↔ view.delta_y_mm and the σ(ΔY) keys of
camera_location.uncertainty, both ways, every other key and every value kept; a session stored before it
reports again after it. This file names the old keys on purpose (it writes documents as older versions did)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from sqlalchemy import JSON, Integer, column, inspect, select, text
from sqlalchemy import table as sa_table

from tests.factories import make_synthetic_session
from vantage.settings import Settings
from vantage.store import migrate
from vantage.store.db import make_engine, make_session_factory
from vantage.store.models import CameraLocation, View

BEFORE = "f3a91c0d7b52"  # the revision whose ΔY was dy_mm / dY_*_sigma_mm in the store
OLD_KEYS = {"dY_mean_sigma_mm": "delta_y_mean_sigma_mm", "dY_sum_sigma_mm": "delta_y_sum_sigma_mm",
            "dY_intrinsics_sigma_mm": "delta_y_intrinsics_sigma_mm", "dY_views_sigma_mm": "delta_y_views_sigma_mm"}
SIGMA = {"delta_y_mean_sigma_mm": 0.125, "delta_y_sum_sigma_mm": 1.5, "delta_y_intrinsics_sigma_mm": 0.0625,
         "delta_y_views_sigma_mm": 0.09375, "n_views": 12, "method": "jackknife over 4 groups"}


def _uncertainty_rows(conn) -> dict[int, dict | None]:
    rows = conn.execute(text("SELECT id, CAST(uncertainty AS TEXT) FROM camera_location")).all()
    return {r[0]: None if r[1] is None else json.loads(r[1]) for r in rows}


def test_the_migration_renames_the_column_and_the_keys_both_ways(migrated: Settings, client) -> None:
    url = migrated.resolved_database_url
    engine = make_engine(url)
    factory = make_session_factory(engine)
    try:
        truth = make_synthetic_session(factory, migrated.data_dir)
        with factory() as db, db.begin():
            locs = db.scalars(select(CameraLocation).order_by(CameraLocation.id)).all()
            locs[0].uncertainty = {**SIGMA, "intrinsics_mode": "per_location"}
            locs[1].uncertainty = None
            ids = [loc.id for loc in locs]
        with factory() as db:
            views = {v.id: v.delta_y_mm for v in db.scalars(select(View))}
        assert any(d is not None for d in views.values())
        engine.dispose()

        migrate.downgrade(url, BEFORE)
        columns = {c["name"] for c in inspect(engine).get_columns("view")}
        assert "dy_mm" in columns and "delta_y_mm" not in columns
        with engine.connect() as conn:
            assert dict(conn.execute(text("SELECT id, dy_mm FROM view")).all()) == views
            docs = _uncertainty_rows(conn)
        old = {old: SIGMA[new] for old, new in OLD_KEYS.items()}
        assert docs[ids[0]] == {**old, "n_views": 12, "method": SIGMA["method"], "intrinsics_mode": "per_location"}
        assert list(docs[ids[0]])[:4] == list(OLD_KEYS)  # the keys keep their order
        assert docs[ids[1]] is None
        # a document as the previous version wrote it, on a location the test did not touch
        table = sa_table("camera_location", column("id", Integer), column("uncertainty", JSON))
        with engine.begin() as conn:
            conn.execute(table.update().where(table.c.id == ids[2])
                         .values(uncertainty={"dY_mean_sigma_mm": 0.5, "n_views": 3}))
        engine.dispose()

        migrate.upgrade(url)
        columns = {c["name"] for c in inspect(engine).get_columns("view")}
        assert "delta_y_mm" in columns and "dy_mm" not in columns
        with engine.connect() as conn:
            docs = _uncertainty_rows(conn)
        assert docs[ids[0]] == {**SIGMA, "intrinsics_mode": "per_location"}
        assert docs[ids[1]] is None and docs[ids[2]] == {"delta_y_mean_sigma_mm": 0.5, "n_views": 3}
        with factory() as db:
            assert {v.id: v.delta_y_mm for v in db.scalars(select(View))} == views
        engine.dispose()

        # the typed report (which refuses unknown keys) reads the migrated documents
        body = client.get(f"/api/v1/sessions/{truth.session_id}/report")
        assert body.status_code == 200, body.text
        by_id = {loc["id"]: loc for loc in body.json()["locations"]}
        assert by_id[ids[0]]["uncertainty"]["delta_y_mean_sigma_mm"] == 0.125
        assert by_id[ids[2]]["uncertainty"]["delta_y_mean_sigma_mm"] == 0.5
    finally:
        engine.dispose()


def test_a_document_holding_both_spellings_keeps_the_new_value() -> None:
    path = Path(__file__).parents[1] / "migrations" / "versions" / "20261223_d4e1a7c0b953_delta_y_spelling.py"
    spec = importlib.util.spec_from_file_location("delta_y_spelling", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    doc = {"dY_mean_sigma_mm": 1.0, "delta_y_mean_sigma_mm": 2.0, "n_views": 4}
    assert module.renamed_keys(doc, module.UNCERTAINTY_KEYS) == {"delta_y_mean_sigma_mm": 2.0, "n_views": 4}
    assert module.renamed_keys({"n_views": 4}, module.UNCERTAINTY_KEYS) == {"n_views": 4}
