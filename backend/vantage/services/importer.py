"""Import a session zip: validate, analyse, and commit it whole — or leave nothing behind.

The request (`start_import`) reads only `session.json` from the zip, so a bad manifest is a 4xx at
once; it creates the session row in status `importing` (hidden from every list) and a job. The job
(`run_import`) extracts into a staging folder, analyses every location, moves the image files into the
content-addressed store and commits all rows in one transaction, flipping the session to `ready`.
On failure the session row and the staging folder are removed (`discard_import`).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import tempfile
import uuid
import zipfile
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any, TypeVar

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from vantage.core import resampling
from vantage.core.board import Board
from vantage.core.calibration import CalibrationOptions
from vantage.core.filters import DEFAULT_FILTERS, FilterSpec
from vantage.core.formats import detect_format, read_file_board, read_model
from vantage.core.robot_pose import RobotPoses, check_stops, read_robot_poses
from vantage.core.tables import read_points
from vantage.errors import ConflictError, InvalidInputError
from vantage.services import analysis, cleanup, resolve
from vantage.services import handeye as handeye_svc
from vantage.services import intrinsics as intrinsics_svc
from vantage.services.archive import ZipExtraction, ZipLimits, extract_session_zip, extract_skeleton, inspect_zip
from vantage.services.calibrations import MAX_CALIBRATION_BYTES
from vantage.services.jobs import JobRunner, Progress, fail_interrupted_jobs, job_owner
from vantage.services.manifest import (
    MANIFEST_NAME,
    LocationFiles,
    LocationIn,
    Manifest,
    SessionFolder,
    parse_manifest,
    scan_extension,
    scan_folder,
)
from vantage.services.sessions import active_job, create_session_rows, delete_session_rows, get_session
from vantage.settings import Settings
from vantage.store.files import ImageStore, StoredFile, store_lock
from vantage.store.models import (
    BurstFrame,
    CameraLocation,
    Image,
    Job,
    SessionStatus,
    TrackerReading,
)
from vantage.store.models import Session as SessionRow
from vantage.store.results import location_result, put_location_result

log = logging.getLogger(__name__)

T = TypeVar("T")
#: `ready(path)` returns `path` once the file is on disk (see `ZipExtraction.ready`).
Ready = Callable[[Path], Path]


def _on_disk(path: Path) -> Path:
    return path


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


def check_layout(settings: Settings, zip_path: Path, limits: ZipLimits, scan: Callable[[Path], T]) -> T:
    """Run a folder scanner (`scan_folder`, `scan_extension`) on the zip's skeleton and return what it
    found (its paths relative to the skeleton's root, which is gone on return): layout errors (an
    undeclared folder, two images of one stop, an unsupported file) raise here, naming the file."""
    staging = staging_root(settings)
    staging.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=staging, prefix="layout-") as tmp:
        return scan(extract_skeleton(zip_path, Path(tmp) / "tree", limits))


def extraction_order(folder: SessionFolder) -> list[PurePosixPath]:
    """The zip entries the analysis reads, in the order it reads them (manifest, tracker, calibrations,
    images location by location, then bursts), for `ZipExtraction(first=...)`."""
    rels: list[Path] = [Path(MANIFEST_NAME)] + ([folder.tracker_csv] if folder.tracker_csv else [])
    rels += [folder.robot_csv] if folder.robot_csv else []
    rels += [f.calibration for f in folder.locations.values() if f.calibration is not None]
    rels += ([folder.intrinsics_file] if folder.intrinsics_file else []) + list(folder.intrinsics_images.values())
    rels += [rel for loc in folder.manifest.locations for rel in folder.locations[loc.label].images.values()]
    rels += [rel for loc in folder.manifest.locations for ps in folder.locations[loc.label].bursts.values()
             for rel in ps]
    return [PurePosixPath(r.as_posix()) for r in rels]


def start_import(db: Session, settings: Settings, zip_path: Path, *, is_demo: bool = False,
                 kind: str = "import") -> ImportTicket:
    """Create the hidden session and its queued job; the caller commits, then submits `run_import`.

    The zip's directory (names, sizes, ratios), its session.json and its layout (folders, stop ids, file
    kinds) are checked here, so those errors are a 4xx of the upload itself rather than a failed job.
    """
    limits = ZipLimits(max_total_bytes=settings.max_unzipped_bytes)
    inspect_zip(zip_path, limits)
    manifest = read_manifest_from_zip(zip_path)
    check_layout(settings, zip_path, limits, scan_folder)
    session = create_session_rows(db, manifest, status=SessionStatus.IMPORTING, is_demo=is_demo)
    job = Job(kind=kind, session_id=session.id, step="queued", params={"zip": zip_path.name, **job_owner()})
    db.add(job)
    db.flush()
    return ImportTicket(session.id, job.id, zip_path, staging_root(settings) / job.id)


def discard_import(factory: sessionmaker[Session], ticket: ImportTicket) -> None:
    """Remove the hidden session and the staged files of a failed import."""
    with factory() as db, db.begin():
        session = db.get(SessionRow, ticket.session_id)
        if session is not None and session.status == SessionStatus.IMPORTING:
            delete_session_rows(db, session)
    shutil.rmtree(ticket.staging_dir, ignore_errors=True)
    ticket.zip_path.unlink(missing_ok=True)


def _tracker(folder: SessionFolder, ready: Ready = _on_disk) -> dict[str, np.ndarray]:
    if folder.tracker_csv is None:
        return {}
    pts = read_points(ready(folder.root / folder.tracker_csv), strict_columns=True)
    stops_seen = {s for loc in folder.locations.values() for s in loc.images} | {
        v for loc in folder.locations.values() for v in loc.bursts}
    unmatched = [s for s in pts.stops if s not in stops_seen]
    if unmatched and any(loc.images for loc in folder.locations.values()):
        raise InvalidInputError(
            f"tracker.csv: stop(s) {', '.join(unmatched[:5])} match no image of any location "
            f"(stops with images: {', '.join(sorted(stops_seen)[:8])})"
        )
    return {s: pts.points_mm[i] for i, s in enumerate(pts.stops)}


def _robot(folder: SessionFolder, ready: Ready = _on_disk) -> RobotPoses | None:
    """robot.csv's flange poses, in the convention of session.json's robot block; each stop must have an image."""
    if folder.robot_csv is None or folder.manifest.robot is None:
        return None
    poses = read_robot_poses(ready(folder.root / folder.robot_csv), folder.manifest.robot.rotation)
    check_stops(poses, {s for loc in folder.locations.values() for s in loc.images} | {
        s for loc in folder.locations.values() if loc.calibration is not None for s in poses.stops})
    return poses


@dataclass(frozen=True)
class AnalysisOptions:
    detector: str
    options: CalibrationOptions
    registration: str
    filters: tuple[FilterSpec, ...] = DEFAULT_FILTERS
    #: `analysis.intrinsics` (vantage.services.intrinsics); sessions stored before it were per_location.
    intrinsics: str = "per_location"
    #: Jackknife groups of the resampled σ (0: no resampling), `vantage.core.resampling.DEFAULT_GROUPS`.
    resample: int = resampling.DEFAULT_GROUPS
    #: In `file` mode: the intrinsics file, or the intrinsics image set (stop → path), under the root.
    intrinsics_file: Path | None = None
    intrinsics_images: dict[str, Path] | None = None


def analyse_locations(
    root: Path, locations: list[LocationIn], files: dict[str, LocationFiles], board: Board, opts: AnalysisOptions,
    tracker: dict[str, np.ndarray], settings: Settings, progress: Progress, live: Any = None,
    span: tuple[float, float] = (0.05, 0.9), ready: Ready = _on_disk, image_size: tuple[int, int] | None = None,
    robot: dict[str, np.ndarray] | None = None,
) -> dict[str, Any]:
    """Detect, calibrate, register and study each of `locations` (their files under `root`; `ready(path)`
    blocks until a file is on disk, for an extraction still running). A location's calibration file must
    match `image_size` (w, h) px when the session states it, and the size of the other locations' images.
    With `robot` (stop → base_from_flange, mm) also the hand-eye calibration, under the final camera model.

    Returns label → {"outcome", "registration", "study", "handeye"}; progress runs over `span`.
    """
    lo, hi = span
    images = {(loc.label, stop): root / rel for loc in locations for stop, rel in files[loc.label].images.items()}
    images.update({(intrinsics_svc.INTRINSICS_KEY, stop): root / rel
                   for stop, rel in (opts.intrinsics_images or {}).items()})
    progress(lo, f"detecting the board in {len(images)} images")

    def on_detect(done: int, total: int) -> None:
        progress(lo + 0.7 * (hi - lo) * done / max(total, 1), f"detecting the board: {done}/{total} images")

    detections = analysis.detect_many(images, board, detector=opts.detector, workers=settings.workers,
                                      max_pixels=int(settings.max_image_megapixels * 1e6), progress=on_detect,
                                      ready=ready)
    def solve(loc_in: LocationIn) -> tuple[Any, Any, Any]:
        """(outcome, registration, hand-eye) of one location: its calibration (from the images or its file)
        and ΔY."""
        f = files[loc_in.label]
        if f.calibration is not None:
            path = ready(root / f.calibration)
            if path.stat().st_size > MAX_CALIBRATION_BYTES:
                raise InvalidInputError(f"{f.calibration}: {path.stat().st_size} bytes; a calibration file may "
                                        f"have at most {MAX_CALIBRATION_BYTES >> 20} MiB")
            data = path.read_bytes()
            fmt = detect_format(data, path.name)
            model = read_model(path, fmt)
            analysis.check_imported_calibration(loc_in.label, f"{loc_in.label}/{path.name}", model,
                                                read_file_board(data, fmt), board, image_size,
                                                "session.json's camera")
            outcome = analysis.location_from_model(loc_in.label, board, model, fmt)
        else:
            dets = {stop: detections[(loc_in.label, stop)] for stop in f.images}
            corners, failures, size = analysis.detections_to_corners(loc_in.label, dets)
            notes = analysis.detection_notes(dets, board)
            try:
                outcome = analysis.solve_location(loc_in.label, board, corners, size, failures, opts.options,
                                                  exclude=loc_in.exclude, notes=notes, resample=opts.resample,
                                                  dy_sigma=opts.intrinsics == "per_location")
            except InvalidInputError as exc:
                hint = next((n for n in notes if "looks too small" in n), None)
                raise InvalidInputError(f"{exc}; {hint}" if hint else str(exc)) from exc
        return outcome

    n = len(locations)
    progress(lo + 0.7 * (hi - lo), f"calibrating {n} location(s)")
    # Calibrations on VANTAGE_WORKERS threads (OpenCV releases the GIL); results are taken in manifest
    # order, so the error reported is the first failing location's, as with one thread.
    with ThreadPoolExecutor(max_workers=max(1, min(settings.workers, n)), thread_name_prefix="vantage-solve") as pool:
        solved = [pool.submit(solve, loc_in) for loc_in in locations]
        try:
            solved_outcomes = [fut.result() for fut in solved]
        finally:
            for fut in solved:
                fut.cancel()
    from_images = {loc_in.label: o.image_size for loc_in, o in zip(locations, solved_outcomes, strict=True)
                   if files[loc_in.label].calibration is None}
    for loc_in, o in zip(locations, solved_outcomes, strict=True):
        cal = files[loc_in.label].calibration
        if cal is not None and from_images:
            label, size = next(iter(from_images.items()))
            analysis.check_imported_calibration(loc_in.label, f"{loc_in.label}/{cal.name}", o.model, None, board,
                                                size, f"the images of location {label}")
    progress(lo + 0.72 * (hi - lo), f"intrinsics: {opts.intrinsics}")
    file_shared = _file_model(root, board, opts, detections, solved_outcomes, ready)
    solved_outcomes = intrinsics_svc.apply_mode(opts.intrinsics, board, solved_outcomes, opts.options, opts.resample,
                                                file_shared)
    outcomes = []
    for outcome in solved_outcomes:
        registration = analysis.register_location(board, outcome, tracker, opts.registration) if tracker else None
        outcome = analysis.with_error_sigma(board, outcome, tracker, registration)
        handeye = handeye_svc.solve(board, outcome.model, handeye_svc.views_of_outcome(outcome), robot or {},
                                    tracker, outcome.std) if robot else None
        outcomes.append((outcome, registration, handeye))
    results: dict[str, Any] = {}
    for i, (loc_in, (outcome, registration, handeye)) in enumerate(zip(locations, outcomes, strict=True)):
        f = files[loc_in.label]
        study = None
        if f.bursts:  # one study at a time (each on VANTAGE_WORKERS threads): one decoded burst in memory
            progress(lo + (hi - lo) * (0.75 + 0.25 * i / n), f"averaging study at {loc_in.label}")
            study = analysis.averaging_study(board, outcome.model, {s: [ready(root / p) for p in ps]
                                                                    for s, ps in f.bursts.items()},
                                             tracker or None, method=opts.registration,
                                             workers=settings.workers)
            progress(lo + (hi - lo) * (0.75 + 0.25 * (i + 0.5) / n), f"filter study at {loc_in.label}")
            filters = analysis.filter_study(board, outcome.model, {s: [ready(root / p) for p in ps]
                                                                   for s, ps in f.bursts.items()},
                                            tracker or None, opts.filters, method=opts.registration,
                                            workers=settings.workers)
        if live is not None:
            live.log_outcome(loc_in.label, board, outcome, registration)
        results[loc_in.label] = {"outcome": outcome, "registration": registration, "study": study,
                                 "filters": filters if f.bursts else None, "handeye": handeye}
    return results


def _file_model(root: Path, board: Board, opts: AnalysisOptions, detections: dict[tuple[str, str], Any],
                outcomes: list[Any], ready: Ready) -> intrinsics_svc.SharedModel | None:
    """The camera model of `file` mode: the intrinsics file, or a calibration of the intrinsics image set."""
    if opts.intrinsics != "file":
        return None
    sizes = sorted({o.image_size for o in outcomes})
    if len(sizes) != 1:
        raise InvalidInputError("analysis.intrinsics 'file': the locations' images must share one size, got "
                                + ", ".join(f"{w}×{h}" for w, h in sizes))
    if opts.intrinsics_file is not None:
        return intrinsics_svc.file_model(ready(root / opts.intrinsics_file), sizes[0], opts.intrinsics_file.name)
    dets = {stop: d for (key, stop), d in detections.items() if key == intrinsics_svc.INTRINSICS_KEY}
    unreadable = sorted(s for s, d in dets.items() if d.reason == "unreadable")
    if unreadable:
        raise InvalidInputError(f"intrinsics/{unreadable[0]}: {dets[unreadable[0]].message}")
    return intrinsics_svc.image_set_model(board, dets, sizes[0], opts.options, opts.resample)


def analyse_folder(folder: SessionFolder, settings: Settings, progress: Progress,
                   live: Any = None, ready: Ready = _on_disk) -> dict[str, Any]:
    """Analyse every location of `folder`; returns the board, tracker points and per-location results."""
    m = folder.manifest
    board = analysis.board_from_manifest(m.board)
    opts = AnalysisOptions(m.analysis.detector, CalibrationOptions(dist_model=m.analysis.dist_model),
                           m.analysis.registration, analysis.filters_of(m.analysis.model_dump()),
                           intrinsics=m.analysis.intrinsics, resample=settings.resample,
                           intrinsics_file=folder.intrinsics_file, intrinsics_images=folder.intrinsics_images)
    tracker = _tracker(folder, ready)
    size = (m.camera.width_px, m.camera.height_px) if m.camera.width_px and m.camera.height_px else None
    robot = _robot(folder, ready)
    results = analyse_locations(folder.root, m.locations, folder.locations, board, opts, tracker, settings,
                                progress, live, ready=ready, image_size=size, robot=robot.by_stop() if robot else None)
    return {"board": board, "tracker": tracker, "locations": results, "robot": robot}


class StagedFiles:
    """Hashes and fsyncs extracted files in a background thread while the analysis runs, so that storing
    them afterwards is a rename into the content-addressed store (`ImageStore.move_in`), not a copy.

    Use as a context manager: leaving it cancels what has not started and waits for what has.
    """

    def __init__(self, store: ImageStore, paths: list[Path], ready: Ready = _on_disk) -> None:
        self.store, self._ready = store, ready
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vantage-stage")
        self._futures = {p: self._pool.submit(self._prepare, p) for p in paths}

    def _prepare(self, path: Path) -> StoredFile:
        info = self.store.describe(self._ready(path))
        with open(path, "rb") as f:
            os.fsync(f.fileno())  # durable before a rename puts it where a committed row names it
        return info

    def info(self, path: Path) -> StoredFile:
        """The file's description, once it is hashed and on disk (raises what describing it raised)."""
        fut = self._futures.get(path)
        return fut.result() if fut is not None else self._prepare(path)

    def __enter__(self) -> StagedFiles:
        return self

    def __exit__(self, *exc: object) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


