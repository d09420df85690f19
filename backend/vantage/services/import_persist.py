"""The import's last step: store the files and write the rows of what the analysis found, in the caller's
transaction (the job commits it whole, or nothing: README "Import layout")."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sqlalchemy import select
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session

from vantage.core.board import Board
from vantage.core.location_analysis import LocationAnalysis
from vantage.core.robot_pose import RobotPoses
from vantage.errors import InvalidInputError
from vantage.services import handeye as handeye_svc
from vantage.services.import_plan import ImportPlan, LocationFiles
from vantage.services.manifest import LocationIn
from vantage.store.files import ImageStore, StagedFiles
from vantage.store.models import BurstFrame, CameraLocation, Image, TrackerReading, utcnow
from vantage.store.models import Session as SessionRow
from vantage.store.results import put_location_analysis

#: Hashes per `IN (...)` lookup of stored images (well under SQLite's and PostgreSQL's parameter limits).
_LOOKUP_BATCH = 500


@dataclass(frozen=True)
class PlanAnalysis:
    """What an import job found for a new session's plan (`import_run.analyse_plan`): the board (mm), the
    tracker readings (stop → point in the tracker frame, mm), the robot poses (None: no robot.csv) and each
    location's analysis (label → `LocationAnalysis`)."""

    board: Board
    tracker: dict[str, np.ndarray]
    robot: RobotPoses | None
    locations: dict[str, LocationAnalysis]


def store_files(store: ImageStore, db: Session, paths: list[Path], width_height: dict[Path, tuple[int, int]],
                 staged: StagedFiles | None = None) -> dict[Path, int]:
    """Put files into the store and return their Image row ids (rows reused when the content exists).

    Staged files (hashed ahead by `staged`) are placed by it (renamed, or copied); others are copied.
    `width_height`: path → (w, h) px of an image ((0, 0) when absent).
    """
    return store_file_groups(store, db, [paths], width_height, staged)


def store_file_groups(store: ImageStore, db: Session, groups: Sequence[Sequence[Path]],
                      width_height: Mapping[Path, tuple[int, int]],
                      staged: StagedFiles | None = None) -> dict[Path, int]:
    """`store_files` of several groups of files at once: one lookup and one insert for all of them, the new
    rows numbered as one `store_files` call per group, in order, numbers them (each group's new contents in
    hash order; a content in two groups belongs to the first)."""
    paths = list(dict.fromkeys(p for g in groups for p in g))
    infos = {p: staged.info(p) if staged is not None else store.describe(p) for p in paths}
    hashes = sorted({i.sha256 for i in infos.values()})
    known: dict[str, int] = {}
    for k in range(0, len(hashes), _LOOKUP_BATCH):
        chunk = hashes[k:k + _LOOKUP_BATCH]
        known.update(db.execute(select(Image.sha256, Image.id).where(Image.sha256.in_(chunk))).all())
    new: dict[str, dict[str, object]] = {}
    fresh: list[str] = []
    for group in groups:
        added: list[str] = []
        for path in group:
            info = infos[path]
            if info.sha256 in known or info.sha256 in new:
                continue
            if staged is not None:
                staged.place(path, info)
            else:
                store.put(path, info)
            w, h = width_height.get(path, (0, 0))
            new[info.sha256] = dict(sha256=info.sha256, size_bytes=info.size_bytes, path=info.rel_path,
                                    media_type=info.media_type, width=w, height=h, created_at=utcnow())
            added.append(info.sha256)
        fresh.extend(sorted(added))
    if new:
        # Another import of the same files may insert them between the lookup and this insert (two jobs at
        # once): the row it commits is reused (PostgreSQL waits for its transaction), the file is the same
        # content at the same path either way.
        # One small statement executed for many rows (in order: the same ids), not a VALUES list of every row:
        # that is a new statement of 7 parameters a row to compile for every count of new files.
        insert = pg_insert if db.get_bind().dialect.name == "postgresql" else sqlite_insert
        statement = insert(Image).on_conflict_do_nothing(index_elements=["sha256"])
        for k in range(0, len(fresh), _LOOKUP_BATCH):
            chunk = fresh[k:k + _LOOKUP_BATCH]
            db.execute(statement, [new[h] for h in chunk])
            known.update(db.execute(select(Image.sha256, Image.id).where(Image.sha256.in_(chunk))).all())
    return {p: known[i.sha256] for p, i in infos.items()}


