"""Re-solve a stored location (views excluded or included again) from its stored corners, recomputing only what
depends on the change; only a frame-processing study reads images (its burst frames, from the store), and only
where the intrinsics it used moved by more than their σ.

A re-solve after an exclusion is a job like an import (`start_resolve` in the request, `run_resolve` in
the server's job runner or, with `VANTAGE_QUEUE=procrastinate`, in a `vantage worker`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import LargeBinary, func, select, type_coerce, update
from sqlalchemy.orm import Session, defer, load_only, selectinload, sessionmaker
from sqlalchemy.orm.attributes import set_committed_value

from vantage.core import resampling
from vantage.core.board import Board
from vantage.core.calibration import CalibrationOptions
from vantage.core.location_analysis import LocationAnalysis
from vantage.core.result import LocationResult
from vantage.errors import InvalidInputError
from vantage.jobs.active import ensure_no_active_job, job_owner
from vantage.jobs.progress import Progress
from vantage.jobs.queue import JobQueue
from vantage.services import analysis, joint_inputs, pipeline, resolve_joint, resolve_own
from vantage.services import handeye as handeye_svc
from vantage.services import intrinsics as intrinsics_svc
from vantage.services.analysis_options import AnalysisOptions
from vantage.services.job_work import check_resolve
from vantage.services.pipeline.analyse import study_intrinsics
from vantage.services.sessions import get_location, get_session
from vantage.settings import Settings
from vantage.store.arrays import points_from_blob
from vantage.store.files import ImageStore
from vantage.store.models import (
    BurstFrame,
    Calibration,
    CalibrationSource,
    CameraLocation,
    Job,
    JobStatus,
    View,
    utcnow,
)
from vantage.store.models import Session as SessionRow
from vantage.store.results import put_location_analysis


def tracker_points(location: CameraLocation) -> dict[str, np.ndarray]:
    return {t.stop_id: np.array([t.x_mm, t.y_mm, t.z_mm]) for t in location.session.tracker_readings}


def store_analysis(location: CameraLocation, la: LocationAnalysis, keep_handeye: bool = False,
                   stored_corners: bool = False) -> None:
    """Write a location's analysis into its rows (`store.results.put_location_analysis`; `stored_corners`: solved
    from the rows' own corners, which stay as they are) and its hand-eye (with `keep_handeye`, the stored one
    stays)."""
    put_location_analysis(location, la, stored_corners=stored_corners)
    if not keep_handeye:
        handeye_svc.apply(location, la.handeye)


#: `Job.kind` of a re-solve after an exclusion (`PUT …/locations/{label}/excluded`).
RESOLVE_KIND = "resolve"


@dataclass(frozen=True)
class ResolveTicket:
    """A queued re-solve: `label` of session `session_id` with exactly the stops `exclude` left out."""

    session_id: int
    job_id: str
    label: str
    exclude: list[str]


def lock_session_jobs(db: Session, session_id: int) -> None:
    """Serialize the start of jobs on one session until `db` commits: a no-op UPDATE of the session row
    takes its row lock on PostgreSQL and the database's write lock on SQLite, so a second request that
    checks for an active job after this one waits and then sees the job this one adds."""
    db.execute(update(SessionRow).where(SessionRow.id == session_id).values(name=SessionRow.name))


def start_resolve(db: Session, session_id: int, label: str, exclude: list[str],
                  settings: Settings | None = None) -> ResolveTicket:
    """Check a re-solve of location `label` without the stops in `exclude` and create its queued job; the
    caller commits, then runs `run_resolve` (in-process, or on the task queue). Refused with a 4xx at once:
    an unknown location or stop, a location not calibrated from images, fewer than MIN_VIEWS views left,
    a job of the session queued or running (409), with `settings` a work estimate over VANTAGE_JOB_MAX_WORK_S
    (`job_work.check_resolve`, counting every image-based location's views)."""
    session = get_session(db, session_id)
    # only the columns the checks read (the location's JSON and its views' arrays are the job's to load)
    location = db.scalars(select(CameraLocation).where(
        CameraLocation.session_id == session_id, CameraLocation.label == label).options(
        load_only(CameraLocation.id, CameraLocation.session_id, CameraLocation.label))).one_or_none()
    if location is None:
        location = get_location(db, session_id, label)  # raises NotFoundError naming the session's locations
    lock_session_jobs(db, session_id)
    ensure_no_active_job(db, location.session_id)
    source = db.scalar(select(Calibration.source).where(Calibration.location_id == location.id))
    if source != CalibrationSource.IMAGES:
        raise InvalidInputError(
            f"location {location.label}: views can only be excluded from a calibration made from images"
        )
    views = db.execute(select(View.stop_id, View.detected).where(View.location_id == location.id)).all()
    known = {stop for stop, _ in views}
    unknown = sorted(set(exclude) - known)
    if unknown:
        raise InvalidInputError(f"location {location.label} has no stop(s) {', '.join(unknown)}")
    # a stop whose board was not found is a note of the new verdict (`analysis.solve_location`), not an error
    usable = [stop for stop, detected in views if detected and stop not in set(exclude)]
    if len(usable) < analysis.MIN_VIEWS:
        raise InvalidInputError(f"location {location.label}: {len(usable)} usable view(s), at least "
                                f"{analysis.MIN_VIEWS} needed after excluding {', '.join(exclude)}")
    if settings is not None:
        board = session.board_spec
        image_based = db.scalar(select(func.count(View.id)).join(
            Calibration, Calibration.location_id == View.location_id).join(
            CameraLocation, CameraLocation.id == View.location_id).where(
            CameraLocation.session_id == session_id, Calibration.source == CalibrationSource.IMAGES))
        check_resolve(int(image_based or 0), board.cols * board.rows, settings)
    job = Job(kind=RESOLVE_KIND, session_id=session_id, step="queued",
              params={"label": label, "exclude": list(exclude), **job_owner()})
    db.add(job)
    db.flush()
    return ResolveTicket(session_id, job.id, label, list(exclude))


def run_resolve(factory: sessionmaker[Session], settings: Settings, job_id: str, progress: Progress,
                claim: Callable[[Session], None] | None = None) -> None:
    """The job of `start_resolve`: re-solve the session from its stored corners and commit the results
    and the job's `done` in one transaction (`claim(db)`, when given, marks it done there — the task
    queue's ownership check). Any error rolls everything back: the stored results stay as they were."""
    with factory() as db, db.begin():
        job = db.get(Job, job_id)
        if job is None or job.session_id is None:
            raise InvalidInputError(f"job {job_id}: its session was deleted")
        label, exclude = job.params["label"], list(job.params["exclude"])
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="vantage-resolve") as pool:
            # the joint model starts from the views' stored corners while the session's rows are loaded
            points, ahead = _start_joint(db, pool, job.session_id, {label: exclude}, settings)
            loaded = _load_session(db, job.session_id, points)  # referred to while it works (`_load_session`)
            # No flush until the end: on SQLite a write here would hold the database's write lock, and the
            # progress reports (their own transactions) would wait for it.
            with db.no_autoflush:
                location = get_location(db, loaded.id, label)
                resolve_session(location.session, settings.data_dir, {label: exclude}, resample=settings.resample,
                                progress=progress, workers=settings.workers, ahead=ahead)
        progress(0.97, "storing the re-solved results")
        if claim is not None:
            claim(db)
        else:
            job.status, job.progress, job.step, job.finished_at = JobStatus.DONE, 1.0, "done", utcnow()
        db.flush()