#: Hashes per `IN (...)` lookup of stored images (well under SQLite's and PostgreSQL's parameter limits).
_LOOKUP_BATCH = 500


def _store_files(store: ImageStore, db: Session, paths: list[Path], width_height: dict[Path, tuple[int, int]],
                 staged: StagedFiles | None = None) -> dict[Path, int]:
    """Put files into the store and return their Image row ids (rows reused when the content exists).

    Staged files (hashed and fsynced by `staged`) are renamed into the store; others are copied.
    """
    infos = {p: staged.info(p) if staged is not None else store.describe(p) for p in paths}
    hashes = sorted({i.sha256 for i in infos.values()})
    known: dict[str, int] = {}
    for k in range(0, len(hashes), _LOOKUP_BATCH):
        chunk = hashes[k:k + _LOOKUP_BATCH]
        known.update(db.execute(select(Image.sha256, Image.id).where(Image.sha256.in_(chunk))).all())
    new: dict[str, Image] = {}
    for path in paths:
        info = infos[path]
        if info.sha256 in known or info.sha256 in new:
            continue
        if staged is not None:
            store.move_in(path, info)
        else:
            store.put(path, info)
        w, h = width_height.get(path, (0, 0))
        new[info.sha256] = Image(sha256=info.sha256, size_bytes=info.size_bytes, path=info.rel_path,
                                 media_type=info.media_type, width=w, height=h)
        db.add(new[info.sha256])
    db.flush()
    return {p: known[i.sha256] if i.sha256 in known else new[i.sha256].id for p, i in infos.items()}


