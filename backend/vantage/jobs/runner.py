"""The in-process job runner: long work runs outside the request, on a small thread pool of this process
(`VANTAGE_JOBS` jobs at once, one by default, so two imports do not fight over the two cores; the detection
inside a job uses a process pool). It is one `JobQueue` (`vantage.jobs.queue`); with
`VANTAGE_QUEUE=procrastinate` the other one, `vantage.jobs.contrib.procrastinate`, sends jobs to a task queue
in PostgreSQL instead.

A job asked to stop (`jobs.cancel.request_cancel`, or the runner shutting down) stops at its next stage
boundary and ends failed with the reason, its rows never committed and its staged files removed
(`on_failure`), as any failed job; a queued job asked to stop ends so without running.

A job's numpy and SciPy work runs with one BLAS thread (`vantage.jobs.blas.one_blas_thread`).
"""

from __future__ import annotations

import functools
import logging
import os
import queue
import socket
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import CancelledError, Future
from pathlib import Path

from sqlalchemy.orm import Session, sessionmaker

from vantage.errors import ConfigurationError, VantageError
from vantage.faults import fault_of
from vantage.jobs.active import INTERRUPTED, QUEUE_KIND
from vantage.jobs.blas import one_blas_thread
from vantage.jobs.cancel import CANCELLED_STEP, JobCancelled, cancel_reason, mark_cancelled
from vantage.jobs.progress import JobFn, Progress
from vantage.settings import Settings
from vantage.store.models import Job, JobStatus, utcnow

log = logging.getLogger(__name__)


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


#: The step of a job the server gave up waiting for when it stopped (`JobRunner.shutdown`).
ABANDONED_STEP = "interrupted"


class DaemonPool:
    """At most `max_workers` daemon threads running submitted calls in order, each with its `Future`.

    Unlike `ThreadPoolExecutor`, whose threads the interpreter joins at exit, a call still running when the
    process ends does not keep it alive: a job in the middle of a long stage cannot hold a stopping server."""

    def __init__(self, max_workers: int, name: str) -> None:
        self.max_workers, self.name = max_workers, name
        self._queue: queue.SimpleQueue[tuple[Future[None], Callable[[], None]] | None] = queue.SimpleQueue()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._closed = False

    def submit(self, fn: Callable[..., None], *args: object) -> Future[None]:
        future: Future[None] = Future()
        with self._lock:
            if self._closed:
                raise RuntimeError("the job pool is shut down")
            self._queue.put((future, functools.partial(fn, *args)))
            if len(self._threads) < self.max_workers:
                thread = threading.Thread(target=self._work, name=f"{self.name}_{len(self._threads)}", daemon=True)
                self._threads.append(thread)
                thread.start()
        return future

    def _work(self) -> None:
        while (item := self._queue.get()) is not None:
            future, fn = item
            if not future.set_running_or_notify_cancel():
                continue
            try:
                fn()
            except BaseException as exc:  # the future carries it, as ThreadPoolExecutor's would
                future.set_exception(exc)
            else:
                future.set_result(None)

    def shutdown(self) -> None:
        """Take no more calls, cancel those still waiting; the running ones go on (their threads then end)."""
        with self._lock:
            self._closed = True
            while True:
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    break
                if item is not None:
                    item[0].cancel()
            for _ in self._threads:
                self._queue.put(None)


