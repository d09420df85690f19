"""The import solves the joint model from its detections as soon as they are all in, beside the last locations'
own solves (`import_run._JointAhead`), and `apply_mode` takes that model instead of solving it again: the same
rows to the bit as solving it after the own solves; a model whose views the own solves did not use is dropped."""

from __future__ import annotations

import json
import shutil
import zipfile
from concurrent.futures import Future
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from sqlalchemy import inspect, text

from vantage.core.result import ViewResult
from vantage.services import import_run, importer
from vantage.services import intrinsics as intrinsics_svc
from vantage.settings import Settings
from vantage.store import migrate
from vantage.store.db import make_engine, make_session_factory


def _import_rows(root: Path, zip_path: Path) -> list[str]:
    """Import `zip_path` (1 worker) into a fresh SQLite database and data folder under `root`; every stored row
    but the job's (times left out)."""
    settings = Settings(data_dir=root, database_url=None, workers=1)
    settings.ensure_data_dir()
    migrate.upgrade(settings.resolved_database_url)
    engine = make_engine(settings.resolved_database_url)
    try:
        factory = make_session_factory(engine)
        upload = importer.new_upload_path(settings)
        shutil.copyfile(zip_path, upload)
        with factory() as db, db.begin():
            ticket = importer.start_import(db, settings, upload)
        importer.run_import(factory, settings, ticket, lambda *a, **k: None)
        rows = []
        with engine.connect() as conn:
            for table in sorted(inspect(engine).get_table_names()):
                if table in ("alembic_version", "job"):
                    continue
                for row in conn.execute(text(f'SELECT * FROM "{table}" ORDER BY 1')).mappings():
                    rows.append(f"{table} " + json.dumps({k: v for k, v in row.items() if not k.endswith("_at")},
                                                         sort_keys=True, default=str))
        return rows
    finally:
        engine.dispose()


def _with_mode(zip_path: Path, mode: str, dest: Path) -> Path:
    """A copy of `zip_path` whose session.json sets analysis.intrinsics to `mode`."""
    with zipfile.ZipFile(zip_path) as src, zipfile.ZipFile(dest, "w") as out:
        for info in src.infolist():
            data = src.read(info)
            if info.filename.rsplit("/", 1)[-1] == "session.json":
                m = json.loads(data)
                data = json.dumps({**m, "analysis": {**m.get("analysis", {}), "intrinsics": mode}}).encode()
            out.writestr(info, data)
    return dest


@pytest.mark.parametrize("mode", ["shared", "per_location"])
def test_the_joint_model_from_the_detections_gives_the_rows_of_solving_it_after(
        tmp_path, simulated, monkeypatch, mode: str) -> None:
    """In `shared` mode the model every location is posed under; in `per_location` the consistency check's
    reference (no jackknife). Each location's part of it is made as its last image is detected (beside the next
    location's detection), every one before the joint solve starts, not after the last detection."""
    _, zip_path = simulated(locations=2, stops=5)
    zip_path = _with_mode(zip_path, mode, tmp_path / "session.zip")
    calls = {"joint_model": 0, "joint_model_of": 0}
    joint_model, joint_model_of = intrinsics_svc.joint_model, intrinsics_svc.joint_model_of

    def counted(name: str, fn: Any) -> Any:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            calls[name] += 1
            return fn(*args, **kwargs)
        return wrapper

    monkeypatch.setattr(intrinsics_svc, "joint_model", counted("joint_model", joint_model))
    monkeypatch.setattr(intrinsics_svc, "joint_model_of", counted("joint_model_of", joint_model_of))
    events: list[str] = []
    views_of, start = import_run._JointAhead.views_of, import_run._JointAhead.start.__func__  # type: ignore[attr-defined]

    def made(loc_in: Any, *args: Any) -> Any:
        events.append(f"views {loc_in.label}")
        return views_of(loc_in, *args)

    def started(cls: Any, *args: Any, **kwargs: Any) -> Any:
        events.append("start")
        return start(cls, *args, **kwargs)

    monkeypatch.setattr(import_run._JointAhead, "views_of", staticmethod(made))
    monkeypatch.setattr(import_run._JointAhead, "start", classmethod(started))
    ahead = _import_rows(tmp_path / "ahead", zip_path)
    assert calls == {"joint_model": 0, "joint_model_of": 1}  # solved once, from the detections
    assert sorted(events[:-1]) == ["views LOC1", "views LOC2"] and events[-1] == "start", events

    monkeypatch.setattr(import_run._JointAhead, "start", classmethod(lambda cls, *a, **k: None))
    calls.update(joint_model=0, joint_model_of=0)
    after = _import_rows(tmp_path / "after", zip_path)
    assert calls == {"joint_model": 1, "joint_model_of": 1}  # apply_mode's own joint solve
    assert ahead == after
    assert any(r.startswith("calibration ") for r in ahead) and any(r.startswith("view ") for r in ahead)


