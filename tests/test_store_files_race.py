"""Two imports storing the same files at once (two jobs, VANTAGE_JOBS=2): both find no image row, both insert
it; the second must reuse the first's row, not fail on the unique SHA-256 (a CI run on PostgreSQL failed so)."""

from __future__ import annotations

import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
from sqlalchemy import func, select, text

from tests.conftest import TEST_DATABASE_URL
from vantage.services.import_persist import store_files
from vantage.store.files import ImageStore
from vantage.store.models import Image


def _images(folder: Path, n: int) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(n):
        path = folder / f"{k:02d}.png"
        cv2.imwrite(str(path), np.full((8, 8), 10 * k + 1, np.uint8))
        paths.append(path)
    return paths


def test_a_second_storer_of_known_files_reuses_their_rows(db_factory, migrated, tmp_path) -> None:
    store = ImageStore(migrated.data_dir)
    paths = _images(tmp_path / "up", 3)
    with db_factory() as db, db.begin():
        first = store_files(store, db, paths, {})
    with db_factory() as db, db.begin():
        again = store_files(store, db, paths + _images(tmp_path / "more", 4)[3:], {})
        assert {again[p] for p in paths} == {first[p] for p in paths}
        assert db.scalar(select(func.count()).select_from(Image)) == 4


@pytest.mark.skipif(TEST_DATABASE_URL is None, reason="SQLite lets one writer at a time: the second import "
                    "waits for the first's whole transaction and then finds its rows in the lookup")
def test_two_imports_storing_the_same_files_at_once_share_the_rows(db_factory, migrated, tmp_path) -> None:
    store = ImageStore(migrated.data_dir)
    paths = _images(tmp_path / "up", 3)
    result: dict[str, object] = {}

    def second() -> None:
        try:
            with db_factory() as db, db.begin():
                result["ids"] = store_files(store, db, paths, {})
        except Exception as exc:  # reported by the assertion below
            result["error"] = exc

    with db_factory() as db, db.begin():
        first = store_files(store, db, paths, {})  # inserted, not committed: the second lookup sees nothing
        thread = threading.Thread(target=second)
        thread.start()
        with db_factory() as watch:  # the condition: the second insert waits on the first's row lock
            while thread.is_alive() and not watch.scalar(text(
                    "SELECT count(*) FROM pg_stat_activity WHERE wait_event_type = 'Lock'")):
                watch.rollback()
    thread.join()
    assert "error" not in result, result.get("error")
    assert result["ids"] == first
    with db_factory() as db:
        assert db.scalar(select(func.count()).select_from(Image)) == 3