#: view id → its stored corners and residuals (N × 2 px) as their bytes (`store.arrays.points_from_blob`; None: none).
_Points = dict[int, tuple[bytes | None, bytes | None]]


def _start_joint(db: Session, pool: ThreadPoolExecutor, session_id: int, exclude: dict[str, list[str]],
                 settings: Settings) -> tuple[_Points, resolve_joint.JointAhead | None]:
    """(every view's stored corners and residuals as their bytes, the joint model started on `pool` from them with
    `exclude` (label → stops) replacing those locations' exclusions, `resolve_joint.JointAhead`, or None where the
    session's mode solves none): one query for the views, read before the session's other rows."""
    session = get_session(db, session_id)
    opts = AnalysisOptions.of_stored(session.analysis, resample=settings.resample)
    rows = db.execute(select(View.id, CameraLocation.label, View.stop_id, View.detected, View.excluded,
                             type_coerce(View.corners_px, LargeBinary), type_coerce(View.residuals_px, LargeBinary),
                             Calibration.source, Calibration.image_width, Calibration.image_height)
                      .join(CameraLocation, CameraLocation.id == View.location_id)
                      .outerjoin(Calibration, Calibration.location_id == CameraLocation.id)
                      .where(CameraLocation.session_id == session_id)
                      .order_by(CameraLocation.d_mm, CameraLocation.id, View.stop_id)).all()
    points: _Points = {}
    located: dict[str, tuple[tuple[int, int], list[resolve_joint.StoredView]]] = {}
    for view_id, loc_label, stop, detected, excluded, corners, residuals, source, width, height in rows:
        points[view_id] = (corners, residuals)
        if source == CalibrationSource.IMAGES:
            located.setdefault(loc_label, ((width, height), []))[1].append(resolve_joint.StoredView(
                stop, detected, excluded, None if corners is None else points_from_blob(corners)))
    stored = [resolve_joint.StoredLocation(loc_label, size, tuple(views))
              for loc_label, (size, views) in located.items()]
    board = analysis.board_from_spec(session.board_spec)
    return points, resolve_joint.JointAhead.start(pool, board, stored, exclude, opts, settings.workers)