def run_import(factory: sessionmaker[Session], settings: Settings, ticket: ImportTicket, progress: Progress,
               live: Any = None, claim: Callable[[Session], None] | None = None) -> None:
    """The import job: extract, analyse, store files, commit rows. Raises on any bad input.

    `claim(db)`, when given, runs first in the transaction that commits the rows (the task queue marks
    the job done there, so that a rerun after a lost worker can tell the rows are in)."""
    progress(0.01, "unpacking the zip")
    limits = ZipLimits(max_total_bytes=settings.max_unzipped_bytes)
    layout = check_layout(settings, ticket.zip_path, limits, scan_folder)
    # Detection starts on the first images while the rest are still being unpacked.
    tree = ticket.staging_dir / "tree"
    extraction = ZipExtraction(ticket.zip_path, tree, limits, settings.workers, first=extraction_order(layout))
    try:
        folder = dataclasses.replace(layout, root=tree)
        store = ImageStore(settings.data_dir)
        with StagedFiles(store, folder_files(folder), extraction.ready) as staged:
            try:
                result = analyse_folder(folder, settings, progress, live, extraction.ready)
                extraction.wait_all()  # every file written (and any late extraction error raised)
            except BaseException:
                extraction.close()  # before the stager waits for files that will not come
                raise
            progress(0.92, "storing images and results")
            with store_lock(settings.data_dir), factory() as db, db.begin():  # no garbage collection meanwhile
                if claim is not None:
                    claim(db)
                session = db.get(SessionRow, ticket.session_id)
                if session is None:
                    raise InvalidInputError(f"session {ticket.session_id} was deleted during its import")
                persist_folder(db, store, session, folder, result, staged)
                session.status = SessionStatus.READY
    finally:
        extraction.close()
    shutil.rmtree(ticket.staging_dir, ignore_errors=True)
    ticket.zip_path.unlink(missing_ok=True)


