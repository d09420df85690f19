"""Import a session zip: validate, analyse, and commit it whole — or leave nothing behind.

The request (`start_import`) reads only `session.json` from the zip, so a bad manifest is a 4xx at
once; it creates the session row in status `importing` (hidden from every list) and a job. The job
(`run_import`) extracts into a staging folder, analyses every location, moves the image files into the
content-addressed store and commits all rows in one transaction, flipping the session to `ready`.
On failure the session row and the staging folder are removed (`discard_import`).
"""

from __future__ import annotations

import logging
import os
import shutil
import uuid
import zipfile
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from vantage.core.calibration import CalibrationOptions
from vantage.core.formats import detect_format, read_model
from vantage.core.tables import read_points
from vantage.errors import InvalidInputError
from vantage.services import analysis
from vantage.services.archive import ZipLimits, extract_session_zip
from vantage.services.jobs import JobRunner, Progress, fail_interrupted_jobs
from vantage.services.manifest import MANIFEST_NAME, Manifest, SessionFolder, parse_manifest, scan_folder
from vantage.services.sessions import create_session_rows
from vantage.settings import Settings
from vantage.store.files import ImageStore, StoredFile
from vantage.store.models import (
    BurstFrame,
    CameraLocation,
    Image,
    Job,
    SessionStatus,
    TrackerReading,
)
from vantage.store.models import Session as SessionRow

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ImportTicket:
    session_id: int
    job_id: str
    zip_path: Path
    staging_dir: Path


def staging_root(settings: Settings) -> Path:
    return settings.data_dir / "staging"


def new_upload_path(settings: Settings) -> Path:
    """A fresh, not yet existing file name in the staging folder for an incoming zip."""
    root = staging_root(settings)
    root.mkdir(parents=True, exist_ok=True)
    return root / f"upload-{uuid.uuid4().hex}.zip"


def read_manifest_from_zip(zip_path: Path) -> Manifest:
    """Validate `session.json` inside the zip without extracting anything else."""
    try:
        with zipfile.ZipFile(zip_path) as z:
            names = [n for n in z.namelist() if n.rstrip("/").split("/")[-1] == MANIFEST_NAME]
            names.sort(key=lambda n: n.count("/"))
            if not names or names[0].count("/") > 1:
                raise InvalidInputError(f"no {MANIFEST_NAME} at the top of the zip (or in its single top folder)")
            info = z.getinfo(names[0])
            if info.file_size > 1 << 20:
                raise InvalidInputError(f"{MANIFEST_NAME} is {info.file_size} bytes; at most 1 MiB expected")
            return parse_manifest(z.read(info))
    except zipfile.BadZipFile as exc:
        raise InvalidInputError(f"upload is not a readable zip archive ({exc}); was it truncated?") from None


def start_import(db: Session, settings: Settings, zip_path: Path, *, is_demo: bool = False,
                 kind: str = "import") -> ImportTicket:
    """Create the hidden session and its queued job; the caller commits, then submits `run_import`."""
    manifest = read_manifest_from_zip(zip_path)
    session = create_session_rows(db, manifest, status=SessionStatus.IMPORTING, is_demo=is_demo)
    job = Job(kind=kind, session_id=session.id, step="queued", params={"zip": zip_path.name})
    db.add(job)
    db.flush()
    return ImportTicket(session.id, job.id, zip_path, staging_root(settings) / job.id)


def discard_import(factory: sessionmaker[Session], ticket: ImportTicket) -> None:
    """Remove the hidden session and the staged files of a failed import."""
    with factory() as db, db.begin():
        session = db.get(SessionRow, ticket.session_id)
        if session is not None and session.status == SessionStatus.IMPORTING:
            db.delete(session)
    shutil.rmtree(ticket.staging_dir, ignore_errors=True)
    ticket.zip_path.unlink(missing_ok=True)


