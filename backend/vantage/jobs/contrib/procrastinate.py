"""Jobs on a distributed task queue: procrastinate over PostgreSQL (`VANTAGE_QUEUE=procrastinate`).

Imports, extensions and re-solves after an exclusion go there. The server commits a job's row and its
procrastinate task in one transaction (the task's INSERT runs on the request's own connection) and runs
no job itself; `vantage worker` processes on any machine that shares the database and `VANTAGE_DATA_DIR`
take the tasks. A task carries only the job id: the upload, the session and the kind of work are in the
job row and the data folder (a re-solve has no upload: its stops are in the job's params).

A worker that is lost (kill -9, a machine gone) stops sending procrastinate's heartbeat (every
`worker_stall_s / 5` s). Every worker sweeps every `worker_stall_s / 2` s, one at a time (an advisory
lock), for tasks in `doing` whose worker's heartbeat is older than `worker_stall_s`
(`JobManager.get_stalled_jobs`) and puts them back in the queue (`JobManager.retry_job`): the next free
worker runs the job again from the start, its staging folder cleared. Nothing of the lost run is in
the database — an import commits all its rows in one transaction, and that transaction also marks the
job done, so a rerun after a commit only finishes — and its stored files are content-addressed (the
rerun writes the same names; `vantage db gc` collects any it leaves unnamed). After `job_attempts` runs
the job is failed, saying so. A run that finds the job taken over by a newer run (a worker taken for
dead that was only slow) stops at its next progress report and commits nothing.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import procrastinate
from procrastinate import exceptions as pq_exceptions
from procrastinate import jobs as pq_jobs
from sqlalchemy import exc as sa_exc
from sqlalchemy import text
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from vantage.errors import ConfigurationError
from vantage.jobs.active import QUEUE_KIND
from vantage.jobs.blas import one_blas_thread
from vantage.jobs.cancel import CANCELLED_STEP, JobCancelled
from vantage.jobs.contrib.data_store import STORE_ID_FILE as STORE_ID_FILE  # re-exported: the queue's public names
from vantage.jobs.contrib.data_store import check_worker_store
from vantage.jobs.contrib.data_store import claim_store as claim_store
from vantage.jobs.progress import JobFn, Progress
from vantage.jobs.runner import check_queue_config, failure_message, queue_enabled, worker_name
from vantage.services.importer import ImportTicket, discard_extend, discard_import, run_extend, run_import, staging_root
from vantage.services.resolve import RESOLVE_KIND, run_resolve
from vantage.settings import Settings
from vantage.store.models import Job, JobStatus, utcnow

log = logging.getLogger(__name__)

TASK_NAME = "vantage.run_job"
QUEUE_NAME = "vantage"
#: pg advisory lock keys: the stalled-job sweep (one worker sweeps at a time), and the commit of a job's rows.
_SWEEP_LOCK = 0x76616E74  # "vant"
_COMMIT_LOCK = 0x76616E75


def conninfo(database_url: str) -> str:
    """The libpq URL procrastinate's psycopg pool connects with, from the SQLAlchemy URL."""
    return make_url(database_url).set(drivername="postgresql").render_as_string(hide_password=False)


# --- the server side: enqueue, cancel -------------------------------------------------------------------------


def _driver_connection(db: Session) -> Any:
    """The psycopg connection under `db`'s transaction (procrastinate runs its statements on it)."""
    return db.connection().connection.driver_connection


@functools.cache
def _job_manager() -> procrastinate.manager.JobManager:
    """A job manager that is never opened: every call passes the caller's connection."""
    return procrastinate.manager.JobManager(procrastinate.PsycopgConnector())


def enqueue(db: Session, job_id: str, upload: Path | None) -> int:
    """Defer the task of job `job_id` in `db`'s transaction (both commit, or neither); returns the task id.
    `upload`: the zip of an import or extension (None for a re-solve, which reads only the database and
    the stored burst frames)."""
    job = db.get(Job, job_id)
    assert job is not None
    deferrer = procrastinate.tasks.configure_task(
        name=TASK_NAME, job_manager=_job_manager(), queue=QUEUE_NAME, lock=f"job-{job_id}",
        connection=_driver_connection(db))
    task_id = deferrer.defer(job_id=job_id)
    # `upload` is the server's path of the zip (a worker finds it by name in its own data folder).
    job.params = {**(job.params or {}), "queue": QUEUE_KIND, "queue_task_id": task_id,
                  **({"upload": str(upload)} if upload is not None else {})}
    db.flush()
    return task_id


