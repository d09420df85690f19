"""What a job's progress costs the database: a step whose counter alone moved ("detecting the board: 2/3
images") waits for the write interval — a job wrote one commit per image before — while a new stage is written
at once; on PostgreSQL each progress write commits without waiting for its WAL flush."""

from __future__ import annotations

from sqlalchemy import event
from sqlalchemy.orm import Session, sessionmaker

from vantage.jobs.progress import Progress
from vantage.store.models import Job


def _step(db_factory: sessionmaker[Session], job_id: str) -> str | None:
    with db_factory() as db:
        job = db.get(Job, job_id)
        assert job is not None
        return job.step


def test_a_counter_waits_for_the_interval_and_a_new_stage_is_written_at_once(
        db_factory: sessionmaker[Session]) -> None:
    job_id = "c" * 32
    with db_factory() as db, db.begin():
        db.add(Job(id=job_id, kind="import"))
    statements: list[str] = []
    engine = db_factory.kw["bind"]

    def record(conn, cursor, statement, parameters, context, executemany) -> None:  # type: ignore[no-untyped-def]
        statements.append(" ".join(statement.split()))

    event.listen(engine, "before_cursor_execute", record)
    try:
        progress = Progress(db_factory, job_id, min_interval_s=3600.0)  # no write from the interval alone
        progress(0.1, "detecting the board: 0/3 images")
        assert _step(db_factory, job_id) == "detecting the board: 0/3 images"
        writes = sum(s.startswith("UPDATE job") for s in statements)
        for k in (1, 2, 3):
            progress(0.1 + 0.1 * k, f"detecting the board: {k}/3 images")
        assert sum(s.startswith("UPDATE job") for s in statements) == writes  # no write for the counter
        assert _step(db_factory, job_id) == "detecting the board: 0/3 images"
        progress(0.5, "intrinsics: shared")
        assert _step(db_factory, job_id) == "intrinsics: shared"
        with db_factory() as db:
            job = db.get(Job, job_id)
            assert job is not None and job.stages is not None
            # the counter's last text is in the record of its stage all the same
            assert [s["step"] for s in job.stages] == ["detecting the board: 3/3 images", "intrinsics: shared"]
            assert job.progress == 0.5
        progress(0.6, "intrinsics: shared", force=True)
    finally:
        event.remove(engine, "before_cursor_execute", record)
    updates = [i for i, s in enumerate(statements) if s.startswith("UPDATE job")]
    assert len(updates) == 3
    asynchronous = [i for i, s in enumerate(statements) if s == "SET LOCAL synchronous_commit TO OFF"]
    if engine.dialect.name == "postgresql":  # each write's own transaction, before its first statement
        assert len(asynchronous) == 3 and all(a < u for a, u in zip(asynchronous, updates, strict=True))
    else:
        assert asynchronous == []
