"""The extension job: what an upload adds to a stored session (new locations, bursts, tracker readings, robot
poses — robot.csv or a pose file as a robot or a ROS tool wrote it), analysed as an import's are, and the stages
it reruns on the stored locations whose inputs changed; all committed in one transaction. The request side is
`importer.start_extend`."""

from __future__ import annotations

import dataclasses
import functools
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from vantage.core.location_analysis import BurstStudy, HandEyeResult
from vantage.core.registration import Registration
from vantage.core.robot_pose import FlangePoses, RobotPoses, check_stops, read_robot_poses
from vantage.core.robot_pose_files import capture_order, read_pose_file
from vantage.core.tables import read_points
from vantage.errors import InvalidInputError
from vantage.jobs.progress import Progress
from vantage.services import analysis, joint_inputs, pipeline, resolve
from vantage.services import handeye as handeye_svc
from vantage.services.analysis_options import AnalysisOptions
from vantage.services.import_persist import persist_location, put_bursts, put_tracker, store_file_groups
from vantage.services.import_plan import ImportPlan, check_tracker_stops
from vantage.services.import_run import ImportTicket, analyse_locations, first_step, load_plan, staged_plan
from vantage.services.sessions import get_session
from vantage.settings import Settings
from vantage.store.files import ImageStore, Ready, store_lock
from vantage.store.models import CameraLocation
from vantage.store.models import Session as SessionRow
from vantage.store.results import apply_averaging, apply_filters, apply_registration, location_result

log = logging.getLogger(__name__)


def unweighted_sigma_note(ext: ImportPlan, options: AnalysisOptions, robot: Mapping[str, np.ndarray]) -> str | None:
    """The note for a `tracker.sigma_mm` (mm) an extension declares for a session whose readings it weighs nothing:
    the σ weighs the readings in the joint adjustment only (`joint_inputs.couples_locations`: `analysis.adjustment:
    joint` with robot poses); the sequential registration fits the readings unweighted. None when it has an effect
    or none is declared."""
    if ext.tracker_sigma_mm is None or joint_inputs.couples_locations(options, robot):
        return None
    why = "no robot poses" if options.adjustment == "joint" else f"analysis.adjustment {options.adjustment}"
    return (f"session.json: tracker.sigma_mm {ext.tracker_sigma_mm:g} mm is stored, but weighs nothing in this "
            f"session ({why}): it is the readings' weight in the joint adjustment only")


@dataclass(frozen=True)
class _Remeasured:
    """What an extension recomputes of a location it does not add (each part None: left as stored)."""

    registration: tuple[Registration | None] | None = None  # a 1-tuple: the new registration may be None
    handeye: tuple[HandEyeResult | None] | None = None
    study: BurstStudy | None = None


def _references(session: SessionRow, ext: ImportPlan, root: Path, ready: Ready
                ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], RobotPoses | None]:
    """(tracker stop → point mm, robot stop → base_from_flange mm, the extension's own robot poses or None):
    the stored readings with the extension's new ones over them; the readings' σ the extension's declared one
    (session.json `tracker.sigma_mm`), else the session's."""
    tracker = joint_inputs.tracker_of(session)  # with the session's declared σ, or the extension's over it
    if ext.tracker_sigma_mm is not None:
        tracker.sigma_mm = ext.tracker_sigma_mm
    stored_stops = {v.stop_id for loc in session.locations for v in loc.views}
    if ext.tracker_csv is not None:
        new_points = read_points(ready(root / ext.tracker_csv), strict_columns=True)
        check_tracker_stops(new_points.stops, stored_stops | {s for f in ext.files.values() for s in f.images})
        tracker.update({s: new_points.points_mm[i] for i, s in enumerate(new_points.stops)})
    robot = handeye_svc.robot_of(session)
    new_robot = _new_robot(session, ext, root, ready, robot, stored_stops)
    if new_robot is not None:
        # the bits a re-solve reads back from what put_robot stores (`handeye.as_stored`)
        robot.update(handeye_svc.as_stored(new_robot).by_stop())
        robot.mount = new_robot.mount
        robot.repeatability = new_robot.repeatability
        if new_robot.units_note is not None:  # a pose file's units: how they were read goes into the report
            robot.units_note, robot.units_declared = new_robot.units_note, new_robot.units_declared
    return tracker, robot, new_robot