def _put_tracker(session: SessionRow, tracker: dict[str, np.ndarray]) -> None:
    for stop, point in tracker.items():
        prior = next((t for t in session.tracker_readings if t.stop_id == stop), None)
        x, y, z = (float(v) for v in point)
        if prior is None:
            session.tracker_readings.append(TrackerReading(stop_id=stop, x_mm=x, y_mm=y, z_mm=z))
        else:
            prior.x_mm, prior.y_mm, prior.z_mm = x, y, z


def folder_files(folder: SessionFolder) -> list[Path]:
    """Every image and burst frame of `folder` (absolute paths), in a stable order."""
    out: list[Path] = []
    for loc in folder.manifest.locations:
        f = folder.locations[loc.label]
        out += [folder.root / rel for rel in f.images.values()]
        out += [folder.root / rel for rels in f.bursts.values() for rel in rels]
    return out


def _put_bursts(db: Session, store: ImageStore, location: CameraLocation, root: Path,
                bursts: dict[str, list[Path]], size: tuple[int, int], staged: StagedFiles | None = None) -> None:
    for stop, rels in bursts.items():
        for frame in [f for f in location.burst_frames if f.stop_id == stop]:
            location.burst_frames.remove(frame)  # a new burst of a stop replaces the old one
        db.flush()
        paths = [root / p for p in rels]
        ids = _store_files(store, db, paths, {p: size for p in paths}, staged)
        for k, p in enumerate(paths):
            location.burst_frames.append(BurstFrame(stop_id=stop, frame_index=k, image_id=ids[p]))