def _load_session(db: Session, session_id: int, points: _Points | None = None) -> SessionRow:
    """Load session `session_id` with every row a re-solve reads or replaces (its locations with their views,
    calibration, hand-eye, burst frames and their images, registrations and averaging trials; its tracker
    readings and robot poses) in a few queries, instead of one lazy load per location and relationship.
    The views' corner and residual arrays (px) are read in one more query as their stored bytes (or taken from
    `points`, view id → those bytes, read already), each with one frombuffer (`_load_view_points`), not as the
    column's nested lists.
    The caller keeps the returned row while it works: the session's identity map holds its objects weakly,
    so a row nobody refers to is dropped and would be loaded again, lazily."""
    views = selectinload(SessionRow.locations).selectinload(CameraLocation.views).options(
        defer(View.corners_px), defer(View.residuals_px))
    per_location = [selectinload(SessionRow.locations).selectinload(rel) for rel in (
        CameraLocation.calibration, CameraLocation.hand_eye, CameraLocation.burst_frames,
        CameraLocation.registrations, CameraLocation.averaging_trials)]
    frames = selectinload(SessionRow.locations).selectinload(CameraLocation.burst_frames).selectinload(BurstFrame.image)
    session = db.scalars(select(SessionRow).where(SessionRow.id == session_id).options(
        views, *per_location, frames, selectinload(SessionRow.tracker_readings),
        selectinload(SessionRow.robot_poses))).one()
    _load_view_points(db, session, points)
    return session


def _load_view_points(db: Session, session: SessionRow, points: _Points | None = None) -> None:
    """Give every loaded view row of `session` its stored corners and residuals (N × 2 px) as float64 arrays, read
    in one query as their bytes (`store.arrays.points_from_blob`), as the rows' loaded values (no change to
    write). The column's own reader makes a list of lists per view, which the re-solve turned back into arrays;
    `PointArray` takes either when a value is written or compared. `points` (view id → those bytes): read already."""
    if points is None:
        rows = db.execute(select(View.id, type_coerce(View.corners_px, LargeBinary),
                                 type_coerce(View.residuals_px, LargeBinary))
                          .join(CameraLocation, CameraLocation.id == View.location_id)
                          .where(CameraLocation.session_id == session.id))
        points = {view_id: (corners, residuals) for view_id, corners, residuals in rows}
    for loc in session.locations:
        for view in loc.views:
            corners, residuals = points[view.id]
            set_committed_value(view, "corners_px", None if corners is None else points_from_blob(corners).copy())
            set_committed_value(view, "residuals_px",
                                None if residuals is None else points_from_blob(residuals).copy())


