"""The import job (and what the extension job shares with it, `import_extend`): unpack what the request's plan
names, analyse it, commit it whole.

The job reads its plan (`Job.plan`, `vantage.services.import_plan`) and the session row the request
created — board, camera, analysis options — and never the upload's directory or session.json again.
A zip is unpacked by background threads in the order the analysis reads it (`ZipExtraction`), so
detection starts on the first images while later ones are still being inflated; a folder is read in
place. Files are hashed (and fsynced) ahead in another thread (`ImageStore.stage`), so storing them at
the end is a rename (a copy for a folder's files). Rows are written by `vantage.services.import_persist`.
"""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from vantage.core import targets
from vantage.core.board import Board
from vantage.core.calibration import ViewCorrespondence
from vantage.core.formats import detect_format, read_file_board, read_model
from vantage.core.location_analysis import LocationAnalysis
from vantage.core.result import LocationResult
from vantage.core.robot_pose import RobotPoses, check_stops, read_robot_poses
from vantage.core.robot_pose_files import capture_order, read_pose_file
from vantage.core.tables import read_points
from vantage.errors import InvalidInputError
from vantage.jobs.progress import Progress
from vantage.services import analysis, detection_pool, joint_inputs, pipeline
from vantage.services import handeye as handeye_svc
from vantage.services import intrinsics as intrinsics_svc
from vantage.services.analysis_options import AnalysisOptions
from vantage.services.archive import ZipExtraction, ZipLimits
from vantage.services.calibrations import MAX_CALIBRATION_BYTES
from vantage.services.import_persist import PlanAnalysis, persist_plan
from vantage.services.import_plan import ImportPlan, LocationFiles, check_tracker_stops
from vantage.services.manifest import LocationIn
from vantage.settings import Settings
from vantage.store.files import ImageStore, Ready, StagedFiles, on_disk, staging_dir, store_lock
from vantage.store.models import Job, SessionStatus
from vantage.store.models import Session as SessionRow


@dataclass(frozen=True)
class ImportTicket:
    """A job's handles: its session and job ids, the upload and the job's own staging folder.

    `zip_path` is the upload: a zip in the staging folder that the job removes when it ends — or, with
    `owned=False`, a zip or session folder read in place (`vantage import DIR`), which it never touches."""

    session_id: int
    job_id: str
    zip_path: Path
    staging_dir: Path
    owned: bool = True

    def discard_upload(self) -> None:
        """Remove the job's staging folder, and the upload if it is the job's."""
        shutil.rmtree(self.staging_dir, ignore_errors=True)
        if self.owned:
            self.zip_path.unlink(missing_ok=True)


def staging_root(settings: Settings) -> Path:
    return staging_dir(settings.data_dir)


def load_plan(db: Session, job_id: str) -> ImportPlan:
    """The plan the request stored with job `job_id`."""
    job = db.get(Job, job_id)
    if job is None or job.plan is None:
        raise InvalidInputError(f"job {job_id} has no import plan; upload the session again")
    return ImportPlan.from_json(job.plan)


def first_step(plan: ImportPlan) -> str:
    return "unpacking the zip" if plan.source == "zip" else "reading the folder"


class _Files:
    """The plan's files under `root` as the job reads them: `ready(path)` blocks until a file of a zip is
    unpacked (a folder's are there already); `finish()` waits for the rest, `close()` stops early."""

    def __init__(self, ticket: ImportTicket, plan: ImportPlan, settings: Settings) -> None:
        self.extraction: ZipExtraction | None = None
        self.ready: Ready = on_disk
        if plan.source == "folder":
            self.root = ticket.zip_path
        else:
            self.root = ticket.staging_dir / "tree"
            limits = ZipLimits(max_total_bytes=settings.max_unzipped_bytes)
            self.extraction = ZipExtraction(ticket.zip_path, self.root, limits, settings.workers, entries=plan.entries)
            self.ready = self.extraction.ready
        #: Whether the store may take the files by renaming them (unpacked copies), or must copy them.
        self.owned = self.extraction is not None

    def finish(self) -> None:
        if self.extraction is not None:
            self.extraction.wait_all()  # every file written (and any late extraction error raised)

    def close(self) -> None:
        if self.extraction is not None:
            self.extraction.close()  # before the stager waits for files that will not come


