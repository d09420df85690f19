"""The import's detection workers are not left idle by a pause of the parent process: the pool keeps images in
its workers' pipe beyond one a worker (`detection_pool.QUEUED_TASKS`), and the full garbage collection that
Python would start itself somewhere in the import — in the serial tail, or stalling the pool's hand-off — runs
once while the workers detect (`import_run.COLLECT_DURING_DETECTION`); with one worker it is left to Python."""

from __future__ import annotations

import concurrent.futures.process
import gc
import shutil
from typing import Any

import pytest

from vantage.services import analysis, detection_pool, importer
from vantage.settings import Settings
from vantage.store import migrate
from vantage.store.db import make_engine, make_session_factory


def test_the_pool_keeps_images_queued_beyond_one_a_worker() -> None:
    pool = detection_pool.pool(2)
    assert detection_pool.QUEUED_TASKS >= 16
    assert pool._call_queue._maxsize == 2 + detection_pool.QUEUED_TASKS  # type: ignore[attr-defined]
    # the module constant it is made with is concurrent.futures' own again for every other executor
    assert concurrent.futures.process.EXTRA_QUEUED_CALLS == 1


@pytest.mark.parametrize(("workers", "collections"), [(2, 1), (1, 0)])
def test_an_import_on_workers_collects_garbage_while_they_detect(
        tmp_path, simulated, monkeypatch, workers: int, collections: int) -> None:
    _, zip_path = simulated(locations=2, stops=5)
    settings = Settings(data_dir=tmp_path / "data", database_url=None, workers=workers)
    settings.ensure_data_dir()
    migrate.upgrade(settings.resolved_database_url)
    detecting = False
    during: list[tuple[Any, ...]] = []
    detect_many, collect = analysis.detect_many, gc.collect

    def watched(*args: Any, **kwargs: Any) -> Any:
        nonlocal detecting
        detecting = True
        try:
            return detect_many(*args, **kwargs)
        finally:
            detecting = False

    def counted(*args: Any) -> int:
        if detecting:
            during.append(args)
        return collect(*args)

    monkeypatch.setattr(analysis, "detect_many", watched)
    monkeypatch.setattr(gc, "collect", counted)
    engine = make_engine(settings.resolved_database_url)
    try:
        factory = make_session_factory(engine)
        upload = importer.new_upload_path(settings)
        shutil.copyfile(zip_path, upload)
        with factory() as db, db.begin():
            ticket = importer.start_import(db, settings, upload)
        importer.run_import(factory, settings, ticket, lambda *a, **k: None)
    finally:
        engine.dispose()
    assert len(during) == collections
    assert all(args in ((), (2,)) for args in during)  # a full collection
