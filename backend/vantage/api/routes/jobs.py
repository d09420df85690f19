from __future__ import annotations

from fastapi import APIRouter, Request, status

from vantage.api.deps import SessionDep
from vantage.api.schemas import AUTH_ERRORS, JobOut, error_responses
from vantage.errors import ConflictError, NotFoundError
from vantage.jobs.active import ACTIVE
from vantage.jobs.cancel import request_cancel
from vantage.jobs.queue import JobQueue
from vantage.store.db import transaction
from vantage.store.models import Job, JobStatus

router = APIRouter(prefix="/jobs", tags=["jobs"], responses=error_responses(*AUTH_ERRORS, 404))


@router.get("/{job_id}", response_model=JobOut, name="get_job", summary="Status and progress of a background job")
def get_job(job_id: str, db: SessionDep) -> JobOut:
    job = db.get(Job, job_id)
    if job is None:
        raise NotFoundError(f"job {job_id} does not exist")
    return JobOut.model_validate(job)


@router.delete("/{job_id}", response_model=JobOut, status_code=status.HTTP_202_ACCEPTED,
               summary="Cancel a queued or running job", responses=error_responses(409))
def cancel_job(job_id: str, request: Request) -> JobOut:
    """Ask the job to stop: a queued one no worker has taken ends at once, a running one at its next stage
    boundary (poll the job: it ends `failed`, step `cancelled`), leaving nothing it was writing behind —
    an import's session and staged files are removed, a stored session's rows stay as they were.
    409 when the job has already ended."""
    queue: JobQueue = request.app.state.queue
    with transaction(request.app.state.session_factory) as db:  # committed here: the job reads the mark at once
        job = db.get(Job, job_id, with_for_update=True)
        if job is None:
            raise NotFoundError(f"job {job_id} does not exist")
        if job.status not in ACTIVE:
            raise ConflictError(f"job {job_id} has already ended ({job.status.value}); there is nothing to cancel")
        if not queue.cancel_queued(db, job):
            request_cancel(db, job_id)
        out = JobOut.model_validate(job)
    runner = request.app.state.jobs
    if out.status == JobStatus.QUEUED.value and runner.drop_waiting(job_id):  # never started: ended at once
        with transaction(request.app.state.session_factory) as db:
            out = JobOut.model_validate(db.get(Job, job_id))
    return out
