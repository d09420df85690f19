"""What a use case needs of a job queue: `JobQueue`. The use cases (imports, extensions, re-solves, the
deletion of a session with a queued job) take one and never import an implementation: `JobRunner`
(`vantage.jobs.runner`, this process's threads) or the task queue (`vantage.jobs.contrib.procrastinate`).

A use case creates the job row in a transaction, calls `defer(db, job_id, upload)` in that same transaction
(the task queue inserts its task there: both commit or neither), commits, then calls `submit(job_id, fn)`
(the in-process runner starts `fn` on a thread; the task queue does nothing: a worker runs the job from its
row).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from sqlalchemy.orm import Session

from vantage.jobs.progress import JobFn
from vantage.store.models import Job


class JobQueue(Protocol):
    """Where a use case's jobs run."""

    #: Whether `submit` runs the job in this process (then the use case may hand it live observers).
    runs_here: bool

    def defer(self, db: Session, job_id: str, upload: Path | None) -> None:
        """Record job `job_id` on the queue in `db`'s transaction (the one that creates its row).
        `upload`: the job's zip in the staging folder (None: a job without one, a re-solve)."""

    def submit(self, job_id: str, fn: JobFn, on_failure: Callable[[], None] | None = None) -> Any:
        """After the commit: run `fn(progress)` for job `job_id` if this queue runs jobs here."""

    def cancel_queued(self, db: Session, job: Job) -> bool:
        """Take `job` off the queue, in `db`'s transaction, if no worker has it yet (then fail it as
        cancelled and return True); False when it is not waiting on this queue."""