def put_tracker(session: SessionRow, tracker: dict[str, np.ndarray]) -> None:
    for stop, point in tracker.items():
        prior = next((t for t in session.tracker_readings if t.stop_id == stop), None)
        x, y, z = (float(v) for v in point)
        if prior is None:
            session.tracker_readings.append(TrackerReading(stop_id=stop, x_mm=x, y_mm=y, z_mm=z))
        else:
            prior.x_mm, prior.y_mm, prior.z_mm = x, y, z


def put_bursts(db: Session, store: ImageStore, location: CameraLocation, root: Path,
                bursts: dict[str, list[Path]], size: tuple[int, int], staged: StagedFiles | None = None,
                stored: Mapping[Path, int] | None = None) -> None:
    """The burst frames (stop → frame files under `root`, each `size` (w, h) px) of `location`, a stop's new
    burst replacing its old one; `stored`: the frames' Image row ids when they are in the store already."""
    for stop, rels in bursts.items():
        old = [f for f in location.burst_frames if f.stop_id == stop]
        for frame in old:
            location.burst_frames.remove(frame)  # a new burst of a stop replaces the old one
        if old:
            db.flush()  # the old frames' rows go before the new ones take their (stop, index)
        paths = [root / p for p in rels]
        ids = stored if stored is not None else store_files(store, db, paths, {p: size for p in paths}, staged)
        for k, p in enumerate(paths):
            location.burst_frames.append(BurstFrame(stop_id=stop, frame_index=k, image_id=ids[p]))


def persist_location(db: Session, store: ImageStore, session: SessionRow, root: Path, loc_in: LocationIn,
                     files: LocationFiles, la: LocationAnalysis, staged: StagedFiles | None = None,
                     stored: Mapping[Path, int] | None = None) -> CameraLocation:
    """A new location row with its files and its analysis (calibration, views, registration, hand-eye, studies).
    `stored`: its files' Image row ids (path → id) when `store_file_groups` has stored them already."""
    if any(loc.label == loc_in.label for loc in session.locations):
        raise InvalidInputError(f"session {session.id} already has location {loc_in.label}")
    outcome = la.result
    pos = loc_in.position_mm
    location = CameraLocation(
        label=loc_in.label, d_mm=loc_in.d_mm, is_reference=loc_in.reference and not any(
            loc.is_reference for loc in session.locations),
        position_x_mm=pos[0] if pos else None, position_y_mm=pos[1] if pos else None,
        position_z_mm=pos[2] if pos else None,
    )
    session.locations.append(location)
    paths = [root / rel for rel in files.images.values()]
    ids = stored if stored is not None else store_files(store, db, paths, {p: outcome.image_size for p in paths},
                                                        staged)
    put_location_analysis(location, la, {stop: ids[root / rel] for stop, rel in files.images.items()})
    handeye_svc.apply(location, la.handeye)
    put_bursts(db, store, location, root, files.bursts, outcome.image_size, staged, stored)
    return location


def persist_plan(db: Session, store: ImageStore, session: SessionRow, root: Path, plan: ImportPlan,
                 result: PlanAnalysis, staged: StagedFiles | None = None) -> None:
    """The rows of a new session's locations (`plan.locations`, files under `root`), its tracker readings
    and robot poses, from `result` (`import_run.analyse_plan`)."""
    # One flush at the end: an autoflush per image lookup would make each new location persistent, and every
    # relationship read after it (its views, registrations, hand-eye) a SELECT; the rows are the same.
    # Every location's images and bursts in one lookup and one insert, numbered as location by location.
    groups: list[list[Path]] = []
    sizes: dict[Path, tuple[int, int]] = {}
    for loc_in in plan.locations:
        f, size = plan.files[loc_in.label], result.locations[loc_in.label].result.image_size
        for group in [list(f.images.values()), *f.bursts.values()]:
            groups.append([root / rel for rel in group])
            sizes.update((root / rel, size) for rel in group)
    with db.no_autoflush:
        stored = store_file_groups(store, db, groups, sizes, staged)
        put_tracker(session, result.tracker)
        if result.robot is not None:
            handeye_svc.put_robot(session, result.robot, plan.robot.name if plan.robot else None)
        for loc_in in plan.locations:
            persist_location(db, store, session, root, loc_in, plan.files[loc_in.label],
                             result.locations[loc_in.label], staged, stored)
    db.flush()
