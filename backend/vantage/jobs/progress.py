"""A job's progress: `progress(fraction 0..1, step text)`, each write its own short transaction, so readers
polling `GET /api/v1/jobs/{id}` see it at once, whichever machine runs the job.

Each write is also the job's stage boundary for a cancellation (`jobs.cancel`): a job asked to stop (its row
marked, or `stop` set by the runner shutting down) raises `JobCancelled` from its next progress call, and
from every call after that."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from sqlalchemy.orm import Session, sessionmaker

from vantage.jobs.cancel import JobCancelled, cancel_reason
from vantage.store.models import Job


class Progress:
    """Callable `progress(fraction 0..1, step text)`; writes at most every `min_interval_s`.

    `guard(job)`, when set, sees the job row before each write and may raise to stop the work (a queued
    job's run that a newer run took over). `stop`, when set, is checked at every call: set, the job stops
    (`JobCancelled` with `stop_reason`), without waiting for a write."""

    guard: Callable[[Job], None] | None = None

    def __init__(self, factory: sessionmaker[Session], job_id: str, min_interval_s: float = 0.2,
                 stop: threading.Event | None = None, stop_reason: str = "the server is stopping") -> None:
        self._factory = factory
        self._stop = stop
        self._stop_reason = stop_reason
        #: Why the job was asked to stop, once a call has seen it (then every later call raises at once).
        self.cancelled: str | None = None
        self._job_id = job_id
        self._min_interval = min_interval_s
        self._last = 0.0
        self._lock = threading.Lock()
        self.fraction = 0.0
        self.step = ""

    def __call__(self, fraction: float, step: str | None = None, force: bool = False) -> None:
        fraction = min(max(float(fraction), 0.0), 1.0)
        if self._stop is not None and self._stop.is_set() and self.cancelled is None:
            self.cancelled = self._stop_reason
        if self.cancelled is not None:
            raise JobCancelled(self.cancelled)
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
                    reason = cancel_reason(job)
                    if reason is not None:
                        self.cancelled = reason
                        raise JobCancelled(reason)
                    job.progress = self.fraction
                    job.step = self.step


JobFn = Callable[[Progress], None]