class JobRunner:
    """The `JobQueue` of this process: `submit` runs the job on a thread of its pool (`max_workers` jobs at once).

    `stop_wait_s`: how long `shutdown` waits for running jobs to reach their next stage boundary
    (VANTAGE_JOB_STOP_WAIT_S); a job still running then is given up (see `shutdown`)."""

    runs_here = True

    def __init__(self, factory: sessionmaker[Session], max_workers: int = 1, stop_wait_s: float = 10.0) -> None:
        self._factory = factory
        self.max_workers = max_workers
        self.stop_wait_s = stop_wait_s
        self._pool = DaemonPool(max_workers, "vantage-job")
        #: Jobs `shutdown` gave up on: their thread, should it reach a boundary, neither cleans nor writes again.
        self._abandoned: set[str] = set()
        self._futures: dict[str, Future[None]] = {}
        self._cleanups: dict[str, Callable[[], None] | None] = {}
        #: Set by `shutdown`: every running job stops at its next stage boundary, queued ones do not start.
        self._stopping = threading.Event()

    def defer(self, db: Session, job_id: str, upload: Path | None) -> None:
        """Nothing to record in the transaction: the job runs here once it is committed (`submit`)."""

    def cancel_queued(self, db: Session, job: Job) -> bool:
        """A job of this process is never waiting on a queue that could drop it: False."""
        return False

    def submit(self, job_id: str, fn: JobFn, on_failure: Callable[[], None] | None = None) -> Future[None]:
        future = self._pool.submit(self._run, job_id, fn, on_failure)
        self._futures[job_id] = future
        self._cleanups[job_id] = on_failure
        future.add_done_callback(lambda _: self._cleanups.pop(job_id, None))
        return future

    def drop_waiting(self, job_id: str) -> bool:
        """After its cancellation was committed (`jobs.cancel.request_cancel`): if job `job_id` is still waiting
        for a thread of this runner, take it out, end it cancelled and clean up after it (its `on_failure`),
        and return True; False when it has started (it stops at its next stage boundary) or is not ours.
        Call outside any transaction (the clean-up opens its own)."""
        future = self._futures.get(job_id)
        on_failure = self._cleanups.get(job_id)
        if future is None or not future.cancel():
            return False
        self._start(job_id)  # reads the cancellation: ends the job cancelled
        self._clean_up(job_id, on_failure)
        return True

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
        """Stop: queued jobs never start (they stay queued; the next start fails them as interrupted), running
        ones stop at their next stage boundary (failed, nothing committed, staged files removed). With `wait`,
        return once they have, or after `stop_wait_s`: a job still running then (a long stage without a
        boundary) is ended failed as interrupted and cleaned up after (its `on_failure`) here; its thread,
        a daemon, no longer holds the process, and its transaction never commits."""
        self._stopping.set()
        self._pool.shutdown()
        if not wait:
            return
        deadline = time.monotonic() + self.stop_wait_s
        for future in list(self._futures.values()):
            try:
                future.exception(timeout=max(deadline - time.monotonic(), 0.0))
            except (TimeoutError, CancelledError):
                pass
        for job_id, future in list(self._futures.items()):
            if future.running():
                self._abandon(job_id)

    def _abandon(self, job_id: str) -> None:
        self._abandoned.add(job_id)
        log.warning("job %s did not reach a stage boundary within %g s of the shutdown: ended as interrupted",
                    job_id, self.stop_wait_s)
        self._clean_up(job_id, self._cleanups.pop(job_id, None))
        self._set(job_id, status=JobStatus.FAILED, error=INTERRUPTED, finished_at=utcnow(), step=ABANDONED_STEP)

    def _set(self, job_id: str, **fields: object) -> None:
        with self._factory() as db, db.begin():
            job = db.get(Job, job_id)
            if job is not None:
                for key, value in fields.items():
                    setattr(job, key, value)

    def _start(self, job_id: str) -> str | None:
        """Mark the job running; or, when it was asked to stop while queued, end it cancelled and return why."""
        with self._factory() as db, db.begin():
            job = db.get(Job, job_id)
            if job is None:
                return None
            reason = cancel_reason(job)
            if reason is not None:
                mark_cancelled(job, reason)
                return reason
            job.status, job.started_at, job.step, job.worker = JobStatus.RUNNING, utcnow(), "starting", worker_name()
            job.stages = None
        return None

    @staticmethod
    def _clean_up(job_id: str, on_failure: Callable[[], None] | None) -> None:
        if on_failure is not None:
            try:
                on_failure()
            except Exception:
                log.exception("cleanup of failed job %s failed", job_id)

    def _run(self, job_id: str, fn: JobFn, on_failure: Callable[[], None] | None) -> None:
        if self._start(job_id) is not None:
            self._clean_up(job_id, on_failure)
            return
        progress = Progress(self._factory, job_id, stop=self._stopping, stop_reason=INTERRUPTED)
        try:
            with one_blas_thread():
                fn(progress)
        except JobCancelled as exc:
            if job_id in self._abandoned:  # `shutdown` has ended it and cleaned up after it
                return
            self._clean_up(job_id, on_failure)
            log.info("job %s stopped while %s: %s", job_id, progress.step or "starting", exc)
            self._set(job_id, status=JobStatus.FAILED, error=str(exc), finished_at=utcnow(), step=CANCELLED_STEP,
                      stages=progress.stages())
            return
        except Exception as exc:  # a job must end as failed with a reason, whatever went wrong
            if job_id in self._abandoned:
                return
            message = failure_message(exc, job_id)
            self._clean_up(job_id, on_failure)
            self._set(job_id, status=JobStatus.FAILED, error=message, finished_at=utcnow(),
                      step=f"failed while {progress.step}" if progress.step else "failed", stages=progress.stages())
            return
        if job_id not in self._abandoned:
            self._set(job_id, status=JobStatus.DONE, progress=1.0, step="done", finished_at=utcnow(),
                      stages=progress.stages())
