"""A job records every stage it passes (`Job.stages`), so a reader polling less often than the stages change
still sees each one: the upload page draws a line per stage from it (tests/test_walk_browser.py)."""

from __future__ import annotations

from sqlalchemy.orm import Session, sessionmaker

from vantage.jobs.progress import Progress, stage_of
from vantage.store.models import Job


def test_a_steps_stage_is_its_text_before_the_counter() -> None:
    assert stage_of("detecting the board: 21/48 images") == "detecting the board"
    assert stage_of("study (3/9)") == "study"
    assert stage_of("intrinsics: shared") == "intrinsics: shared"
    assert stage_of("storing") == "storing"


def test_every_stage_is_written_in_order_even_when_none_is_read_between(db_factory: sessionmaker[Session]) -> None:
    with db_factory() as db, db.begin():
        db.add(Job(id="a" * 32, kind="import"))
    progress = Progress(db_factory, "a" * 32, min_interval_s=3600.0)  # no write from the interval alone
    for step in ("detecting the board: 0/3 images", "detecting the board: 1/3 images",
                 "detecting the board: 3/3 images", "intrinsics: shared", "study (1/2)", "study (2/2)", "storing"):
        progress(0.5, step)
    with db_factory() as db:
        stages = db.get(Job, "a" * 32).stages
    assert [s["stage"] for s in stages] == ["detecting the board", "intrinsics: shared", "study", "storing"]
    # a change of stage is always written, so the last write saw the latest step of every earlier stage
    assert [s["step"] for s in stages] == ["detecting the board: 3/3 images", "intrinsics: shared", "study (2/2)",
                                           "storing"]
    assert all(s["seconds"] >= 0 for s in stages)


def test_a_stage_entered_again_continues_its_entry(db_factory: sessionmaker[Session]) -> None:
    with db_factory() as db, db.begin():
        db.add(Job(id="b" * 32, kind="resolve"))
    progress = Progress(db_factory, "b" * 32)
    for step in ("calibrating: 1/2", "hand-eye", "calibrating: 2/2", "storing"):
        progress(0.1, step)
    names = [s["stage"] for s in progress.stages()]
    assert names == ["calibrating", "hand-eye", "storing"]


def test_the_import_jobs_answer_lists_its_stages_in_order(imported_session) -> None:
    stages = imported_session.job["stages"]
    names = [s["stage"] for s in stages]
    assert names[:2] == ["unpacking the zip", "detecting the board"], names
    assert names.index("detecting the board") < names.index("intrinsics: shared"), names
    assert len(names) == len(set(names)), names
    assert all(isinstance(s["seconds"], float) and s["seconds"] >= 0 for s in stages), stages