def _new_robot(session: SessionRow, ext: ImportPlan, root: Path, ready: Ready, robot: FlangePoses,
               stored_stops: set[str]) -> RobotPoses | None:
    """The extension's robot poses (base_from_flange, mm), read as an import reads them: robot.csv in the
    rotation convention of the extension's robot block (or the stored session's), or the pose file its
    `robot.poses` names (`vantage.core.robot_pose_files`), one pose per image in capture order over the
    extension's new images (over the stored views when it adds none). Errors name the file and the line or
    sample; nothing is stored (the job raises before its transaction)."""
    if ext.robot_csv is None:
        return None
    mount = (ext.robot.mount if ext.robot else None) or robot.mount
    rep = ext.robot.repeatability if ext.robot is not None else None
    repeatability = robot.repeatability if rep is None else (rep.translation_mm, rep.rotation_deg)
    new_stops = {s for f in ext.files.values() for s in f.images}
    if ext.robot is not None and ext.robot.poses is not None:
        stops = capture_order(list(new_stops or stored_stops))
        pose_file = read_pose_file(ready(root / ext.robot_csv), ext.robot.format, units=ext.robot.units,
                                   stops=stops, mount=mount)
        return dataclasses.replace(pose_file.poses, repeatability=repeatability)
    rotation = ext.robot.rotation if ext.robot is not None else session.robot_rotation
    if rotation is None:
        raise InvalidInputError("robot.csv: the session has no robot block in session.json to say "
                                "its rotation convention")
    poses = read_robot_poses(ready(root / ext.robot_csv), rotation, mount=mount)
    check_stops(poses, stored_stops | new_stops)
    return dataclasses.replace(poses, repeatability=repeatability)


def _remeasure(loc: CameraLocation, inputs: pipeline.Inputs, ext: ImportPlan, store: ImageStore, root: Path,
               ready: Ready, report: Callable[[str], None]) -> _Remeasured:
    """The stages an extension reruns on a stored location: the registration when the tracker changed, the
    hand-eye when the robot poses or the tracker did, the burst study when its bursts or the tracker did."""
    board, opts, tracker, robot = inputs.board, inputs.options, inputs.tracker, inputs.robot
    outcome = location_result(loc)
    registration = (pipeline.register(board, outcome, tracker, opts.registration),) \
        if ext.tracker_csv is not None else None
    handeye = (pipeline.hand_eye(board, outcome, robot, tracker, handeye_svc.views_of_location(loc),
                                 loc.calibration.std if loc.calibration else None),) \
        if robot and (ext.robot_csv is not None or ext.tracker_csv is not None) else None
    bursts: dict[str, list[Path]] = {f.stop_id: [] for f in loc.burst_frames}
    for f in sorted(loc.burst_frames, key=lambda f: (f.stop_id, f.frame_index)):
        bursts[f.stop_id].append(store.absolute(f.image.path))
    bursts.update({s: [ready(root / p) for p in ps] for s, ps in ext.bursts.get(loc.label, {}).items()})
    burst_study = None
    if bursts and (loc.label in ext.bursts or ext.tracker_csv is not None):
        report(f"frame-processing study at {loc.label}")
        burst_study = pipeline.study(board, outcome.model, bursts, tracker or None, opts.filters,
                                     method=opts.registration, workers=inputs.workers)
    return _Remeasured(registration, handeye, burst_study)