def cancel_queued(db: Session, job: Job) -> bool:
    """Remove the task of a queued job that no worker has taken yet, in `db`'s transaction, and fail the
    job as cancelled. False (nothing changed) if the job is not on the queue or a worker has it."""
    params = job.params or {}
    if job.status != JobStatus.QUEUED or params.get("queue") != QUEUE_KIND or "queue_task_id" not in params:
        return False
    if not _job_manager().cancel_job_by_id(params["queue_task_id"], delete_job=True,
                                           connection=_driver_connection(db)):
        return False  # a worker fetched it a moment ago: it runs
    job.status, job.finished_at = JobStatus.FAILED, utcnow()
    job.step, job.error = "cancelled", f"cancelled: session {job.session_id} was deleted before a worker took the job"
    db.flush()
    if "upload" in params:
        Path(params["upload"]).unlink(missing_ok=True)
    return True


class ProcrastinateQueue:
    """The `JobQueue` (`vantage.jobs.queue`) of `VANTAGE_QUEUE=procrastinate`: `defer` inserts the job's task
    in the transaction that creates its row; `submit` does nothing (a `vantage worker` runs the job)."""

    runs_here = False

    def defer(self, db: Session, job_id: str, upload: Path | None) -> None:
        enqueue(db, job_id, upload)

    def submit(self, job_id: str, fn: JobFn, on_failure: Callable[[], None] | None = None) -> None:
        """Nothing: the job's task is in the queue since its commit."""

    def cancel_queued(self, db: Session, job: Job) -> bool:
        return cancel_queued(db, job)


# --- the worker side: run, supersede, give up -----------------------------------------------------------------


class Superseded(Exception):
    """This run's job was taken over by a newer run (or ended): stop without committing anything."""


def _ticket(job: Job, settings: Settings) -> ImportTicket:
    """The job's ticket; each run unpacks into a folder of its own (`<job id>.run<N>`), so that a run taken
    over by a newer one cannot write into the newer one's files."""
    staging, params = staging_root(settings), job.params or {}
    return ImportTicket(job.session_id or 0, job.id, staging / params["zip"],
                        staging / f"{job.id}.run{params.get('attempt', 1)}")


def _clear_runs(ticket: ImportTicket) -> None:
    """Remove what earlier runs of the job had unpacked."""
    for folder in ticket.staging_dir.parent.glob(f"{ticket.job_id}.run*"):
        shutil.rmtree(folder, ignore_errors=True)


def _discard(factory: sessionmaker[Session], kind: str, ticket: ImportTicket | None) -> None:
    """A failed job's leftovers: its upload, every run's unpacked files, an import's hidden session (a
    re-solve, without a ticket, leaves none: its transaction rolled back)."""
    if ticket is None:
        return
    if kind == "extend":
        discard_extend(ticket)
    else:
        discard_import(factory, ticket)
    _clear_runs(ticket)


