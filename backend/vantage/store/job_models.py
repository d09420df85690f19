"""The bookkeeping rows beside the domain: a job (`Job`: an import, extension or re-solve run outside a request,
with the progress the UI polls) and the identity of the data folder (`DataStore`).
"""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Any

from sqlalchemy import JSON, Float, ForeignKey, Index, String, Text, text
from sqlalchemy.orm import Mapped, mapped_column

from vantage.store.model_base import Base, JobStatus, UTCDateTime, string_enum, utcnow


def new_job_id() -> str:
    """A new job's id: 32 hex digits."""
    return uuid.uuid4().hex


#: The unique partial index on job.session_id over queued and running jobs (migration f3a91c0d7b52).
ACTIVE_JOB_INDEX = "uq_job_active_session"


class Job(Base):
    """Long work run outside a request (import + analysis), with progress the UI polls."""

    __tablename__ = "job"
    # One queued or running job per session, kept by the database: two requests starting a job on one session
    # in the same instant cannot both pass the active-job check (the second insert fails; the API says 409).
    __table_args__ = (Index(ACTIVE_JOB_INDEX, "session_id", unique=True,
                            sqlite_where=text("status IN ('queued', 'running')"),
                            postgresql_where=text("status IN ('queued', 'running')")),)

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_job_id)
    kind: Mapped[str] = mapped_column(String(64))
    session_id: Mapped[int | None] = mapped_column(
        ForeignKey("session.id", ondelete="SET NULL"), nullable=True, index=True,
    )
    status: Mapped[JobStatus] = mapped_column(string_enum(JobStatus), default=JobStatus.QUEUED, index=True)
    progress: Mapped[float] = mapped_column(Float, default=0.0, doc="0..1")
    step: Mapped[str] = mapped_column(Text, default="")
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    # The stages the job has passed, in order, with the seconds spent in each (`jobs.progress.Progress.stages`);
    # null for a job that has not reported a step (or ran before migration e7b3c9d2a514).
    stages: Mapped[list[dict[str, Any]] | None] = mapped_column(JSON, nullable=True)
    params: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    # An import's or extension's plan (vantage.services.import_plan.ImportPlan.to_json), written with the job in
    # the request that checked the upload; deferred: the progress polls never load it.
    plan: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True, deferred=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    worker: Mapped[str | None] = mapped_column(
        String(300), nullable=True, doc="host:pid of the process that ran (or runs) it",
    )


class DataStore(Base):
    """The identity of the data folder (`VANTAGE_DATA_DIR`) that holds this database's images.

    One row, written with the same id into `<data_dir>/store-id` by the server; a `vantage worker` on
    another machine compares the two before taking jobs (README "Running on several machines").
    """

    __tablename__ = "data_store"

    store_id: Mapped[str] = mapped_column(String(32), primary_key=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