def run_extend(factory: sessionmaker[Session], settings: Settings, ticket: ImportTicket, progress: Progress,
               live: Any = None, claim: Callable[[Session], None] | None = None) -> None:
    """Analyse what the extension adds, recompute what it changes, commit it all in one transaction
    (`claim(db)` first in it, as in `run_import`).

    New tracker readings re-register every location (from its stored poses) and re-run the averaging
    studies; new bursts re-run that location's study. The files come as an import's do: unpacked in the
    plan's order while the analysis runs, staged ahead, renamed into the store.
    """
    with factory() as db:
        ext = load_plan(db, ticket.job_id)
    progress(0.01, first_step(ext))
    with staged_plan(ticket, ext, settings) as (files, staged):
        root, ready, store = files.root, files.ready, staged.store
        try:
            with factory() as db:
                session = get_session(db, ticket.session_id)
                board = analysis.board_from_spec(session.board_spec)
                # The new locations are solved on their own first; a session-wide intrinsics mode re-solves
                # every location below (`resolve.resolve_session`).
                opts = dataclasses.replace(AnalysisOptions.of_stored(session.analysis, resample=settings.resample),
                                           intrinsics="per_location")
                session_mode = AnalysisOptions.of_stored(session.analysis).intrinsics
                tracker, robot, new_robot = _references(session, ext, root, ready)
                # analysis.adjustment joint: new locations, readings or poses move every location's hand-eye
                # together, so the whole session is re-solved below as the import ran it
                # (`joint_inputs.couples_locations`). New locations need no robot.csv of their own: the poses are
                # keyed per stop, so stops the session already has poses for join the adjustment with them.
                note = unweighted_sigma_note(ext, AnalysisOptions.of_stored(session.analysis), robot)
                if note is not None:
                    log.warning("session %s extension: %s", ticket.session_id, note)
                    progress(0.02, note)
                rejoin = joint_inputs.couples_locations(AnalysisOptions.of_stored(session.analysis), robot) and (
                    bool(ext.locations) or ext.tracker_csv is not None or new_robot is not None)
                results = analyse_locations(root, ext.locations, ext.files, board, opts, tracker, settings,
                                            progress, live, span=(0.05, 0.6), ready=ready,
                                            robot=robot or None) if ext.locations else {}
                inputs = pipeline.Inputs(board, opts, tracker, robot, settings.workers)
                n = max(len(session.locations), 1)
                updates = {}
                for i, loc in enumerate(session.locations):
                    updates[loc.label] = _remeasure(loc, inputs, ext, store, root, ready, functools.partial(
                        progress, 0.6 + 0.3 * i / n))
            files.finish()
        except BaseException:
            files.close()
            raise
        # One camera model for the whole session: the new locations' views join it, so every location is
        # re-solved under it (registrations and studies included); or one joint adjustment of every location,
        # which the new locations, tracker readings or robot poses change.
        resolve_all = bool(ext.locations and session_mode != "per_location") or rejoin
        progress(0.6 if resolve_all else 0.92, "re-solving the session and storing images and results"
                 if resolve_all else "storing images and results")
        with store_lock(settings.data_dir), factory() as db, db.begin():  # no garbage collection meanwhile
            # Nothing is written before the re-solve: on SQLite a write would hold the database's write lock while
            # it runs, and every other writer (the progress reports, other jobs, requests) would wait for it
            # (`resolve.run_resolve`). The new images' rows are inserted after it (`_link_images`): until then
            # the new views and burst frames name no image, and the re-solve reads the new frames from the
            # job's unpacked files (`_new_frames`).
            with db.no_autoflush:
                session = get_session(db, ticket.session_id)
                _store_extension(db, session, ext, updates, results, tracker, new_robot, root, store, staged)
                if resolve_all:
                    resolve.resolve_session(session, settings.data_dir, resample=settings.resample,
                                            progress=_span(progress, 0.6, 0.97),
                                            frames=_new_frames(session, ext, root, store))
                    progress(0.97, "storing images and results")
                _link_images(db, session, ext, results, root, store, staged)
            if claim is not None:
                claim(db)
            db.flush()
    ticket.discard_upload()


#: The image id of a new view or burst frame until `_link_images` sets it (no row has id 0).
_UNLINKED = 0


def _new_frames(session: SessionRow, ext: ImportPlan, root: Path,
                store: ImageStore) -> dict[str, dict[str, list[Path]]]:
    """label → stop → burst frame files, in frame order, of each location the extension brings bursts to: a new
    location's from the job's unpacked files (under `root`); a stored one's stored frames with the extension's
    new bursts (unpacked) over them, stop by stop. The re-solve reads these (`resolve.resolve_session`) before
    the new frames' image rows exist."""
    frames: dict[str, dict[str, list[Path]]] = {}
    for loc_in in ext.locations:
        bursts = ext.files[loc_in.label].bursts
        if bursts:
            frames[loc_in.label] = {s: [root / p for p in bursts[s]] for s in sorted(bursts)}
    for loc in session.locations:
        if loc.label in ext.bursts:
            merged: dict[str, list[Path]] = {}
            for f in sorted(loc.burst_frames, key=lambda f: (f.stop_id, f.frame_index)):
                merged.setdefault(f.stop_id, []).append(store.absolute(f.image.path))
            merged.update({s: [root / p for p in ps] for s, ps in ext.bursts[loc.label].items()})
            frames[loc.label] = dict(sorted(merged.items()))
    return frames