class Resolves:
    """Starts re-solves: the job row, then `run_resolve` on `queue`."""

    def __init__(self, factory: sessionmaker[Session], settings: Settings, queue: JobQueue) -> None:
        self.factory, self.settings, self.queue = factory, settings, queue

    def start(self, session_id: int, label: str, exclude: list[str]) -> ResolveTicket:
        with self.factory() as db, db.begin():
            ticket = start_resolve(db, session_id, label, exclude, self.settings)
            self.queue.defer(db, ticket.job_id, None)
        self.queue.submit(ticket.job_id,
                           lambda progress: run_resolve(self.factory, self.settings, ticket.job_id, progress))
        return ticket


#: The distortion coefficients in OpenCV's order, as `std` names them.
_DIST_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")


def study_still_holds(used: dict[str, Any] | None, now: dict[str, Any]) -> str | None:
    """Why a stored burst study made with the intrinsics `used` still holds under `now` (both
    `pipeline.analyse.study_intrinsics`: fx, fy, cx, cy px, dist, σ): every parameter moved by no more than
    its σ (the larger of the two models' σ, so the test is the same both ways: a re-solve and its undo
    agree). None: a parameter moved by more (named in no message: the study simply runs again), or nothing
    is known of the study's intrinsics, or the distortion model changed."""
    if not used or used.get("dist_model") != now.get("dist_model") or len(used.get("dist", [])) != len(now["dist"]):
        return None
    old = {"fx": used["fx"], "fy": used["fy"], "cx": used["cx"], "cy": used["cy"],
           **dict(zip(_DIST_NAMES, used["dist"], strict=False))}
    new = {"fx": now["fx"], "fy": now["fy"], "cx": now["cx"], "cy": now["cy"],
           **dict(zip(_DIST_NAMES, now["dist"], strict=False))}
    worst = 0.0
    for key, value in new.items():
        sigmas = [s for s in ((used.get("std") or {}).get(key), (now.get("std") or {}).get(key)) if s is not None]
        moved = abs(float(value) - float(old[key]))
        if not sigmas:  # a fixed parameter: it holds only unchanged
            if moved != 0.0:
                return None
            continue
        sigma = max(float(x) for x in sigmas)
        if moved > sigma:
            return None
        worst = max(worst, moved / sigma if sigma > 0 else 0.0)
    return f"the intrinsics it used moved by at most {worst:.2f} σ (fx, fy, cx, cy and the distortion)"


