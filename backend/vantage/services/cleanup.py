"""Garbage collection of the image store: `Image` rows no view or burst frame names, the files no row names,
and the derived cache of images that are gone.

Deleting a session (or replacing a burst by an extension) leaves its images behind: another session may
share them (the store is content-addressed), so the delete itself does not touch them. `collect_garbage`
takes what nothing uses any more. It runs at start-up (`recover`, below), after a session delete
(`collect_quietly`, best-effort) and as ``vantage db gc``.

Why it cannot take what an import is about to use: an import looks up existing rows by hash and, for those,
skips writing the file; it moves new files into the store *before* it commits the rows naming them. So
the collection

1. holds the store lock exclusively (`vantage.store.files.store_lock`) from its first delete to its last:
   an import's persist step holds it shared, from the hash look-up to the commit, in every process on
   this host;
2. refuses while any job is queued or running, checked in the transaction that deletes the rows, with
   new jobs locked out until it commits (SQLite: ``BEGIN IMMEDIATE``; PostgreSQL: ``LOCK TABLE job``);
3. deletes the rows, reads the paths the remaining rows name in that same transaction, commits, and only
   then deletes the files outside that set.

The cache: ``<data_dir>/cache/undistorted/<image sha256>/…`` (`vantage_viewer.undistort`) is pruned by
*image*: a folder whose image has no row any more goes whole, as does anything else at that level (e.g.
the flat layout of an older version); copies for a re-calibrated camera of a live image stay.
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from sqlalchemy import Select, delete, exists, select, text
from sqlalchemy.orm import Session, sessionmaker

from vantage.errors import ConflictError
from vantage.jobs.active import ensure_no_active_job, fail_interrupted_jobs
from vantage.services.sessions import delete_session_rows, delete_unused_specs
from vantage.settings import Settings
from vantage.store.files import ImageStore, Swept, staging_dir, store_lock
from vantage.store.models import BurstFrame, Image, Job, SessionStatus, View
from vantage.store.models import Session as SessionRow

log = logging.getLogger(__name__)

#: Cache folders under ``<data_dir>/cache`` that hold one folder per image, named by its SHA-256.
PER_IMAGE_CACHES = ("undistorted",)
#: A cache temporary older than this (s) is the leftover of a writer that died.
STALE_TEMP_S = 3600.0
#: Ids per `IN (...)` delete (well under SQLite's and PostgreSQL's parameter limits).
_BATCH = 500


@dataclass(frozen=True)
class CleanupReport:
    """What one collection removed (a dry run: would remove). Bytes are on-disk sizes of the files."""

    dry_run: bool
    rows: int  # Image rows no View or BurstFrame names
    files: int  # files under images/ no remaining row names (those rows' files and crash leftovers)
    bytes: int
    cache_files: int  # files under cache/ of images without a row (and stale temporaries)
    cache_bytes: int
    board_rows: int = 0  # board_spec rows no session names (each import makes its own)
    camera_rows: int = 0  # camera rows no session names

    def as_dict(self) -> dict[str, int | bool]:
        return asdict(self)


def _lock_out_new_jobs(db: Session) -> None:
    """Make the job check and the deletes one step: no job can be queued (or finish) until this commits."""
    dialect = db.get_bind().dialect.name
    if dialect == "sqlite":  # the write lock now, not at the first DELETE (the driver starts lazily)
        db.connection().exec_driver_sql("BEGIN IMMEDIATE")
    elif dialect == "postgresql":  # conflicts with the row lock every INSERT/UPDATE of job takes
        db.execute(text("LOCK TABLE job IN SHARE ROW EXCLUSIVE MODE"))


def _unreferenced() -> Select[int]:
    """Ids of the Image rows no View and no BurstFrame names (the only foreign keys to `image`)."""
    return select(Image.id).where(
        ~exists().where(View.image_id == Image.id), ~exists().where(BurstFrame.image_id == Image.id))


def _sweep_cache(cache_dir: Path, live_hashes: set[str], dry_run: bool, now: float) -> Swept:
    files = size = 0
    for name in PER_IMAGE_CACHES:
        try:
            entries = list(os.scandir(cache_dir / name))
        except FileNotFoundError:
            continue
        for entry in entries:
            if entry.is_dir(follow_symlinks=False) and entry.name in live_hashes:
                doomed = [e for e in os.scandir(entry.path) if e.name.startswith(".")
                          and now - e.stat(follow_symlinks=False).st_mtime > STALE_TEMP_S]
            else:
                doomed = [entry]
            for e in doomed:
                n_files, n_bytes = _tree_size(Path(e.path))
                files, size = files + n_files, size + n_bytes
                if not dry_run:
                    if e.is_dir(follow_symlinks=False):
                        shutil.rmtree(e.path, ignore_errors=True)
                    else:
                        Path(e.path).unlink(missing_ok=True)
    return Swept(files, size)


def _tree_size(path: Path) -> tuple[int, int]:
    """(files, bytes) of a file or of every file under a folder."""
    if not path.is_dir() or path.is_symlink():
        return 1, path.lstat().st_size
    sizes = [p.lstat().st_size for p in path.rglob("*") if not p.is_dir()]
    return len(sizes), sum(sizes)


def collect_garbage(factory: sessionmaker[Session], data_dir: Path, *, dry_run: bool = False,
                    force: bool = False) -> CleanupReport:
    """Delete `Image` rows no view or burst frame names, then the files under ``data_dir/images`` no row
    names, then the per-image cache folders of images without a row.

    Raises ConflictError, deleting nothing, while a job is queued or running or an import holds the store
    lock. `dry_run` takes the same locks and makes the same choices, then rolls back and deletes no file.

    A database with no image row at all next to a store that holds files is most likely another database
    (``VANTAGE_DATABASE_URL`` changed, the data dir kept): then no file is deleted, with a warning, unless
    `force`.
    """
    store = ImageStore(data_dir)
    with store_lock(data_dir, exclusive=True, blocking=False):
        with factory() as db, db.begin():
            _lock_out_new_jobs(db)
            ensure_no_active_job(db)  # of any session
            ids = list(db.scalars(_unreferenced()).all())
            for k in range(0, len(ids), _BATCH):
                db.execute(delete(Image).where(Image.id.in_(ids[k:k + _BATCH])))
            # Left by deleted sessions and failed imports of versions that kept them.
            boards, cameras = delete_unused_specs(db)
            kept = db.execute(select(Image.sha256, Image.path)).all()  # after the deletes, before the commit
            if dry_run:
                db.rollback()
        if not ids and not kept and not force and store.holds_files():
            log.warning("garbage collection: the database names no image at all, but %s holds files; is "
                        "VANTAGE_DATABASE_URL another database than the one they belong to? No file deleted "
                        "(`vantage db gc --force` deletes them)", store.root)
            files = cache = Swept()
        else:
            files = store.remove_orphans({row.path for row in kept}, dry_run=dry_run)
            cache = _sweep_cache(data_dir / "cache", {row.sha256 for row in kept}, dry_run, time.time())
    report = CleanupReport(dry_run, len(ids), files.files, files.bytes, cache.files, cache.bytes, boards, cameras)
    if not dry_run and (report.rows or report.files or report.cache_files or boards or cameras):
        log.info("garbage collection: %d image row(s), %d file(s) (%d bytes), %d cache file(s) (%d bytes), "
                 "%d board and %d camera row(s) removed", report.rows, report.files, report.bytes,
                 report.cache_files, report.cache_bytes, boards, cameras)
    return report


def collect_quietly(factory: sessionmaker[Session], data_dir: Path) -> CleanupReport | None:
    """`collect_garbage`, best-effort (after a session delete): skipped while a job is active, never raises.

    What it skips stays until the next collection (the next delete, start-up or ``vantage db gc``).
    """
    try:
        return collect_garbage(factory, data_dir)
    except ConflictError as exc:
        log.info("garbage collection skipped: %s", exc)
    except Exception:  # the delete it follows has succeeded; a failed clean-up must not turn it into an error
        log.exception("garbage collection failed")
    return None


# --- start-up recovery ----------------------------------------------------------------------------------------


def recover(factory: sessionmaker[Session], settings: Settings) -> dict[str, int]:
    """Start-up clean-up after a crash: fail interrupted jobs, drop hidden sessions and staging, then (no job
    of a live process running) collect garbage: unused image rows, orphan files, cache of gone images."""
    with factory() as db, db.begin():
        failed, alive = fail_interrupted_jobs(db)
        live_sessions = set(db.scalars(select(Job.session_id).where(Job.id.in_(alive))).all())
        hidden = db.scalars(select(SessionRow).where(SessionRow.status == SessionStatus.IMPORTING,
                                                     SessionRow.id.not_in(live_sessions))).all()
        for s in hidden:
            delete_session_rows(db, s)
        n_hidden = len(hidden)
    removed = rows = 0
    if alive:
        # Another process (e.g. `vantage import`) is importing into this data dir: its staged and
        # not-yet-committed files must stay; only the dead jobs' staging folders go.
        for job_id in failed:
            shutil.rmtree(staging_dir(settings.data_dir) / job_id, ignore_errors=True)
        log.warning("jobs %s of a live process are running; staging and orphan sweep skipped", ", ".join(alive))
    else:
        shutil.rmtree(staging_dir(settings.data_dir), ignore_errors=True)
        collected = collect_quietly(factory, settings.data_dir)  # unused images, orphans, cache
        removed, rows = (collected.files, collected.rows) if collected else (0, 0)
    if failed or n_hidden:
        log.warning("recovered after an unclean stop: %d job(s) failed, %d hidden session(s) removed",
                    len(failed), n_hidden)
    return {"jobs_failed": len(failed), "sessions_removed": n_hidden, "files_removed": removed, "images_removed": rows}