def _tracker(folder: SessionFolder) -> dict[str, np.ndarray]:
    if folder.tracker_csv is None:
        return {}
    pts = read_points(folder.root / folder.tracker_csv)
    stops_seen = {s for loc in folder.locations.values() for s in loc.images} | {
        v for loc in folder.locations.values() for v in loc.bursts}
    unmatched = [s for s in pts.stops if s not in stops_seen]
    if unmatched and any(loc.images for loc in folder.locations.values()):
        raise InvalidInputError(
            f"tracker.csv: stop(s) {', '.join(unmatched[:5])} match no image of any location "
            f"(stops with images: {', '.join(sorted(stops_seen)[:8])})"
        )
    return {s: pts.points_mm[i] for i, s in enumerate(pts.stops)}


def analyse_folder(folder: SessionFolder, settings: Settings, progress: Progress,
                   live: Any = None) -> dict[str, Any]:
    """Analyse every location of `folder`; returns per location its outcome, registration, study."""
    m = folder.manifest
    board = analysis.board_from_manifest(m.board)
    options = CalibrationOptions(dist_model=m.analysis.dist_model)
    tracker = _tracker(folder)
    images = {(label, stop): folder.root / rel for label, loc in folder.locations.items()
              for stop, rel in loc.images.items()}
    progress(0.05, f"detecting the board in {len(images)} images")

    def on_detect(done: int, total: int) -> None:
        progress(0.05 + 0.6 * done / max(total, 1), f"detecting the board: {done}/{total} images")

    detections = analysis.detect_many(
        images, board, detector=m.analysis.detector, workers=settings.workers,
        max_pixels=int(settings.max_image_megapixels * 1e6), progress=on_detect,
    )
    n_loc = len(m.locations)
    done = [0]

    def one_location(loc_in: Any) -> dict[str, Any]:
        files = folder.locations[loc_in.label]
        if files.calibration is not None:
            path = folder.root / files.calibration
            fmt = detect_format(path.read_bytes(), path.name)
            model = read_model(path, fmt)
            outcome = analysis.location_from_model(loc_in.label, board, model, fmt)
        else:
            dets = {stop: detections[(loc_in.label, stop)] for stop in files.images}
            corners, failures, size = analysis.detections_to_corners(loc_in.label, dets)
            outcome = analysis.solve_location(loc_in.label, board, corners, size, failures, options)
        registration = analysis.register_location(board, outcome, tracker, m.analysis.registration) if tracker else None
        done[0] += 1
        progress(0.65 + 0.15 * done[0] / n_loc, f"calibrated {loc_in.label} ({done[0]}/{n_loc})")
        return {"outcome": outcome, "registration": registration, "study": None}

    # Locations are independent and OpenCV releases the GIL in calibrateCamera, so `workers` threads
    # share the cores. The averaging studies then run one location at a time and one detection at a time:
    # one decoded burst in memory (39 MB for 32 frames of 1280×960), and one findChessboardCornersSB
    # (≈ 60 MB of working memory each at that size). Two studies in parallel, or two threads per study,
    # took the import of a 547 MiB zip of bursts to 400–420 MiB peak RSS.
    progress(0.65, f"calibrating {n_loc} location(s)")
    if settings.workers <= 1 or n_loc <= 1:
        outcomes = [one_location(loc_in) for loc_in in m.locations]
    else:
        with ThreadPoolExecutor(max_workers=min(settings.workers, n_loc), thread_name_prefix="vantage-loc") as pool:
            outcomes = list(pool.map(one_location, m.locations))
    for i, (loc_in, r) in enumerate(zip(m.locations, outcomes, strict=True)):
        bursts = folder.locations[loc_in.label].bursts
        if bursts:
            progress(0.8 + 0.1 * i / n_loc, f"averaging study at {loc_in.label}")
            r["study"] = analysis.averaging_study(board, r["outcome"].model,
                                                  {s: [folder.root / p for p in ps] for s, ps in bursts.items()},
                                                  tracker or None, method=m.analysis.registration, workers=1)
    results: dict[str, Any] = {}
    for loc_in, r in zip(m.locations, outcomes, strict=True):
        if live is not None:
            live.log_outcome(loc_in.label, board, r["outcome"], r["registration"])
        results[loc_in.label] = r
    return {"board": board, "tracker": tracker, "locations": results}


