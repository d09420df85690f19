"""Import a session zip (or folder): validate, analyse, and commit it whole — or leave nothing behind.

The request (`start_import`) reads the upload's directory once and its session.json once, checks the
layout on the names (`vantage.services.import_plan`), so a bad upload is a 4xx at once; it creates the
session row in status `importing` (hidden from every list) and a job holding the plan. The job
(`import_run.run_import`) unpacks and analyses from the plan, moves the image files into the
content-addressed store and commits all rows in one transaction (`import_persist`), flipping the session
to `ready`. On failure the session row and the staging folder are removed (`discard_import`).
An extension (`start_extend`, `import_extend.run_extend`) takes the same path for what it adds.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from vantage.jobs.active import ensure_no_active_job, job_owner
from vantage.jobs.queue import JobQueue
from vantage.services.archive import ZipLimits
from vantage.services.import_extend import run_extend
from vantage.services.import_plan import index_source, plan_extension_source, plan_session_source
from vantage.services.import_run import ImportTicket, run_import, staging_root
from vantage.services.job_work import check_plan
from vantage.services.sessions import create_session_rows, delete_session_rows, get_session
from vantage.settings import Settings
from vantage.store.models import Job, SessionStatus
from vantage.store.models import Session as SessionRow

__all__ = ["ImportTicket", "Imports", "discard_extend", "discard_import", "new_upload_path", "run_extend",
           "run_import", "staging_root", "start_extend", "start_import"]


def new_upload_path(settings: Settings) -> Path:
    """A fresh, not yet existing file name in the staging folder for an incoming zip."""
    root = staging_root(settings)
    root.mkdir(parents=True, exist_ok=True)
    return root / f"upload-{uuid.uuid4().hex}.zip"


def _params(source: Path, owned: bool) -> dict[str, Any]:
    """The job's params: the upload's name in the staging folder (a queue worker finds it there), or the
    path of a source read in place."""
    return {"zip": source.name, **job_owner()} if owned else {"source": str(source), **job_owner()}


def start_import(db: Session, settings: Settings, zip_path: Path, *, is_demo: bool = False,
                 kind: str = "import", owned: bool = True) -> ImportTicket:
    """Create the hidden session and its queued job; the caller commits, then submits `run_import`.

    `zip_path` is a zip (with `owned`, the job's own upload, removed when the job ends) or, `owned=False`,
    a zip or session folder read in place. Its directory (names, sizes, ratios), its session.json and its
    layout (folders, stop ids, file kinds) are checked here, so those errors are a 4xx of the upload itself
    rather than a failed job; what was found is the job's plan.
    """
    limits = ZipLimits(max_total_bytes=settings.max_unzipped_bytes)
    index = index_source(zip_path, limits)
    manifest, plan = plan_session_source(index)
    check_plan(plan, index, settings, manifest.board.cols * manifest.board.rows, manifest.analysis.filters)
    session = create_session_rows(db, manifest, status=SessionStatus.IMPORTING, is_demo=is_demo)
    job = Job(kind=kind, session_id=session.id, step="queued", params=_params(zip_path, owned), plan=plan.to_json())
    db.add(job)
    db.flush()
    return ImportTicket(session.id, job.id, zip_path, staging_root(settings) / job.id, owned)


def discard_import(factory: sessionmaker[Session], ticket: ImportTicket) -> None:
    """Remove the hidden session and the staged files of a failed import."""
    with factory() as db, db.begin():
        session = db.get(SessionRow, ticket.session_id)
        if session is not None and session.status == SessionStatus.IMPORTING:
            delete_session_rows(db, session)
    ticket.discard_upload()


def start_extend(db: Session, settings: Settings, zip_path: Path, session_id: int, *,
                 owned: bool = True) -> ImportTicket:
    """A queued job that adds new locations, bursts or tracker readings to a stored session.

    The upload's directory and layout (what it adds, to which locations) are checked here: a 4xx at once.
    """
    limits = ZipLimits(max_total_bytes=settings.max_unzipped_bytes)
    index = index_source(zip_path, limits)
    session = get_session(db, session_id)
    plan = plan_extension_source(index, {loc.label for loc in session.locations}, session.robot_rotation)
    board = session.board_spec
    check_plan(plan, index, settings, board.cols * board.rows, (session.analysis or {}).get("filters"))
    ensure_no_active_job(db, session_id)
    job = Job(kind="extend", session_id=session.id, step="queued", params=_params(zip_path, owned),
              plan=plan.to_json())
    db.add(job)
    db.flush()
    return ImportTicket(session.id, job.id, zip_path, staging_root(settings) / job.id, owned)


def discard_extend(ticket: ImportTicket) -> None:
    ticket.discard_upload()


class Imports:
    """Starts imports and extensions: creates the (hidden) session and the job, then hands the job to `queue`."""

    def __init__(self, factory: sessionmaker[Session], settings: Settings, queue: JobQueue,
                 live_factory: Callable[[int], Any] | None = None) -> None:
        """`live_factory(session_id)` makes an observer with `log_outcome(label, board, outcome, registration)`
        (the interfaces pass the Rerun live stream, `vantage_viewer.live.live_factory`, when VANTAGE_RERUN_URL
        is set); it is used only when `queue` runs jobs in this process."""
        self.factory, self.settings, self.queue = factory, settings, queue
        self.live_factory = live_factory

    def _live(self, session_id: int) -> Any:
        return self.live_factory(session_id) if self.live_factory and self.queue.runs_here else None

    def extend(self, zip_path: Path, session_id: int, *, owned: bool = True) -> ImportTicket:
        """Queue an extension of a stored session (new locations, bursts, tracker readings)."""
        with self.factory() as db, db.begin():
            ticket = start_extend(db, self.settings, zip_path, session_id, owned=owned)
            self.queue.defer(db, ticket.job_id, zip_path if owned else None)
        live = self._live(ticket.session_id)
        self.queue.submit(
            ticket.job_id,
            lambda progress: run_extend(self.factory, self.settings, ticket, progress, live),
            on_failure=lambda: discard_extend(ticket),
        )
        return ticket

    def start(self, zip_path: Path, *, is_demo: bool = False, owned: bool = True) -> ImportTicket:
        with self.factory() as db, db.begin():
            ticket = start_import(db, self.settings, zip_path, is_demo=is_demo, owned=owned)
            self.queue.defer(db, ticket.job_id, zip_path if owned else None)
        live = self._live(ticket.session_id)
        self.queue.submit(
            ticket.job_id,
            lambda progress: run_import(self.factory, self.settings, ticket, progress, live),
            on_failure=lambda: discard_import(self.factory, ticket),
        )
        return ticket