@contextmanager
def staged_plan(ticket: ImportTicket, plan: ImportPlan, settings: Settings) -> Iterator[tuple[_Files, StagedFiles]]:
    """The plan's files (`_Files`) and their staging for the store, both stopped on leaving."""
    files = _Files(ticket, plan, settings)
    try:
        store = ImageStore(settings.data_dir)
        with store.stage([files.root / rel for rel in plan.image_files()], files.ready, move=files.owned) as staged:
            yield files, staged
    finally:
        files.close()


def _tracker(plan: ImportPlan, root: Path, ready: Ready = on_disk) -> dict[str, np.ndarray]:
    if plan.tracker_csv is None:
        return {}
    pts = read_points(ready(root / plan.tracker_csv), strict_columns=True)
    if any(f.images for f in plan.files.values()):
        check_tracker_stops(pts.stops, {s for f in plan.files.values() for s in f.images}
                            | {s for f in plan.files.values() for s in f.bursts})
    return {s: pts.points_mm[i] for i, s in enumerate(pts.stops)}


def _robot(plan: ImportPlan, root: Path, ready: Ready = on_disk) -> RobotPoses | None:
    """robot.csv's flange poses, in the convention of session.json's robot block; each stop must have an image."""
    if plan.robot_csv is None or plan.robot is None:
        return None
    rep = plan.robot.repeatability
    declared = None if rep is None else (rep.translation_mm, rep.rotation_deg)
    if plan.robot.poses is not None:  # a pose file without stop ids: one pose per image, in capture order
        stops = capture_order(list({s for f in plan.files.values() for s in f.images}))
        return dataclasses.replace(read_pose_file(ready(root / plan.robot_csv), plan.robot.format,
                                                  units=plan.robot.units, stops=stops, mount=plan.robot.mount).poses,
                                   repeatability=declared)
    assert plan.robot.rotation is not None  # session.json's validation: robot.csv comes with its rotation
    poses = read_robot_poses(ready(root / plan.robot_csv), plan.robot.rotation, mount=plan.robot.mount)
    check_stops(poses, {s for f in plan.files.values() for s in f.images} | {
        s for f in plan.files.values() if f.calibration is not None for s in poses.stops})
    return dataclasses.replace(poses, repeatability=declared)