def resolve_session(session: SessionRow, data_dir: Path, exclude: dict[str, list[str]] | None = None,
                    resample: int = resampling.DEFAULT_GROUPS,
                    progress: Callable[[float, str], None] | None = None,
                    frames: Mapping[str, dict[str, list[Path]]] | None = None, workers: int = 1,
                    ahead: resolve_joint.JointAhead | None = None) -> None:
    """Re-solve every image-based location of `session` from its stored corners under the session's
    `analysis.intrinsics` mode, with `exclude` (label → stops) replacing those locations' exclusions.
    `frames` (label → stop → frame files, in frame order): a location's burst frames read from these files
    instead of its stored ones (an extension's, whose image rows are written after the re-solve).

    Own calibrations: a location whose exclusions do not change keeps its stored own solve (`resolve_own.own_solve`);
    with `exclude` None every one is solved again. Poses, ΔY, registrations and hand-eye are redone where the
    camera model changed: every location in `shared` mode (one model), the re-solved ones (those in
    `exclude` and any other whose stored own solve did not hold, so was solved again in full; all when it is
    None) otherwise. A frame-processing study (burst frames read from the store
    under `data_dir`) is redone for those only where the intrinsics it used moved by more than their σ
    (`study_still_holds`; always when `exclude` is None). `progress(fraction 0..0.95, step)` is told each
    step, when given, naming what is redone and what is kept (not from inside a write transaction on SQLite:
    its report would wait for that one).

    Threads, as the import's: the joint model (`shared`, or `per_location`'s consistency reference) is solved from
    the stored corners on a thread of its own while the own solves run (`resolve_joint.JointAhead`, or `ahead`, the
    one the caller started with these `exclude`: taken only where the own solves used its views, so the same bits);
    `workers` (VANTAGE_WORKERS) threads for its jackknife's replicates, every location's
    re-posing and σ(ΔY) and a study's detections (`pipeline.Inputs.workers`; the same figures to the bit).
    """
    report = progress or (lambda fraction, step: None)
    opts = AnalysisOptions.of_stored(session.analysis, resample=resample)
    mode = opts.intrinsics
    board = analysis.board_from_spec(session.board_spec)
    options = opts.options
    located = [loc for loc in session.locations
               if loc.calibration is not None and loc.calibration.source == CalibrationSource.IMAGES]
    overrides = exclude or {}
    robot = handeye_svc.robot_of(session)
    # analysis.adjustment joint: one adjustment over every location, as the import ran it (services.joint_stage)
    coupled = joint_inputs.couples_locations(opts, robot)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="vantage-resolve") as pool:
        if ahead is None:
            stored = [resolve_joint.StoredLocation.of(loc) for loc in located]
            ahead = resolve_joint.JointAhead.start(pool, board, stored, overrides, opts, workers)
        outcomes, same_views, solved = _own_solves(board, located, exclude, options, resample, mode, report,
                                                   full=coupled and mode == "per_location")
        file_shared = _stored_file_model(session, located) if mode == "file" \
            else ahead.model(outcomes) if ahead is not None else None
    # The camera model changed for every location in `shared` mode (one model), for the re-solved ones otherwise:
    # those in `exclude` and any unchanged one whose stored solve did not hold (`resolve_own.own_solve` SOLVED), which a
    # fresh import would store as solved now.
    recompute = None if mode == "shared" or exclude is None or coupled else set(overrides) | solved
    store = ImageStore(data_dir)
    given = frames or {}
    bursts = {loc.label: given[loc.label] if loc.label in given else _stored_bursts(loc, store)
              for loc in located if loc.label in given or loc.burst_frames}
    inputs = pipeline.Inputs(board, opts, joint_inputs.tracker_of(session), robot, workers)
    by_label = {loc.label: loc for loc in located}

    def keep_study(measured: LocationAnalysis) -> str | None:
        loc = by_label[measured.label]
        if exclude is None or not loc.filter_study:
            return None
        why = study_still_holds((loc.uncertainty or {}).get("study_intrinsics"), study_intrinsics(measured.result))
        return None if why is None else f"{why}; its burst frames are not decoded again"

    kept_handeye: set[str] = set()

    def keep_handeye(calibrated: LocationResult) -> str | None:
        """A location whose views did not change keeps its hand-eye when the model moved within its σ (not one
        solved again in full: its stored rows did not hold)."""
        loc = by_label[calibrated.label]
        if calibrated.label not in same_views or calibrated.label in solved or loc.hand_eye is None:
            return None
        why = study_still_holds((loc.uncertainty or {}).get("handeye_intrinsics"), study_intrinsics(calibrated))
        if why is not None:
            kept_handeye.add(calibrated.label)
        return why

    report(0.6, _recompute_step(recompute, coupled and mode != "shared"))
    done = pipeline.analyse(inputs, outcomes, bursts, recompute=recompute, file_model=file_shared, progress=report,
                            span=(0.6, 0.95), keep_study=keep_study, keep_handeye=keep_handeye)
    _store(located, done, kept_handeye)


def _recompute_step(recompute: set[str] | None, coupled: bool) -> str:
    """The progress step naming what the re-solve recomputes: the labels in `recompute`, or every location (None),
    under the new shared model or, `coupled` by the joint adjustment in their own models, for their hand-eye."""
    if recompute is not None:
        return f"recomputing {', '.join(sorted(recompute))} only"
    if coupled:
        return ("recomputing every location's poses, ΔY, registration and hand-eye: one joint adjustment couples "
                "them (a study only where its intrinsics moved by more than σ)")
    return ("recomputing every location's poses, ΔY and registration under the new shared model (a hand-eye or "
            "study only where its intrinsics moved by more than σ)")