def _link_images(db: Session, session: SessionRow, ext: ImportPlan, results: dict[str, Any], root: Path,
                 store: ImageStore, staged: Any) -> None:
    """Store the extension's new images and burst frames (one lookup and one insert, numbered as location by
    location, `import_persist.store_file_groups`) and link them: the new locations' views and frames, and the
    stored locations' new bursts (a stop's new burst replacing its old one). The first write of the job's
    transaction, after its re-solve."""
    groups: list[list[Path]] = []
    sizes: dict[Path, tuple[int, int]] = {}
    for loc_in in ext.locations:
        f, size = ext.files[loc_in.label], results[loc_in.label].result.image_size
        for group in [list(f.images.values()), *f.bursts.values()]:
            groups.append([root / rel for rel in group])
            sizes.update((root / rel, size) for rel in group)
    stored_sizes: dict[str, tuple[int, int]] = {}
    for loc in session.locations:
        if loc.label in ext.bursts:
            cal = loc.calibration
            assert cal is not None  # an extension's bursts join calibrated locations (checked by its plan)
            stored_sizes[loc.label] = (cal.image_width, cal.image_height)
            for rels in ext.bursts[loc.label].values():
                groups.append([root / rel for rel in rels])
                sizes.update((root / rel, stored_sizes[loc.label]) for rel in rels)
    if not groups:
        return
    ids = store_file_groups(store, db, groups, sizes, staged)
    new = {loc_in.label: ext.files[loc_in.label] for loc_in in ext.locations}
    for loc in session.locations:  # first: a replaced burst's flush (`put_bursts`) must find them linked
        if loc.label in new:
            f = new[loc.label]
            for view in loc.views:
                if view.image_id == _UNLINKED:
                    view.image_id = ids[root / f.images[view.stop_id]]
            for frame in loc.burst_frames:
                if frame.image_id == _UNLINKED:
                    frame.image_id = ids[root / f.bursts[frame.stop_id][frame.frame_index]]
    for loc in session.locations:
        if loc.label in stored_sizes:
            put_bursts(db, store, loc, root, ext.bursts[loc.label], stored_sizes[loc.label], staged, ids)


def _span(progress: Progress, start: float, end: float) -> Callable[[float, str], None]:
    """`progress` told a re-solve's fraction (0..0.95, `resolve.resolve_session`) mapped onto start..end."""
    return lambda fraction, step: progress(start + (end - start) * fraction / 0.95, step)


def _store_extension(db: Session, session: SessionRow, ext: ImportPlan, updates: dict[str, _Remeasured],
                     results: dict[str, Any], tracker: dict[str, np.ndarray], new_robot: RobotPoses | None,
                     root: Path, store: ImageStore, staged: Any) -> None:
    """Put what the extension adds and recomputes into `session`'s rows (tracker points mm, robot poses
    base_from_flange mm, the new locations with their files, the remeasured registrations, hand-eye and studies)."""
    put_tracker(session, {s: p for s, p in tracker.items()})
    if ext.tracker_sigma_mm is not None:  # read back by every later re-solve (`joint_inputs.tracker_of`)
        session.tracker_sigma_mm = ext.tracker_sigma_mm
    if new_robot is not None:
        handeye_svc.put_robot(session, new_robot, ext.robot.name if ext.robot is not None else None)
    for loc_in in ext.locations:  # their images linked by `_link_images`
        f = ext.files[loc_in.label]
        unlinked = {root / rel: _UNLINKED for rel in [*f.images.values(), *(r for b in f.bursts.values() for r in b)]}
        persist_location(db, store, session, root, loc_in, f, results[loc_in.label], staged, unlinked)
    for loc in session.locations:
        u = updates.get(loc.label, _Remeasured())
        if u.registration is not None:
            apply_registration(loc, u.registration[0])
        if u.handeye is not None:
            handeye_svc.apply(loc, u.handeye[0])
        if u.study is not None:
            apply_averaging(loc, u.study.averaging)
            apply_filters(loc, u.study.filters)
