"""Background jobs: long work runs outside the request, reporting progress into the `job` table.

The default runner is in-process: a small thread pool (one job at a time by default, so two imports do
not fight over the two cores; the detection inside a job uses a process pool). With
`VANTAGE_QUEUE=procrastinate` jobs go to a task queue in PostgreSQL instead (`vantage.services.queue`).
Each progress update is its own short transaction, so readers polling `GET /api/v1/jobs/{id}` see it at
once, whichever machine runs the job.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from vantage.errors import ConfigurationError, ConflictError, VantageError
from vantage.services.faults import fault_of
from vantage.settings import Settings
from vantage.store.models import Job, JobStatus, utcnow

log = logging.getLogger(__name__)

#: `Job.params["queue"]` of a job on the task queue (`VANTAGE_QUEUE=procrastinate`, `vantage.services.queue`).
QUEUE_KIND = "procrastinate"
INTERRUPTED = "interrupted: the server stopped while this job was running; upload the session again"


class Progress:
    """Callable `progress(fraction 0..1, step text)`; writes at most every `min_interval_s`.

    `guard(job)`, when set, sees the job row before each write and may raise to stop the work (a queued
    job's run that a newer run took over)."""

    guard: Callable[[Job], None] | None = None

    def __init__(self, factory: sessionmaker[Session], job_id: str, min_interval_s: float = 0.2) -> None:
        self._factory = factory
        self._job_id = job_id
        self._min_interval = min_interval_s
        self._last = 0.0
        self._lock = threading.Lock()
        self.fraction = 0.0
        self.step = ""

    def __call__(self, fraction: float, step: str | None = None, force: bool = False) -> None:
        fraction = min(max(float(fraction), 0.0), 1.0)
        with self._lock:
            changed_step = step is not None and step != self.step
            self.fraction = max(self.fraction, fraction)
            if step is not None:
                self.step = step
            now = time.monotonic()
            if not (force or changed_step or now - self._last >= self._min_interval):
                return
            self._last = now
            with self._factory() as db, db.begin():
                job = db.get(Job, self._job_id)
                if job is not None:
                    if self.guard is not None:
                        self.guard(job)
                    job.progress = self.fraction
                    job.step = self.step


JobFn = Callable[[Progress], None]


def queue_enabled(settings: Settings) -> bool:
    """Do jobs go to the task queue (`vantage worker`s) rather than this process?"""
    return settings.queue == QUEUE_KIND


def check_queue_config(settings: Settings) -> None:
    """Refuse a task queue on anything but PostgreSQL (raises ConfigurationError)."""
    if queue_enabled(settings) and not settings.resolved_database_url.startswith("postgresql"):
        raise ConfigurationError(
            "VANTAGE_QUEUE=procrastinate needs PostgreSQL (VANTAGE_DATABASE_URL=postgresql+psycopg://…); "
            "on SQLite jobs run in the server's process (leave VANTAGE_QUEUE unset)")


def worker_name() -> str:
    """`host:pid` of this process, as the job's `worker` field shows it."""
    return f"{socket.gethostname()}:{os.getpid()}"


def failure_message(exc: BaseException, job_id: str) -> str:
    """The `error` a failed job shows: a domain error's own message, else the exception named (logged)."""
    if isinstance(exc, VantageError):
        return str(exc)
    fault = fault_of(exc)  # a full disk, a locked database, a read-only data folder: a sentence, not the exception
    if fault is not None:
        return str(fault)
    log.error("job %s failed:\n%s", job_id, "".join(traceback.format_exception(exc)))
    return f"internal error: {type(exc).__name__}: {exc}"


class JobRunner:
    def __init__(self, factory: sessionmaker[Session], max_workers: int = 1) -> None:
        self._factory = factory
        self._pool = ThreadPoolExecutor(max_workers=max_workers, thread_name_prefix="vantage-job")
        self._futures: dict[str, Future[None]] = {}

    def submit(self, job_id: str, fn: JobFn, on_failure: Callable[[], None] | None = None) -> Future[None]:
        future = self._pool.submit(self._run, job_id, fn, on_failure)
        self._futures[job_id] = future
        return future

    def is_active(self, job_id: str) -> bool:
        future = self._futures.get(job_id)
        return future is not None and not future.done()

    def wait_briefly(self, job_id: str, seconds: float) -> None:
        """Block until the job ends or `seconds` pass, whichever is first."""
        future = self._futures.get(job_id)
        if future is not None:
            try:
                future.exception(timeout=seconds)
            except TimeoutError:
                pass

    def wait(self, job_id: str, timeout: float | None = None) -> None:
        future = self._futures.get(job_id)
        if future is not None:
            future.result(timeout=timeout)

    def shutdown(self, wait: bool = True) -> None:
        self._pool.shutdown(wait=wait, cancel_futures=True)

    def _set(self, job_id: str, **fields: object) -> None:
        with self._factory() as db, db.begin():
            job = db.get(Job, job_id)
            if job is not None:
                for key, value in fields.items():
                    setattr(job, key, value)

    def _run(self, job_id: str, fn: JobFn, on_failure: Callable[[], None] | None) -> None:
        self._set(job_id, status=JobStatus.RUNNING, started_at=utcnow(), step="starting", worker=worker_name())
        progress = Progress(self._factory, job_id)
        try:
            fn(progress)
        except Exception as exc:  # a job must end as failed with a reason, whatever went wrong
            message = failure_message(exc, job_id)
            if on_failure is not None:
                try:
                    on_failure()
                except Exception:
                    log.exception("cleanup of failed job %s failed", job_id)
            self._set(job_id, status=JobStatus.FAILED, error=message, finished_at=utcnow(),
                      step=f"failed while {progress.step}" if progress.step else "failed")
            return
        self._set(job_id, status=JobStatus.DONE, progress=1.0, step="done", finished_at=utcnow())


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
        "stopped server left behind is marked failed when `vantage serve` starts)"
    )


def job_owner() -> dict[str, object]:
    """Who runs a job: this process (stored in the job's params, so a restart can tell live from dead)."""
    return {"owner_pid": os.getpid(), "owner_host": socket.gethostname()}


def _owner_alive(params: dict) -> bool:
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
