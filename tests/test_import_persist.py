"""The import's storing step: every location's files in one lookup and one insert, numbered as one
`store_files` call per location would number them, and the rows in one flush — no SELECT of a new location's
children (an autoflush makes the location persistent, and each relationship read after it a query)."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import cv2
import numpy as np
from sqlalchemy import event, select

from vantage.services import import_run, importer
from vantage.services.import_persist import store_file_groups, store_files
from vantage.store.files import ImageStore
from vantage.store.models import Image


def _images(folder: Path, values: list[int]) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, v in enumerate(values):
        path = folder / f"{k:02d}.png"
        cv2.imwrite(str(path), np.full((8, 8), v, np.uint8))
        paths.append(path)
    return paths


def _order(ids: dict[Path, int]) -> list[list[str]]:
    """The paths (by name under their folder) grouped by row id, in the order of the ids."""
    by_id: dict[int, list[str]] = {}
    for p, i in ids.items():
        by_id.setdefault(i, []).append(f"{p.parent.name}/{p.name}")
    return [sorted(by_id[i]) for i in sorted(by_id)]


def test_groups_are_numbered_as_one_store_files_call_per_group(db_factory, migrated, tmp_path) -> None:
    """Three groups (a content twice in one group, a content in two groups, one content stored before) get the
    ids, in order, that three `store_files` calls give, and the same rows."""
    known = _images(tmp_path / "known", [200])
    groups = [_images(tmp_path / "a", [30, 10, 30, 20]), _images(tmp_path / "b", [50, 20, 40]),
              _images(tmp_path / "c", [200, 60])]
    sizes = {p: (8, 8) for g in groups for p in g}
    orders = []
    for batched in (False, True):
        store = ImageStore(migrated.data_dir / ("one" if batched else "each"))
        db = db_factory()
        try:
            store_files(store, db, known, {})
            ids = store_file_groups(store, db, groups, sizes) if batched else {
                p: i for g in groups for p, i in store_files(store, db, list(g), sizes).items()}
            orders.append(_order(ids))
            orders.append(db.execute(select(Image.sha256, Image.width, Image.path).order_by(Image.id)).all())
        finally:
            db.rollback()
            db.close()
    each, each_rows, one, one_rows = orders
    assert one == each and one_rows == each_rows
    assert len(each) == 7 and ["a/00.png", "a/02.png"] in each and ["a/03.png", "b/01.png"] in each
    assert each[0] == ["c/00.png"]  # the content stored before keeps its row


def test_storing_an_import_selects_no_row_of_a_new_location(db_factory, migrated, simulated, monkeypatch) -> None:
    """`persist_plan` of 2 locations looks the images up once (and once more for the new ids),
    inserts them in one statement of one row's parameters executed for every row (not a VALUES list compiled
    anew for each count of files), and never reads back a view, calibration, registration or hand-eye row."""
    _, zip_path = simulated(locations=2, stops=5)
    statements: list[str] = []
    image_binds: list[int] = []
    storing = {"on": False}

    def record(conn, cursor, statement, parameters, context, executemany) -> None:
        if storing["on"]:
            statements.append(" ".join(statement.split()))
            if statements[-1].startswith("INSERT INTO image "):
                image_binds.append(len(context.compiled.binds))

    persist = import_run.persist_plan

    def counted(*args, **kwargs):
        storing["on"] = True
        try:
            return persist(*args, **kwargs)
        finally:
            storing["on"] = False

    monkeypatch.setattr(import_run, "persist_plan", counted)
    engine = db_factory.kw["bind"]
    event.listen(engine, "before_cursor_execute", record)
    try:
        upload = importer.new_upload_path(migrated)
        shutil.copyfile(zip_path, upload)
        with db_factory() as db, db.begin():
            ticket = importer.start_import(db, migrated, upload)
        importer.run_import(db_factory, migrated, ticket, lambda *a, **k: None)
    finally:
        event.remove(engine, "before_cursor_execute", record)
    selects = [s for s in statements if s.startswith("SELECT")]
    read = {m for s in selects for m in re.findall(r"\bFROM (\w+)", s)}
    assert not read & {"view", "calibration", "registration", "burst_frame", "hand_eye", "averaging_trial"}, selects
    assert sum(s.startswith("INSERT INTO image ") for s in statements) == 1
    assert image_binds == [7]  # sha256, size, path, media type, width, height, created_at: one row's
    assert sum("FROM image" in s for s in selects) == 2
    with db_factory() as db:
        assert len(db.scalars(select(Image)).all()) == 2 * 5