def persist_location(db: Session, store: ImageStore, session: SessionRow, root: Path, loc_in: LocationIn,
                     files: LocationFiles, r: dict[str, Any], staged: StagedFiles | None = None) -> CameraLocation:
    """A new location row with its files, calibration, views, registration and averaging study."""
    if any(loc.label == loc_in.label for loc in session.locations):
        raise InvalidInputError(f"session {session.id} already has location {loc_in.label}")
    outcome = r["outcome"]
    pos = loc_in.position_mm
    location = CameraLocation(
        label=loc_in.label, d_mm=loc_in.d_mm, is_reference=loc_in.reference and not any(
            loc.is_reference for loc in session.locations),
        position_x_mm=pos[0] if pos else None, position_y_mm=pos[1] if pos else None,
        position_z_mm=pos[2] if pos else None,
    )
    session.locations.append(location)
    paths = [root / rel for rel in files.images.values()]
    ids = _store_files(store, db, paths, {p: outcome.image_size for p in paths}, staged)
    put_location_result(location, outcome, {stop: ids[root / rel] for stop, rel in files.images.items()})
    analysis.apply_registration(location, r["registration"])
    if r["study"] is not None:
        analysis.apply_averaging(location, r["study"])
    if r.get("filters") is not None:
        analysis.apply_filters(location, r["filters"])
    handeye_svc.apply(location, r.get("handeye"))
    _put_bursts(db, store, location, root, files.bursts, outcome.image_size, staged)
    return location