@dataclass
class WorkerRuntime:
    """What a worker process's tasks run with: its settings, database and name (`host:pid`), and the
    tasks it is running ({task id: procrastinate worker id}, for `_keep_alive`)."""

    settings: Settings
    factory: sessionmaker[Session]
    name: str
    running: dict[int, int] = field(default_factory=dict)

    def _check(self, job: Job | None, attempt: int) -> Job:
        """`job` if run `attempt` of this worker still owns it; else raise Superseded."""
        if (job is None or job.status != JobStatus.RUNNING or job.worker != self.name
                or (job.params or {}).get("attempt") != attempt):
            raise Superseded(job.id if job else None)
        return job

    def _owned(self, db: Session, job_id: str, attempt: int) -> Job:
        """The job row, locked, if this run still owns it; else raise Superseded."""
        return self._check(db.get(Job, job_id, with_for_update=True, populate_existing=True), attempt)

    def _begin(self, job_id: str, attempt: int) -> tuple[str, ImportTicket | None] | None:
        """Take the job for this run (None: nothing to do); its earlier runs' unpacked files are removed.
        The ticket is None for a re-solve (no upload)."""
        with self.factory() as db, db.begin():
            job = db.get(Job, job_id, with_for_update=True)
            if job is None or job.status in (JobStatus.DONE, JobStatus.FAILED):
                return None  # cancelled, failed, or committed by an earlier run
            previous = job.worker if job.status == JobStatus.RUNNING else None
            lost = previous if previous != self.name else None  # not: this worker's own retry after a database error
            job.status, job.worker, job.started_at, job.progress = JobStatus.RUNNING, self.name, utcnow(), 0.0
            job.stages = None  # this run's stages, from its first progress write on
            job.step = "starting" if previous is None else (
                f"starting again (run {attempt} of {self.settings.job_attempts})"
                + (f": worker {lost} was lost" if lost else ""))
            params = job.params or {}
            job.params = {**params, "attempt": attempt, "lost": params.get("lost", []) + ([lost] if lost else [])}
            kind = job.kind
            ticket = None if kind == RESOLVE_KIND else _ticket(job, self.settings)
        if ticket is not None:
            _clear_runs(ticket)
        return kind, ticket

    def _claim(self, job_id: str, attempt: int, progress: Progress, db: Session) -> None:
        """In the transaction that commits the rows: wait for the other workers' commits (two imports of
        the same images would both insert their `image` rows; this one then finds the other's), and if
        the job is still ours mark it done there (with its stages' final times)."""
        db.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": _COMMIT_LOCK})
        job = self._owned(db, job_id, attempt)
        job.status, job.progress, job.step, job.finished_at = JobStatus.DONE, 1.0, "done", utcnow()
        job.stages = progress.stages()

    def _fail(self, job_id: str, attempt: int, message: str, while_step: str, step: str | None = None,
              progress: Progress | None = None) -> bool:
        """End the job failed with `message` if this run still owns it; its step `step`, or "failed while
        `while_step`"; with `progress`, its stages' final times. False: a newer run has it (nothing changed)."""
        try:
            with self.factory() as db, db.begin():
                job = self._owned(db, job_id, attempt)
                job.status, job.error, job.finished_at = JobStatus.FAILED, message, utcnow()
                job.step = step or (f"failed while {while_step}" if while_step else "failed")
                if progress is not None:
                    job.stages = progress.stages()
        except Superseded:
            return False
        return True

    def execute(self, job_id: str, attempt: int) -> None:
        """Run job `job_id` (run number `attempt`, from 1) from the start; the job ends done or failed,
        except for a database error before the last run, which is raised for procrastinate to retry."""
        begun = self._begin(job_id, attempt)
        if begun is None:
            return
        kind, ticket = begun
        if ticket is not None and not ticket.zip_path.is_file():
            message = (f"the upload {ticket.zip_path.name} is not in {ticket.zip_path.parent}: does this worker's "
                       "VANTAGE_DATA_DIR hold the server's data folder?")
            if self._fail(job_id, attempt, message, "starting"):
                _discard(self.factory, kind, ticket)
            return
        progress = Progress(self.factory, job_id)

        def guard(job: Job) -> None:
            self._check(job, attempt)

        progress.guard = guard
        claim = functools.partial(self._claim, job_id, attempt, progress)
        try:
            with one_blas_thread():
                if ticket is None:
                    run_resolve(self.factory, self.settings, job_id, progress, claim=claim)
                else:
                    run = run_extend if kind == "extend" else run_import
                    run(self.factory, self.settings, ticket, progress, claim=claim)
        except Superseded:
            log.warning("job %s: a newer run took it over; this run (%s, run %d) stops", job_id, self.name, attempt)
            return
        except JobCancelled as exc:  # asked to stop (`jobs.cancel`): nothing was committed; not retried
            if self._fail(job_id, attempt, str(exc), "", step=CANCELLED_STEP, progress=progress):
                _discard(self.factory, kind, ticket)
            return
        except Exception as exc:  # the job ends failed with a reason, or is retried after a database error
            if isinstance(exc, sa_exc.OperationalError) and attempt < self.settings.job_attempts:
                log.warning("job %s: database error on run %d, retried: %s", job_id, attempt, exc)
                raise
            if self._fail(job_id, attempt, failure_message(exc, job_id), progress.step, progress=progress):
                _discard(self.factory, kind, ticket)
            return

    def give_up(self, job_id: str, runs: int) -> None:
        """Fail a job whose worker was lost on its last allowed run, saying so, and discard its upload."""
        with self.factory() as db, db.begin():
            job = db.get(Job, job_id, with_for_update=True)
            if job is None or job.status in (JobStatus.DONE, JobStatus.FAILED):
                return
            job.status, job.finished_at, job.step = JobStatus.FAILED, utcnow(), "failed: worker lost"
            job.error = (f"the worker running this job was lost on each of its {runs} run(s) (the last: "
                         f"{job.worker or 'before it started'}; no heartbeat for {self.settings.worker_stall_s:g} s); "
                         f"gave up after VANTAGE_JOB_ATTEMPTS={self.settings.job_attempts} runs")
            kind = job.kind
            ticket = None if kind == RESOLVE_KIND else _ticket(job, self.settings)
        _discard(self.factory, kind, ticket)


def run_task(context: procrastinate.JobContext, job_id: str) -> None:
    """The procrastinate task: one Vantage job, run in a thread of the worker."""
    runtime: WorkerRuntime = context.additional_context["vantage"]
    task = context.job
    assert task.id is not None and task.worker_id is not None
    runtime.running[task.id] = task.worker_id
    try:
        runtime.execute(job_id, task.attempts + 1)
    finally:
        runtime.running.pop(task.id, None)


