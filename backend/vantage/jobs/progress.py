"""A job's progress: `progress(fraction 0..1, step text)`, each write its own short transaction, so readers
polling `GET /api/v1/jobs/{id}` see it at once, whichever machine runs the job."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from sqlalchemy.orm import Session, sessionmaker

from vantage.store.models import Job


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
