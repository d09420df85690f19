from __future__ import annotations

from fastapi import APIRouter

from vantage.api.deps import SessionDep
from vantage.api.schemas import AUTH_ERRORS, JobOut, error_responses
from vantage.errors import NotFoundError
from vantage.store.models import Job

router = APIRouter(prefix="/jobs", tags=["jobs"], responses=error_responses(*AUTH_ERRORS, 404))


@router.get("/{job_id}", response_model=JobOut, name="get_job", summary="Status and progress of a background job")
def get_job(job_id: str, db: SessionDep) -> JobOut:
    job = db.get(Job, job_id)
    if job is None:
        raise NotFoundError(f"job {job_id} does not exist")
    return JobOut.model_validate(job)