def analyse_locations(
    root: Path, locations: list[LocationIn], files: dict[str, LocationFiles], board: Board, opts: AnalysisOptions,
    tracker: dict[str, np.ndarray], settings: Settings, progress: Progress, live: Any = None,
    span: tuple[float, float] = (0.05, 0.9), ready: Ready = on_disk, image_size: tuple[int, int] | None = None,
    robot: dict[str, np.ndarray] | None = None,
) -> dict[str, LocationAnalysis]:
    """Detect, calibrate, register and study each of `locations` (their files under `root`; `ready(path)`
    blocks until a file is on disk, for an extraction still running). A location's calibration file must
    match `image_size` (w, h) px when the session states it, and the size of the other locations' images.
    With `robot` (stop → base_from_flange, mm) also the hand-eye calibration, under the final camera model.

    Detection and the per-location solves run here (overlapped: a location is solved as soon as its images
    are detected); calibrate → measure → study are `pipeline.analyse`. Returns label → its
    `LocationAnalysis`; progress runs over `span`.
    """
    lo, hi = span
    images = {(loc.label, stop): root / rel for loc in locations for stop, rel in files[loc.label].images.items()}
    images.update({(intrinsics_svc.INTRINSICS_KEY, stop): root / rel
                   for stop, rel in (opts.intrinsics_images or {}).items()})
    progress(lo, f"detecting the board: 0/{len(images)} images")

    def on_detect(done: int, total: int) -> None:
        progress(lo + 0.7 * (hi - lo) * done / max(total, 1), f"detecting the board: {done}/{total} images")

    def solve(loc_in: LocationIn) -> LocationResult:
        return _solve_location(root, loc_in, files[loc_in.label], board, opts, image_size, ready, detections)

    n = len(locations)
    # Calibrations on VANTAGE_WORKERS threads (OpenCV releases the GIL), each started as soon as its
    # location's last image is detected, so they overlap with the detection of the next locations (a
    # calibration file's location at once); results are taken in manifest order, so the error reported is
    # the first failing location's, as with one thread.
    detections: dict[tuple[str, str], Any] = {}
    by_label = {loc_in.label: loc_in for loc_in in locations}
    waiting = {loc_in.label: set(files[loc_in.label].images) for loc_in in locations}
    solved: dict[str, Future[Any]] = {}
    ahead: _JointAhead | None = None
    # each location's views for the joint solve, made as soon as its images are in (beside the detections of the
    # next ones), so that only the last location's are left when the joint solve starts
    prepared: dict[str, _LocationViews] = {}
    joint = intrinsics_svc.joint_wanted(opts.intrinsics, sum(f.calibration is None for f in files.values()))
    with ThreadPoolExecutor(max_workers=max(1, min(settings.workers, n)), thread_name_prefix="vantage-solve") as pool:

        def on_result(key: tuple[str, str], detection: Any) -> None:
            detections[key] = detection
            left = waiting.get(key[0])
            if left is not None:
                left.discard(key[1])
                if not left and key[0] not in solved:
                    solved[key[0]] = pool.submit(solve, by_label[key[0]])
                    if joint and files[key[0]].calibration is None:
                        prepared[key[0]] = _JointAhead.views_of(by_label[key[0]], files[key[0]], board, detections)

        try:
            for label in [label for label, left in waiting.items() if not left]:
                solved[label] = pool.submit(solve, by_label[label])
            analysis.detect_many(images, board, detector=opts.detector, workers=settings.workers,
                                 max_pixels=int(settings.max_image_megapixels * 1e6), progress=on_detect,
                                 ready=ready, on_result=on_result)
            progress(lo + 0.7 * (hi - lo), f"calibrating {n} location(s)")
            # the joint solve needs only the detections: it starts beside the last locations' own solves
            ahead = _JointAhead.start(pool, locations, files, board, opts, detections, settings.workers, prepared)
            solved_outcomes = [solved[loc_in.label].result() for loc_in in locations]
        except BaseException:  # a failed import leaves no queued solve behind (a successful one keeps its joint solve)
            for fut in [*solved.values(), *([ahead.future] if ahead is not None else [])]:
                fut.cancel()
            raise
    _check_file_sizes(locations, files, solved_outcomes, board)
    file_shared = _file_model(root, board, opts, detections, solved_outcomes, ready) if opts.intrinsics == "file" \
        else ahead.model(solved_outcomes) if ahead is not None else None
    inputs = pipeline.Inputs(board, opts, tracker, robot or {}, settings.workers)
    on_location = None if live is None else (
        lambda la: live.log_outcome(la.label, board, la.result, la.registration))
    analysed = pipeline.analyse(inputs, solved_outcomes, _ReadyBursts(root, files, ready), file_model=file_shared,
                                progress=progress, span=(lo + 0.72 * (hi - lo), hi), on_location=on_location)
    return dict(analysed.locations)


def _solve_location(root: Path, loc_in: LocationIn, f: LocationFiles, board: Board, opts: AnalysisOptions,
                    image_size: tuple[int, int] | None, ready: Ready,
                    detections: dict[tuple[str, str], Any]) -> LocationResult:
    """The result of one location: its calibration (from its images' `detections`, keyed (label, stop), or from
    its file under `root`, checked against `image_size` (w, h) px when given) and ΔY."""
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
        return analysis.location_from_model(loc_in.label, board, model, fmt)
    dets = {stop: detections[(loc_in.label, stop)] for stop in f.images}
    corners, failures, size = analysis.detections_to_corners(loc_in.label, dets)
    notes = analysis.detection_notes(dets, board)
    try:
        return analysis.solve_location(loc_in.label, board, corners, size, failures, opts.options,
                                       exclude=loc_in.exclude, notes=notes, resample=opts.resample,
                                       delta_y_sigma=opts.intrinsics == "per_location")
    except InvalidInputError as exc:
        hint = next((n for n in notes if "looks too small" in n), None)
        raise InvalidInputError(f"{exc}; {hint}" if hint else str(exc)) from exc


@dataclass(frozen=True)
class _LocationViews:
    """One image-based location's part of the joint solve (`_JointAhead.views_of`): the stops and corners (px) of
    its found views less its excluded stops, their correspondences (board points mm), the sizes (w, h) px of its
    images, and whether one of them was unreadable."""

    seen: list[tuple[str, np.ndarray]]
    views: list[ViewCorrespondence]
    sizes: set[tuple[int, int]]
    unreadable: bool