def test_a_successful_import_never_cancels_the_joint_solve_it_started(tmp_path, simulated, monkeypatch) -> None:
    """The joint solve may still be queued behind the last own solve when those are in (one solve thread, or a
    job held between steps): cancelling it then made `model` raise CancelledError and failed the import."""
    _, zip_path = simulated(locations=2, stops=5)
    cancels: list[bool] = []
    start = import_run._JointAhead.start.__func__  # type: ignore[attr-defined]

    def recorded(cls: Any, *args: Any, **kwargs: Any) -> Any:
        ahead = start(cls, *args, **kwargs)
        assert ahead is not None
        cancel = ahead.future.cancel
        ahead.future.cancel = lambda: cancels.append(cancel()) or cancels[-1]
        return ahead

    monkeypatch.setattr(import_run._JointAhead, "start", classmethod(recorded))
    solved_after: list[Any] = []
    joint_model = intrinsics_svc.joint_model

    def counted(*args: Any, **kwargs: Any) -> Any:
        solved_after.append(args)
        return joint_model(*args, **kwargs)

    monkeypatch.setattr(intrinsics_svc, "joint_model", counted)
    assert any(r.startswith("calibration ") for r in _import_rows(tmp_path / "db", zip_path))
    assert cancels == [] and solved_after == []  # the model solved ahead is the one used


@pytest.mark.parametrize("case", ["another stop", "other corners", "another location", "the solve failed",
                                  "the solve was cancelled"])
def test_a_model_of_views_the_own_solves_did_not_use_is_dropped(case: str) -> None:
    corners = np.arange(8.0).reshape(4, 2)
    done: Future[Any] = Future()
    sentinel = object()
    if case == "the solve failed":
        done.set_exception(ValueError("no convergence"))
    elif case == "the solve was cancelled":
        done.cancel()
    else:
        done.set_result(sentinel)
    ahead = import_run._JointAhead({"A": [("s1", corners), ("s2", corners + 1)]}, done)

    def outcome(label: str, views: list[ViewResult]) -> Any:
        return SimpleNamespace(label=label, source="images", views=tuple(views))

    same = [ViewResult(stop="s1", corners_px=corners.copy()), ViewResult(stop="s2", corners_px=corners + 1),
            ViewResult(stop="s3", detected=False), ViewResult(stop="s4", excluded=True, corners_px=corners)]
    imported = SimpleNamespace(label="B", source="imported", views=(ViewResult(stop="s1"),))
    if case not in ("the solve failed", "the solve was cancelled"):
        assert ahead.model([outcome("A", same), imported]) is sentinel  # unused and imported views do not count
    changed = {
        "another stop": [outcome("A", [same[0], ViewResult(stop="s5", corners_px=corners + 1)])],
        "other corners": [outcome("A", [same[0], ViewResult(stop="s2", corners_px=corners + 2)])],
        "another location": [outcome("A", same), outcome("C", same[:1])],
        "the solve failed": [outcome("A", same)],
        "the solve was cancelled": [outcome("A", same)],
    }[case]
    assert ahead.model(changed) is None
