"""Cancelling a job: a request marks the job's row (`request_cancel`), the job sees the mark at its next stage
boundary (its progress callback, `jobs.progress.Progress`, reads the row at each step) and raises
`JobCancelled`; the job's transaction never commits and its staged files are removed as on any failure, so a
cancelled job leaves nothing behind. It ends `failed`, with `CANCELLED_STEP` as its step and the reason as
its error.

The mark is a key of the job's params (no column): any process running the job (this server's runner, a
`vantage worker` on another machine) reads it from the row.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from sqlalchemy.orm import Session, sessionmaker

from vantage.errors import VantageError
from vantage.jobs.active import ACTIVE
from vantage.store.models import Job, JobStatus, utcnow

#: `Job.params[CANCEL_KEY]`: when (ISO 8601, UTC) and why the job was asked to stop.
CANCEL_KEY = "cancel_requested"
#: The step a cancelled job ends with.
CANCELLED_STEP = "cancelled"
#: The reason of a cancellation asked for over the API or the CLI.
BY_USER = "cancelled by the user"


class JobCancelled(VantageError):
    """A job was asked to stop (the message says by whom); raised at its next stage boundary."""


def cancel_reason(job: Job) -> str | None:
    """Why `job` was asked to stop, or None when it was not."""
    mark = (job.params or {}).get(CANCEL_KEY)
    if not mark:
        return None
    return str(mark.get("reason", BY_USER)) if isinstance(mark, dict) else BY_USER


def request_cancel(db: Session, job_id: str, reason: str = BY_USER) -> Job | None:
    """Mark job `job_id` (row locked in `db`'s transaction, which the caller commits) as asked to stop.

    Returns the job, or None when there is no such job. A job that has already ended is returned unchanged
    (there is nothing to stop); a second request keeps the first one's time and reason."""
    job = db.get(Job, job_id, with_for_update=True, populate_existing=True)
    if job is None or job.status not in ACTIVE or cancel_reason(job) is not None:
        return job
    job.params = {**(job.params or {}), CANCEL_KEY: {"at": utcnow().isoformat(), "reason": reason}}
    db.flush()
    return job


def mark_cancelled(job: Job, reason: str) -> None:
    """End `job` (an ORM row in the caller's transaction) as cancelled: failed, its step and error saying so."""
    job.status, job.step, job.error, job.finished_at = JobStatus.FAILED, CANCELLED_STEP, reason, utcnow()


def wait_stopped(factory: sessionmaker[Session], job_id: str, timeout_s: float, poll_s: float = 0.1,
                 sleep: Callable[[float], None] = time.sleep) -> Job | None:
    """Poll job `job_id` (every `poll_s` seconds, at most `timeout_s` seconds) until it is neither queued nor
    running. Returns the ended job (detached), or None when it still runs at the deadline or does not exist."""
    deadline = time.monotonic() + timeout_s
    while True:
        with factory() as db:
            job = db.get(Job, job_id)
            if job is None:
                return None
            if job.status not in ACTIVE:
                db.expunge(job)
                return job
        if time.monotonic() >= deadline:
            return None
        sleep(min(poll_s, max(deadline - time.monotonic(), 0.0)))