@dataclass(frozen=True)
class _JointAhead:
    """The joint model (`intrinsics.joint_model_of`) solved from the detections on the import's solve threads
    while the own solves of the last locations run: `used` label → the stops and corners (px) of the views
    it used, the ones `intrinsics.used_views` will take from the own solves."""

    used: dict[str, list[tuple[str, np.ndarray]]]
    future: Future[intrinsics_svc.SharedModel]
    #: The detection workers the jackknife ran on, lent on to the locations' σ(ΔY) (`SharedModel.tail_pool`).
    executor: Executor | None = None

    @staticmethod
    def views_of(loc_in: LocationIn, f: LocationFiles, board: Board,
                 detections: Mapping[tuple[str, str], Any]) -> _LocationViews:
        """`loc_in`'s part of the joint solve from its images' `detections` (keyed (label, stop), all of them in)."""
        dets = {stop: detections[(loc_in.label, stop)] for stop in f.images}
        seen = [(stop, np.asarray(d.corners_px, dtype=np.float64).reshape(-1, 2)) for stop, d in sorted(dets.items())
                if d.found and d.corners_px is not None and stop not in set(loc_in.exclude)]
        views = [ViewCorrespondence(stop, *targets.view_points(board, c)) for stop, c in seen]
        return _LocationViews(seen, views, {d.image_size for d in dets.values()},
                              any(d.reason == "unreadable" for d in dets.values()))

    @classmethod
    def start(cls, pool: ThreadPoolExecutor, locations: list[LocationIn], files: dict[str, LocationFiles],
              board: Board, opts: AnalysisOptions, detections: dict[tuple[str, str], Any],
              workers: int, prepared: Mapping[str, _LocationViews] | None = None) -> _JointAhead | None:
        """Submit the joint solve `apply_mode` would make in `opts.intrinsics` mode, from every image-based
        location's found corners (px) less its excluded stops (`prepared`: label → its part made already, by
        `views_of`; the others' made now); None when that mode solves none, or when the images are unreadable or
        of more than one size (the solves then raise, in their own order)."""
        image_based = [loc_in for loc_in in locations if files[loc_in.label].calibration is None]
        if not image_based or not intrinsics_svc.joint_wanted(opts.intrinsics, len(image_based)):
            return None
        parts = {loc_in.label: (prepared or {}).get(loc_in.label)
                 or cls.views_of(loc_in, files[loc_in.label], board, detections) for loc_in in image_based}
        if any(part.unreadable for part in parts.values()):
            return None
        if len(sizes := set().union(*(part.sizes for part in parts.values()))) != 1:
            return None
        used = {label: part.seen for label, part in parts.items()}
        views = {label: part.views for label, part in parts.items()}
        resample = opts.resample if opts.intrinsics == "shared" else 0
        # the jackknife's batches on the detection workers, idle now that every image is detected (one batch a
        # worker; with one worker, or no pool running, on this process's threads as before)
        executor = detection_pool.running(workers) if workers > 1 else None
        return cls(used, pool.submit(intrinsics_svc.joint_model_of, board, views, next(iter(sizes)), opts.options,
                                     resample, workers, executor), executor)

    def model(self, outcomes: list[LocationResult]) -> intrinsics_svc.SharedModel | None:
        """The joint model, if the own solves (`outcomes`, session order) used the views it was solved from;
        None otherwise or if it failed (`apply_mode` then solves it again, and raises in its own place)."""
        seen = {o.label: [(v.stop, v.corners_px) for v in o.views if v.detected and not v.excluded
                          and v.corners_px is not None] for o in outcomes if o.source == "images"}
        same = list(seen) == list(self.used) and all(
            len(seen[label]) == len(views) and all(a == b and np.array_equal(c, d, equal_nan=True)
                                                   for (a, c), (b, d) in zip(seen[label], views, strict=True))
            for label, views in self.used.items())
        if not same or self.future.cancelled() or self.future.exception() is not None:
            return None
        shared = self.future.result()
        if self.executor is not None:
            shared.tail_pool = self.executor
        return shared


