"""The active-job check: a queued or running job owns its session, so nothing else may change the session's
rows meanwhile; jobs a stopped process left behind are failed when the server starts."""

from __future__ import annotations

import os
import socket
from collections.abc import Callable

from sqlalchemy import select
from sqlalchemy.orm import Session

from vantage.errors import ConflictError
from vantage.store.models import Job, JobStatus, utcnow

#: `Job.params["queue"]` of a job on the task queue (`VANTAGE_QUEUE=procrastinate`, `vantage.jobs.contrib`).
QUEUE_KIND = "procrastinate"
INTERRUPTED = "interrupted: the server stopped while this job was running; upload the session again"


#: A job in one of these states owns its session: nothing else may change the session's rows meanwhile.
ACTIVE = (JobStatus.QUEUED, JobStatus.RUNNING)


def active_job(db: Session, session_id: int | None = None) -> Job | None:
    """The oldest queued or running job of session `session_id` (None: of any session), or None."""
    q = select(Job).where(Job.status.in_(ACTIVE))
    if session_id is not None:
        q = q.where(Job.session_id == session_id)
    return db.scalars(q.order_by(Job.created_at, Job.id)).first()


def ensure_no_active_job(db: Session, session_id: int | None = None,
                         dispose: Callable[[Job], bool] | None = None) -> None:
    """Raise ConflictError naming the job while a job of session `session_id` (None: of any session) is
    queued or running. `dispose(job)`, when given, may take the job out of the way (a queued task no
    worker has taken yet) and return True; then there is no conflict."""
    job = active_job(db, session_id)
    if job is None or (dispose is not None and dispose(job)):
        return
    owner = job.params or {}
    raise ConflictError(
        f"session {job.session_id} has a {job.status.value} job {job.id} ({job.kind}, pid "
        f"{owner.get('owner_pid', '?')} on {owner.get('owner_host', '?')}); wait for it to finish (a job a "
        f"stopped server left behind is marked failed when `vantage serve` starts), or cancel it: DELETE "
        f"/api/v1/jobs/{job.id}"
    )


def job_owner() -> dict[str, object]:
    """Who runs a job: this process (stored in the job's params, so a restart can tell live from dead)."""
    return {"owner_pid": os.getpid(), "owner_host": socket.gethostname()}


def _owner_alive(params: dict[str, object]) -> bool:
    pid, host = params.get("owner_pid"), params.get("owner_host")
    if not isinstance(pid, int) or host != socket.gethostname() or pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def fail_interrupted_jobs(db: Session) -> tuple[list[str], list[str]]:
    """Mark jobs left queued/running by a process that is gone as failed.

    Returns (failed ids, ids still run by another live process on this host or by the task queue, left
    alone: a queued job's worker may be on another machine; the queue's stall handling owns it).
    """
    jobs = db.scalars(select(Job).where(Job.status.in_(ACTIVE))).all()
    failed, alive = [], []
    for job in jobs:
        if (job.params or {}).get("queue") == QUEUE_KIND or _owner_alive(job.params or {}):
            alive.append(job.id)
            continue
        job.status = JobStatus.FAILED
        job.error = INTERRUPTED
        job.finished_at = utcnow()
        failed.append(job.id)
    return failed, alive
