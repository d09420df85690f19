"""A job's progress: `progress(fraction 0..1, step text)`, each write its own short transaction, so readers
polling `GET /api/v1/jobs/{id}` see it at once, whichever machine runs the job.

Each write is also the job's stage boundary for a cancellation (`jobs.cancel`): a job asked to stop (its row
marked, or `stop` set by the runner shutting down) raises `JobCancelled` from its next progress call, and
from every call after that.

On PostgreSQL a progress write commits without waiting for its WAL flush (`synchronous_commit` off for that
transaction only): it is seen by readers at once all the same, and a server crash can lose at most the last
fraction of a second of progress text, never a job's status or rows (`_begin`, the job's own commit and its
failure are written as before). The flush it skips was most of a write's time (≈ 7 ms of 15 on a loaded
disk), and the job's thread waited for it."""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable

from sqlalchemy import text
from sqlalchemy.orm import Session, sessionmaker

from vantage.jobs.cancel import JobCancelled, cancel_reason
from vantage.store.models import Job

#: A step's counter, as the upload page reads it: "detecting the board: 21/48 images" → stage "detecting the board".
_COUNTER = re.compile(r"^(.*?)[:\s(]*(\d+)\s*/\s*(\d+)(.*)$")


#: This transaction only: its commit returns before its WAL record is flushed (the module's docstring).
_ASYNC_COMMIT = text("SET LOCAL synchronous_commit TO OFF")


def stage_of(step: str) -> str:
    """The stage a step text names: the text before its "done/total" counter, or the whole text without one."""
    m = _COUNTER.match(step)
    return m.group(1).strip() if m and m.group(1) else step


class Progress:
    """Callable `progress(fraction 0..1, step text)`; writes at most every `min_interval_s`, and at once when
    the stage changes (`stage_of` the step: a step whose counter alone moved, "detecting the board: 21/48
    images" → "22/48", waits for the interval like a fraction does — one database write per image detected
    would cost a job one commit per image).

    `guard(job)`, when set, sees the job row before each write and may raise to stop the work (a queued
    job's run that a newer run took over). `stop`, when set, is checked at every call: set, the job stops
    (`JobCancelled` with `stop_reason`), without waiting for a write.

    Every write also records the stages passed so far (`Job.stages`: each stage's name, in the order first
    entered, with the seconds spent in it on this process's monotonic clock), so a reader polling less often
    than stages change still sees each one. A stage entered again continues its own entry."""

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
        self._spent: dict[str, float] = {}  # stage → seconds spent in it before `_since`
        self._latest: dict[str, str] = {}  # stage → its latest step text (with its counter)
        self._current: str | None = None
        self._since = 0.0

    def _enter(self, step: str, now: float) -> None:
        stage = stage_of(step)
        self._latest[stage] = step
        if stage == self._current:
            return
        if self._current is not None:
            self._spent[self._current] += now - self._since
        self._spent.setdefault(stage, 0.0)
        self._current, self._since = stage, now

    def stages(self, now: float | None = None) -> list[dict[str, str | float]]:
        """The stages passed so far, in the order first entered: `{"stage": name, "seconds": s, "step": its
        latest step text}`, the current one's time counted up to `now` (monotonic seconds; default the present)."""
        t = time.monotonic() if now is None else now
        return [{"stage": name, "seconds": round(spent + (t - self._since if name == self._current else 0.0), 3),
                 "step": self._latest[name]} for name, spent in self._spent.items()]

    def __call__(self, fraction: float, step: str | None = None, force: bool = False) -> None:
        fraction = min(max(float(fraction), 0.0), 1.0)
        if self._stop is not None and self._stop.is_set() and self.cancelled is None:
            self.cancelled = self._stop_reason
        if self.cancelled is not None:
            raise JobCancelled(self.cancelled)
        with self._lock:
            changed_stage = step is not None and stage_of(step) != self._current
            self.fraction = max(self.fraction, fraction)
            now = time.monotonic()
            if step is not None:
                self.step = step
                self._enter(step, now)
            if not (force or changed_stage or now - self._last >= self._min_interval):
                return
            self._last = now
            with self._factory() as db, db.begin():
                if db.get_bind().dialect.name == "postgresql":
                    db.execute(_ASYNC_COMMIT)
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
                    job.stages = self.stages(now)


JobFn = Callable[[Progress], None]