def _own_solves(board: Board, located: list[CameraLocation], exclude: dict[str, list[str]] | None,
                options: CalibrationOptions, resample: int, mode: str,
                report: Callable[[float, str], None],
                full: bool = False) -> tuple[list[LocationResult], set[str], set[str]]:
    """(each located location's own solve under `exclude` (label → stops; None: every one solved again), the
    labels whose views and exclusions this re-solve does not change, the labels solved in full
    (`resolve_own.own_solve` SOLVED)); `report` told each, over 0.05..0.6.
    `full`: every own solve in full, as the import made it, also where the views did not change."""
    overrides = exclude or {}
    outcomes = []
    same_views: set[str] = set()
    solved: set[str] = set()
    for i, loc in enumerate(located):
        before = [v.stop_id for v in loc.views if v.excluded]
        wanted = overrides.get(loc.label, before)
        if exclude is not None and sorted(wanted) == sorted(before):
            same_views.add(loc.label)
        outcome, how = resolve_own.own_solve(board, loc, wanted, options, resample,
                                             changed=full or loc.label not in same_views, mode=mode)
        report(0.05 + 0.55 * (i + 1) / len(located), f"{loc.label}: own calibration {how} ({i + 1}/{len(located)})")
        outcomes.append(outcome)
        if how == resolve_own.SOLVED:
            solved.add(loc.label)
    return outcomes, same_views, solved


def _stored_file_model(session: SessionRow, located: list[CameraLocation]) -> intrinsics_svc.SharedModel:
    """The intrinsics file's model as the session stored it (`analysis.intrinsics` 'file'); InvalidInputError
    when no location keeps one."""
    stored = next(((loc.uncertainty or {}).get("shared_intrinsics") for loc in located
                   if (loc.uncertainty or {}).get("shared_intrinsics")), None)
    if stored is None:
        raise InvalidInputError(f"session {session.id}: analysis.intrinsics is 'file' but no stored model "
                                "of the intrinsics file is left to re-solve with")
    return intrinsics_svc.SharedModel.from_dict(stored)


def _store(located: list[CameraLocation], done: pipeline.Analysis, kept_handeye: set[str]) -> None:
    """Write the re-solve `done` into the located locations' rows; a location whose hand-eye is in `kept_handeye`
    keeps it, and the intrinsics it was computed with, as a kept study keeps its own."""
    for loc in located:
        if loc.label in done.locations:
            la = done.locations[loc.label]
            old = loc.uncertainty or {}
            if la.study is None and old.get("study_intrinsics") is not None and loc.filter_study:
                # the stored study stays: so does the model it used
                la = dataclasses.replace(la, result=la.result.with_uncertainty(
                    study_intrinsics=old["study_intrinsics"]))
            if loc.label in kept_handeye:
                la = dataclasses.replace(la, result=la.result.with_uncertainty(
                    handeye_intrinsics=old["handeye_intrinsics"]))
            store_analysis(loc, la, keep_handeye=loc.label in kept_handeye, stored_corners=True)
            continue
        # Same corners, same exclusions: only the consistency reference (the joint solve) moved.
        calibrated = done.calibrated[loc.label]
        loc.uncertainty = {**(loc.uncertainty or {}), **{k: calibrated.uncertainty[k] for k in
                                                           ("consistency", "shared_intrinsics")
                                                           if k in calibrated.uncertainty}}


def _stored_bursts(location: CameraLocation, store: ImageStore) -> dict[str, list[Path]]:
    """stop → the stored frame files of the location's bursts, in frame order."""
    bursts: dict[str, list[Path]] = {}
    for f in sorted(location.burst_frames, key=lambda f: (f.stop_id, f.frame_index)):
        bursts.setdefault(f.stop_id, []).append(store.absolute(f.image.path))
    return bursts