class StagedFiles:
    """The image files of a staged import, hashed and fsynced in a background thread while the analysis
    runs (I/O and hashlib release the GIL), so `persist_folder` only renames them into the store."""

    def __init__(self, store: ImageStore, paths: list[Path]) -> None:
        self.store = store
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vantage-stage")
        self._futures = {p: self._pool.submit(self._prepare, p) for p in paths}

    def _prepare(self, path: Path) -> StoredFile:
        info = self.store.describe(path)
        with open(path, "rb") as f:
            os.fsync(f.fileno())  # the data is on disk before the rows naming it are committed
        return info

    def info(self, path: Path) -> StoredFile:
        future = self._futures.get(path)
        return future.result() if future is not None else self.store.describe(path)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _store_files(staged: StagedFiles, db: Session, paths: list[Path], width_height: dict[Path, tuple[int, int]]
                 ) -> dict[Path, int]:
    """Move files into the store and return their Image row ids (rows reused when the content exists)."""
    infos = {path: staged.info(path) for path in paths}
    shas = sorted({i.sha256 for i in infos.values()})
    rows = {r.sha256: r for chunk in range(0, len(shas), 500)
            for r in db.scalars(select(Image).where(Image.sha256.in_(shas[chunk:chunk + 500])))}
    ids: dict[Path, int] = {}
    for path in paths:
        info = infos[path]
        row = rows.get(info.sha256)
        if row is None:
            staged.store.move_in(path, info)
            w, h = width_height.get(path, (0, 0))
            row = Image(sha256=info.sha256, size_bytes=info.size_bytes, path=info.rel_path,
                        media_type=info.media_type, width=w, height=h)
            db.add(row)
            rows[info.sha256] = row
    db.flush()
    for path in paths:
        ids[path] = rows[infos[path].sha256].id
    return ids


def run_import(factory: sessionmaker[Session], settings: Settings, ticket: ImportTicket, progress: Progress,
               live: Any = None) -> None:
    """The import job: extract, analyse, store files, commit rows. Raises on any bad input."""
    progress(0.01, "unpacking the zip")
    limits = ZipLimits(max_total_bytes=settings.max_unzipped_bytes)
    root = extract_session_zip(ticket.zip_path, ticket.staging_dir / "tree", limits)
    folder = scan_folder(root)
    staged = StagedFiles(ImageStore(settings.data_dir), _image_paths(folder))
    try:
        result = analyse_folder(folder, settings, progress, live)
        progress(0.92, "storing images and results")
        with factory() as db, db.begin():
            session = db.get(SessionRow, ticket.session_id)
            if session is None:
                raise InvalidInputError(f"session {ticket.session_id} was deleted during its import")
            persist_folder(db, staged, session, folder, result)
            session.status = SessionStatus.READY
    finally:
        staged.close()
    shutil.rmtree(ticket.staging_dir, ignore_errors=True)
    ticket.zip_path.unlink(missing_ok=True)


def _image_paths(folder: SessionFolder) -> list[Path]:
    """Every stop image and burst frame of `folder`, in the order `persist_folder` stores them."""
    out: list[Path] = []
    for files in folder.locations.values():
        out += [folder.root / rel for rel in files.images.values()]
        out += [folder.root / p for rels in files.bursts.values() for p in rels]
    return out