def make_app(settings: Settings, max_connections: int = 4) -> procrastinate.App:
    """The procrastinate app on the configured database, with the Vantage task."""
    app = procrastinate.App(connector=procrastinate.PsycopgConnector(
        conninfo=conninfo(settings.resolved_database_url), min_size=1, max_size=max_connections))
    retry: Any = False if settings.job_attempts <= 1 else procrastinate.RetryStrategy(
        max_attempts=settings.job_attempts - 1, wait=2, retry_exceptions={sa_exc.OperationalError})
    app.task(name=TASK_NAME, queue=QUEUE_NAME, pass_context=True, retry=retry)(run_task)
    return app


async def sweep_stalled(app: procrastinate.App, runtime: WorkerRuntime) -> dict[str, list[int]]:
    """Requeue the tasks of lost workers, or fail them after their last run; returns the task ids
    {"retried": [...], "failed": [...]} (empty while another worker sweeps)."""
    out: dict[str, list[int]] = {"retried": [], "failed": []}
    assert isinstance(app.connector, procrastinate.PsycopgConnector)  # the queue's (queue.make_app)
    async with app.connector.pool.connection() as conn:
        got = await (await conn.execute("SELECT pg_try_advisory_lock(%s)", (_SWEEP_LOCK,))).fetchone()
        if got is None or not got[0]:
            return out
        try:
            stalled = await app.job_manager.get_stalled_jobs(
                queue=QUEUE_NAME, task_name=TASK_NAME, seconds_since_heartbeat=runtime.settings.worker_stall_s)
            for task in stalled:
                assert task.id is not None
                runs = task.attempts + 1
                try:
                    if runs >= runtime.settings.job_attempts:  # the job row first: a sweep after a crash redoes both
                        await asyncio.to_thread(runtime.give_up, str(task.task_kwargs["job_id"]), runs)
                        await app.job_manager.finish_job_by_id_async(task.id, status=pq_jobs.Status.FAILED,
                                                                     delete_job=False)
                        out["failed"].append(task.id)
                    else:
                        await app.job_manager.retry_job(task)
                        out["retried"].append(task.id)
                except pq_exceptions.ConnectorException as exc:  # it moved on meanwhile (finished, retried)
                    log.info("stalled task %s not requeued: %s", task.id, exc)
        finally:
            await conn.execute("SELECT pg_advisory_unlock(%s)", (_SWEEP_LOCK,))
    for key, ids in out.items():
        if ids:
            log.warning("tasks of lost workers %s: %s", key, ", ".join(map(str, ids)))
    return out


async def _keep_alive(app: procrastinate.App, runtime: WorkerRuntime) -> None:
    """Heartbeat while this process runs jobs, also after a stop request: procrastinate's own heartbeat
    ends when its worker starts shutting down, while the running jobs finish — other workers would
    take those for lost and run them again."""
    while True:
        await asyncio.sleep(runtime.settings.worker_stall_s / 5)
        for worker_id in set(runtime.running.copy().values()):  # the dict changes in the jobs' threads
            try:
                await app.job_manager.update_heartbeat(worker_id)
            except Exception:  # the database away: the next beat tries again
                log.exception("heartbeat of worker %s failed", worker_id)


async def _sweep_forever(app: procrastinate.App, runtime: WorkerRuntime) -> None:
    while True:
        await asyncio.sleep(runtime.settings.worker_stall_s / 2)
        try:
            await sweep_stalled(app, runtime)
        except Exception:  # a failed sweep (database away) is retried at the next interval
            log.exception("stalled-job sweep failed")


def run_worker(settings: Settings, factory: sessionmaker[Session], concurrency: int = 1,
               on_ready: Callable[[WorkerRuntime], None] | None = None) -> None:
    """Take jobs from the queue until SIGINT/SIGTERM (then finish the running ones). Checks first that
    the database and the data folder are the server's (ConfigurationError otherwise)."""
    if not queue_enabled(settings):
        raise ConfigurationError("`vantage worker` takes jobs from the task queue: set VANTAGE_QUEUE=procrastinate "
                                 "(on the server too) and VANTAGE_DATABASE_URL to the shared PostgreSQL database")
    check_queue_config(settings)
    check_worker_store(settings, factory)
    runtime = WorkerRuntime(settings, factory, worker_name())
    app = make_app(settings, max_connections=concurrency + 4)  # + listener, heartbeat, fetch, sweep
    if on_ready is not None:
        on_ready(runtime)

    async def main() -> None:
        async with app.open_async():
            sweeper = asyncio.create_task(_sweep_forever(app, runtime), name="vantage-sweep")
            beat = asyncio.create_task(_keep_alive(app, runtime), name="vantage-heartbeat")
            try:
                await app.run_worker_async(
                    queues=[QUEUE_NAME], name=runtime.name, concurrency=concurrency,
                    additional_context={"vantage": runtime},
                    update_heartbeat_interval=settings.worker_stall_s / 5,
                    stalled_worker_timeout=settings.worker_stall_s)
            finally:
                sweeper.cancel()
                beat.cancel()

    asyncio.run(main())