def persist_folder(db: Session, store: ImageStore, session: SessionRow, folder: SessionFolder,
                   result: dict[str, Any], staged: StagedFiles | None = None) -> None:
    _put_tracker(session, result["tracker"])
    if result.get("robot") is not None:
        handeye_svc.put_robot(session, result["robot"], folder.manifest.robot.name if folder.manifest.robot else None)
    for loc_in in folder.manifest.locations:
        persist_location(db, store, session, folder.root, loc_in, folder.locations[loc_in.label],
                         result["locations"][loc_in.label], staged)
    db.flush()


# --- extending a stored session --------------------------------------------------------------------------------


def start_extend(db: Session, settings: Settings, zip_path: Path, session_id: int) -> ImportTicket:
    """A queued job that adds new locations, bursts or tracker readings to a stored session.

    The zip's directory and layout (what it adds, to which locations) are checked here: a 4xx at once.
    """
    limits = ZipLimits(max_total_bytes=settings.max_unzipped_bytes)
    inspect_zip(zip_path, limits)
    session = get_session(db, session_id)
    labels = {loc.label for loc in session.locations}
    check_layout(settings, zip_path, limits, lambda root: scan_extension(root, labels, session.robot_rotation))
    job = active_job(db, session_id)
    if job is not None:
        raise ConflictError(f"session {session_id} has a {job.status.value} job {job.id}; wait for it to finish")
    job = Job(kind="extend", session_id=session.id, step="queued", params={"zip": zip_path.name, **job_owner()})
    db.add(job)
    db.flush()
    return ImportTicket(session.id, job.id, zip_path, staging_root(settings) / job.id)