def persist_folder(db: Session, staged: StagedFiles, session: SessionRow, folder: SessionFolder,
                   result: dict[str, Any]) -> None:
    m = folder.manifest
    existing = {loc.label for loc in session.locations}
    clash = sorted(existing & {loc.label for loc in m.locations})
    if clash:
        raise InvalidInputError(f"session {session.id} already has location(s) {', '.join(clash)}")
    for stop, point in result["tracker"].items():
        prior = next((t for t in session.tracker_readings if t.stop_id == stop), None)
        if prior is None:
            session.tracker_readings.append(TrackerReading(stop_id=stop, x_mm=float(point[0]), y_mm=float(point[1]),
                                                           z_mm=float(point[2])))
        else:
            prior.x_mm, prior.y_mm, prior.z_mm = (float(x) for x in point)
    for loc_in in m.locations:
        files = folder.locations[loc_in.label]
        r = result["locations"][loc_in.label]
        outcome = r["outcome"]
        pos = loc_in.position_mm
        location = CameraLocation(
            label=loc_in.label, d_mm=loc_in.d_mm, is_reference=loc_in.reference,
            position_x_mm=pos[0] if pos else None, position_y_mm=pos[1] if pos else None,
            position_z_mm=pos[2] if pos else None,
        )
        session.locations.append(location)
        paths = [folder.root / rel for rel in files.images.values()]
        sizes = {p: outcome.image_size for p in paths}
        ids = _store_files(staged, db, paths, sizes)
        image_ids = {stop: ids[folder.root / rel] for stop, rel in files.images.items()}
        analysis.apply_outcome(location, outcome, image_ids)
        analysis.apply_registration(location, r["registration"])
        if r["study"] is not None:
            analysis.apply_averaging(location, r["study"])
        for stop, rels in files.bursts.items():
            burst_paths = [folder.root / p for p in rels]
            bids = _store_files(staged, db, burst_paths, {p: outcome.image_size for p in burst_paths})
            for k, p in enumerate(burst_paths):
                location.burst_frames.append(BurstFrame(stop_id=stop, frame_index=k, image_id=bids[p]))
    db.flush()


class Imports:
    """Starts imports: creates the hidden session and job, then runs the job on the runner."""

    def __init__(self, factory: sessionmaker[Session], settings: Settings, runner: JobRunner,
                 live_factory: Callable[[int], Any] | None = None) -> None:
        """`live_factory(session_id)` makes an observer with `log_outcome(label, board, outcome, registration)`
        (the interfaces pass the Rerun live stream when VANTAGE_RERUN_URL is set)."""
        self.factory, self.settings, self.runner = factory, settings, runner
        self.live_factory = live_factory

    def start(self, zip_path: Path, *, is_demo: bool = False) -> ImportTicket:
        with self.factory() as db, db.begin():
            ticket = start_import(db, self.settings, zip_path, is_demo=is_demo)
        live = self.live_factory(ticket.session_id) if self.live_factory else None
        self.runner.submit(
            ticket.job_id,
            lambda progress: run_import(self.factory, self.settings, ticket, progress, live),
            on_failure=lambda: discard_import(self.factory, ticket),
        )
        return ticket


def recover(factory: sessionmaker[Session], settings: Settings) -> dict[str, int]:
    """Start-up clean-up after a crash: fail interrupted jobs, drop hidden sessions, staging and orphans."""
    with factory() as db, db.begin():
        failed = fail_interrupted_jobs(db)
        hidden = db.scalars(select(SessionRow).where(SessionRow.status == SessionStatus.IMPORTING)).all()
        for s in hidden:
            db.delete(s)
        n_hidden = len(hidden)
    shutil.rmtree(staging_root(settings), ignore_errors=True)
    with factory() as db:
        referenced = set(db.scalars(select(Image.path)).all())
    removed = ImageStore(settings.data_dir).remove_orphans(referenced)
    if failed or n_hidden or removed:
        log.warning("recovered after an unclean stop: %d job(s) failed, %d hidden session(s) and %d orphan "
                    "file(s) removed", len(failed), n_hidden, removed)
    return {"jobs_failed": len(failed), "sessions_removed": n_hidden, "files_removed": removed}