def _check_file_sizes(locations: list[LocationIn], files: dict[str, LocationFiles], outcomes: list[LocationResult],
                      board: Board) -> None:
    """A location's calibration file must match the image size (w, h) px of the first location solved from
    images, when there is one: `InvalidInputError` naming both otherwise."""
    from_images = {loc_in.label: o.image_size for loc_in, o in zip(locations, outcomes, strict=True)
                   if files[loc_in.label].calibration is None}
    for loc_in, o in zip(locations, outcomes, strict=True):
        cal = files[loc_in.label].calibration
        if cal is not None and from_images:
            label, size = next(iter(from_images.items()))
            analysis.check_imported_calibration(loc_in.label, f"{loc_in.label}/{cal.name}", o.model, None, board,
                                                size, f"the images of location {label}")


class _ReadyBursts(Mapping[str, Mapping[str, list[Path]]]):
    """label → stop → the burst's frame files under `root`, each waited for (`ready`) only when the study of
    its location asks for them (the extraction may still be writing them)."""

    def __init__(self, root: Path, files: dict[str, LocationFiles], ready: Ready) -> None:
        self._root, self._files, self._ready = root, files, ready

    def __getitem__(self, label: str) -> dict[str, list[Path]]:
        return {s: [self._ready(self._root / p) for p in ps] for s, ps in self._files[label].bursts.items()}

    def __iter__(self) -> Iterator[str]:
        return (label for label, f in self._files.items() if f.bursts)

    def __len__(self) -> int:
        return sum(1 for f in self._files.values() if f.bursts)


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


def analyse_plan(plan: ImportPlan, root: Path, board: Board, opts: AnalysisOptions,
                 image_size: tuple[int, int] | None, settings: Settings, progress: Progress, live: Any = None,
                 ready: Ready = on_disk, tracker_sigma_mm: float | None = None) -> PlanAnalysis:
    """Analyse every location of a new session's `plan` (files under `root`); returns the board, tracker
    points, robot poses and per-location analyses. `tracker_sigma_mm`: the tracker's declared σ per axis of a
    reading, mm (session.json's tracker.sigma_mm; None: assumed), for the joint adjustment."""
    opts = dataclasses.replace(opts, intrinsics_file=plan.intrinsics_file, intrinsics_images=plan.intrinsics_images)
    tracker = joint_inputs.TrackerReadings(_tracker(plan, root, ready), tracker_sigma_mm)
    robot = _robot(plan, root, ready)
    results = analyse_locations(root, plan.locations, plan.files, board, opts, tracker, settings,
                                progress, live, ready=ready, image_size=image_size,
                                # the bits a re-solve reads back from what persist_plan stores of `robot`
                                robot=handeye_svc.as_stored(robot).by_stop() if robot else None)
    return PlanAnalysis(board, tracker, robot, results)


def run_import(factory: sessionmaker[Session], settings: Settings, ticket: ImportTicket, progress: Progress,
               live: Any = None, claim: Callable[[Session], None] | None = None) -> None:
    """The import job: unpack, analyse, store files, commit rows. Raises on any bad input.

    `claim(db)`, when given, runs first in the transaction that commits the rows (the task queue marks
    the job done there, so that a rerun after a lost worker can tell the rows are in)."""
    with factory() as db:
        plan = load_plan(db, ticket.job_id)
        session = db.get(SessionRow, ticket.session_id)
        if session is None:
            raise InvalidInputError(f"session {ticket.session_id} was deleted during its import")
        board = analysis.board_from_spec(session.board_spec)
        opts = AnalysisOptions.of_stored(session.analysis, resample=settings.resample)
        cam = session.camera
        size = (cam.width_px, cam.height_px) if cam.width_px and cam.height_px else None
        tracker_sigma_mm = session.tracker_sigma_mm
    progress(0.01, first_step(plan))
    # Detection starts on the first images while the rest are still being unpacked.
    with staged_plan(ticket, plan, settings) as (files, staged):
        try:
            result = analyse_plan(plan, files.root, board, opts, size, settings, progress, live, files.ready,
                                  tracker_sigma_mm=tracker_sigma_mm)
            files.finish()
        except BaseException:
            files.close()
            raise
        progress(0.92, "storing images and results")
        store = staged.store
        with store_lock(settings.data_dir), factory() as db, db.begin():  # no garbage collection meanwhile
            if claim is not None:
                claim(db)
            session = db.get(SessionRow, ticket.session_id)
            if session is None:
                raise InvalidInputError(f"session {ticket.session_id} was deleted during its import")
            persist_plan(db, store, session, files.root, plan, result, staged)
            session.status = SessionStatus.READY
    ticket.discard_upload()