def discard_extend(ticket: ImportTicket) -> None:
    shutil.rmtree(ticket.staging_dir, ignore_errors=True)
    ticket.zip_path.unlink(missing_ok=True)


def run_extend(factory: sessionmaker[Session], settings: Settings, ticket: ImportTicket, progress: Progress,
               live: Any = None, claim: Callable[[Session], None] | None = None) -> None:
    """Analyse what the extension adds, recompute what it changes, commit it all in one transaction
    (`claim(db)` first in it, as in `run_import`).

    New tracker readings re-register every location (from its stored poses) and re-run the averaging
    studies; new bursts re-run that location's study.
    """
    progress(0.01, "unpacking the zip")
    limits = ZipLimits(max_total_bytes=settings.max_unzipped_bytes)
    root = ticket.staging_dir / "tree"
    extract_session_zip(ticket.zip_path, root, limits, threads=settings.workers)
    store = ImageStore(settings.data_dir)
    with factory() as db:
        session = get_session(db, ticket.session_id)
        board = analysis.board_from_spec(session.board_spec)
        a = session.analysis or {}
        opts = AnalysisOptions(a.get("detector", "classic"), CalibrationOptions(dist_model=a.get(
            "dist_model", "k1k2p1p2k3")), a.get("registration", "svd"), analysis.filters_of(a))
        existing = {loc.label: loc for loc in session.locations}
        ext = scan_extension(root, set(existing), session.robot_rotation)
        tracker = {t.stop_id: np.array([t.x_mm, t.y_mm, t.z_mm]) for t in session.tracker_readings}
        if ext.tracker_csv is not None:
            new_points = read_points(root / ext.tracker_csv, strict_columns=True)
            known = {v.stop_id for loc in session.locations for v in loc.views} | {
                s for f in ext.new_files.values() for s in f.images}
            unmatched = [s for s in new_points.stops if s not in known]
            if unmatched:
                raise InvalidInputError(f"tracker.csv: stop(s) {', '.join(unmatched[:5])} match no image of any "
                                        "location")
            tracker.update({s: new_points.points_mm[i] for i, s in enumerate(new_points.stops)})
        robot = handeye_svc.robot_of(session)
        new_robot: RobotPoses | None = None
        if ext.robot_csv is not None:
            rotation = ext.robot.rotation if ext.robot is not None else session.robot_rotation
            new_robot = read_robot_poses(root / ext.robot_csv, rotation)  # type: ignore[arg-type]
            check_stops(new_robot, {v.stop_id for loc in session.locations for v in loc.views} | {
                s for f in ext.new_files.values() for s in f.images})
            robot.update(new_robot.by_stop())
        results = analyse_locations(root, ext.new_locations, ext.new_files, board, opts, tracker, settings,
                                    progress, live, span=(0.05, 0.6), robot=robot or None) if ext.new_locations else {}
        # Existing locations: registration when the tracker changed, study when its bursts or the tracker did.
        updates: dict[str, dict[str, Any]] = {}
        for label, loc in existing.items():
            outcome = location_result(loc)
            u: dict[str, Any] = {}
            if ext.tracker_csv is not None:
                u["registration"] = analysis.register_location(board, outcome, tracker, opts.registration)
            if robot and (ext.robot_csv is not None or ext.tracker_csv is not None):
                u["handeye"] = handeye_svc.solve(board, outcome.model, handeye_svc.views_of_location(loc), robot,
                                                 tracker, loc.calibration.std if loc.calibration else None)
            bursts = {f.stop_id: [] for f in loc.burst_frames}
            for f in sorted(loc.burst_frames, key=lambda f: (f.stop_id, f.frame_index)):
                bursts[f.stop_id].append(store.absolute(f.image.path))
            bursts.update({s: [root / p for p in ps] for s, ps in ext.bursts.get(label, {}).items()})
            if bursts and (label in ext.bursts or ext.tracker_csv is not None):
                progress(0.6 + 0.3 * len(updates) / max(len(existing), 1), f"averaging study at {label}")
                u["study"] = analysis.averaging_study(board, outcome.model, bursts, tracker or None,
                                                      method=opts.registration, workers=settings.workers)
                progress(0.6 + 0.3 * (len(updates) + 0.5) / max(len(existing), 1), f"filter study at {label}")
                u["filters"] = analysis.filter_study(board, outcome.model, bursts, tracker or None, opts.filters,
                                                     method=opts.registration, workers=settings.workers)
            updates[label] = u
    progress(0.92, "storing images and results")
    with store_lock(settings.data_dir), factory() as db, db.begin():  # no garbage collection meanwhile
        if claim is not None:
            claim(db)
        session = get_session(db, ticket.session_id)
        _put_tracker(session, {s: p for s, p in tracker.items()})
        if new_robot is not None:
            handeye_svc.put_robot(session, new_robot, ext.robot.name if ext.robot is not None else None)
        for loc_in in ext.new_locations:
            persist_location(db, store, session, root, loc_in, ext.new_files[loc_in.label], results[loc_in.label])
        for loc in session.locations:
            u = updates.get(loc.label, {})
            if "registration" in u:
                analysis.apply_registration(loc, u["registration"])
            if "handeye" in u:
                handeye_svc.apply(loc, u["handeye"])
            if loc.label in ext.bursts:
                _put_bursts(db, store, loc, root, ext.bursts[loc.label],
                            (loc.calibration.image_width, loc.calibration.image_height))  # type: ignore[union-attr]
            if u.get("study") is not None:
                analysis.apply_averaging(loc, u["study"])
            if u.get("filters") is not None:
                analysis.apply_filters(loc, u["filters"])
        if ext.new_locations and (session.analysis or {}).get("intrinsics", "per_location") != "per_location":
            # One camera model for the whole session: the new locations' views join it, so every location is
            # re-solved under it (registrations and studies included).
            # (No progress report here: it writes the job row, which this open write transaction would block.)
            db.flush()
            resolve.resolve_session(session, settings.data_dir, resample=settings.resample)
    discard_extend(ticket)


class Imports:
    """Starts imports: creates the hidden session and job, then runs the job on the runner."""

    def __init__(self, factory: sessionmaker[Session], settings: Settings, runner: JobRunner,
                 live_factory: Callable[[int], Any] | None = None) -> None:
        """`live_factory(session_id)` makes an observer with `log_outcome(label, board, outcome, registration)`
        (the interfaces pass the Rerun live stream when VANTAGE_RERUN_URL is set)."""
        self.factory, self.settings, self.runner = factory, settings, runner
        self.live_factory = live_factory

    def extend(self, zip_path: Path, session_id: int) -> ImportTicket:
        """Queue an extension of a stored session (new locations, bursts, tracker readings)."""
        with self.factory() as db, db.begin():
            ticket = start_extend(db, self.settings, zip_path, session_id)
        live = self.live_factory(ticket.session_id) if self.live_factory else None
        self.runner.submit(
            ticket.job_id,
            lambda progress: run_extend(self.factory, self.settings, ticket, progress, live),
            on_failure=lambda: discard_extend(ticket),
        )
        return ticket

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
            shutil.rmtree(staging_root(settings) / job_id, ignore_errors=True)
        log.warning("jobs %s of a live process are running; staging and orphan sweep skipped", ", ".join(alive))
    else:
        shutil.rmtree(staging_root(settings), ignore_errors=True)
        collected = cleanup.collect_quietly(factory, settings.data_dir)  # unused images, orphans, cache
        removed, rows = (collected.files, collected.rows) if collected else (0, 0)
    if failed or n_hidden:
        log.warning("recovered after an unclean stop: %d job(s) failed, %d hidden session(s) removed",
                    len(failed), n_hidden)
    return {"jobs_failed": len(failed), "sessions_removed": n_hidden, "files_removed": removed, "images_removed": rows}
