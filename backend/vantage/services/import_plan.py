"""The import plan: what an upload holds and in which order the job reads it, from one read of its names.

The request reads the source's directory once (`index_source`: the zip's central directory, or a folder's
listing), parses `session.json` once, and checks the layout (README "Import layout") with the pure
functions below, which look at entry names only — no file is unpacked, no placeholder is written. The
result, an `ImportPlan`, is stored with the job (`Job.plan`, as JSON); the job extracts and analyses from
it without looking at the directory or the manifest again.

A plan's paths are relative to the session folder (the folder holding session.json), POSIX-style.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any, Literal

from vantage.errors import InvalidInputError
from vantage.services import archive
from vantage.services.archive import ZipLimits
from vantage.services.import_layout import (
    INTRINSICS_DIR,
    LocationFiles,
    Tree,
    check_excluded,
    is_hidden,
    plan_intrinsics,
    plan_location,
    require_one_source,
    robot_pose_file,
)
from vantage.services.manifest import (
    MANIFEST_NAME,
    TRACKER_NAME,
    LocationIn,
    Manifest,
    RobotIn,
    parse_extension,
    parse_manifest,
)

#: Largest session.json read (README "Import layout", limits).
MAX_MANIFEST_BYTES = 1 << 20
PLAN_VERSION = 1

__all__ = [
    "MAX_MANIFEST_BYTES", "PLAN_VERSION", "ImportPlan", "LocationFiles", "SessionFolder", "SourceIndex", "Tree",
    "check_tracker_stops", "index_folder", "index_source", "plan_extension", "plan_extension_source", "plan_import",
    "plan_session_source", "scan_folder",
]


@dataclass
class ImportPlan:
    """What an import or extension reads, found in the request from the upload's names and session.json.

    An import's `locations` are all of session.json's; an extension's the new ones it declares, and
    `bursts` (stored label → stop → frames) what it adds to stored locations. `robot` is session.json's
    robot block (an extension: its own, or None for the stored session's convention). `entries` are the
    files to unpack, as (name in the archive, path in the session folder), in the order the job reads
    them; `source` says whether the upload is a zip or a folder read in place.
    """

    kind: Literal["import", "extend"]
    source: Literal["zip", "folder"]
    locations: list[LocationIn]
    files: dict[str, LocationFiles]
    bursts: dict[str, dict[str, list[Path]]] = field(default_factory=dict)
    tracker_csv: Path | None = None
    robot_csv: Path | None = None
    robot: RobotIn | None = None
    intrinsics_file: Path | None = None
    intrinsics_images: dict[str, Path] = field(default_factory=dict)
    entries: list[tuple[str, str]] = field(default_factory=list)
    #: an extension's declared tracker σ per axis of a reading (mm; its session.json `tracker.sigma_mm`), which
    #: replaces the session's; None: the session's is kept (an import stores its own at the session's creation)
    tracker_sigma_mm: float | None = None

    def read_order(self) -> list[Path]:
        """Every file the job reads, in the order it reads them: tracker, robot poses, calibrations, the
        intrinsics, images location by location, then bursts."""
        rels: list[Path] = [r for r in (self.tracker_csv, self.robot_csv) if r is not None]
        rels += [f.calibration for f in self.files.values() if f.calibration is not None]
        rels += ([self.intrinsics_file] if self.intrinsics_file else []) + list(self.intrinsics_images.values())
        rels += [rel for loc in self.locations for rel in self.files[loc.label].images.values()]
        rels += [rel for loc in self.locations for ps in self.files[loc.label].bursts.values() for rel in ps]
        rels += [rel for stops in self.bursts.values() for ps in stops.values() for rel in ps]
        return rels

    def image_files(self) -> list[Path]:
        """Every image and burst frame the job stores (relative paths), in a stable order."""
        out: list[Path] = []
        for loc in self.locations:
            f = self.files[loc.label]
            out += list(f.images.values()) + [rel for rels in f.bursts.values() for rel in rels]
        out += [rel for stops in self.bursts.values() for ps in stops.values() for rel in ps]
        return out

    def to_json(self) -> dict[str, Any]:
        def files(f: LocationFiles) -> dict[str, Any]:
            return {"images": {s: p.as_posix() for s, p in f.images.items()},
                    "bursts": {s: [p.as_posix() for p in ps] for s, ps in f.bursts.items()},
                    "calibration": f.calibration.as_posix() if f.calibration else None}

        def opt(p: Path | None) -> str | None:
            return p.as_posix() if p is not None else None

        return {
            "version": PLAN_VERSION, "kind": self.kind, "source": self.source,
            "locations": [loc.model_dump(mode="json") for loc in self.locations],
            "files": {label: files(f) for label, f in self.files.items()},
            "bursts": {label: {s: [p.as_posix() for p in ps] for s, ps in stops.items()}
                       for label, stops in self.bursts.items()},
            "tracker_csv": opt(self.tracker_csv), "robot_csv": opt(self.robot_csv),
            "robot": self.robot.model_dump(mode="json") if self.robot else None,
            "intrinsics_file": opt(self.intrinsics_file),
            "intrinsics_images": {s: p.as_posix() for s, p in self.intrinsics_images.items()},
            "entries": [list(e) for e in self.entries],
            "tracker_sigma_mm": self.tracker_sigma_mm,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ImportPlan:
        """The plan `to_json` wrote."""
        if data.get("version") != PLAN_VERSION:
            raise InvalidInputError(f"the job's import plan has version {data.get('version')!r}, expected "
                                    f"{PLAN_VERSION}; upload the session again")

        def files(label: str, f: dict[str, Any]) -> LocationFiles:
            return LocationFiles(label, {s: Path(p) for s, p in f["images"].items()},
                                 {s: [Path(p) for p in ps] for s, ps in f["bursts"].items()},
                                 Path(f["calibration"]) if f["calibration"] else None)

        def opt(p: str | None) -> Path | None:
            return Path(p) if p is not None else None

        return cls(
            kind=data["kind"], source=data["source"],
            locations=[LocationIn.model_validate(loc) for loc in data["locations"]],
            files={label: files(label, f) for label, f in data["files"].items()},
            bursts={label: {s: [Path(p) for p in ps] for s, ps in stops.items()}
                    for label, stops in data["bursts"].items()},
            tracker_csv=opt(data["tracker_csv"]), robot_csv=opt(data["robot_csv"]),
            robot=RobotIn.model_validate(data["robot"]) if data["robot"] else None,
            intrinsics_file=opt(data["intrinsics_file"]),
            intrinsics_images={s: Path(p) for s, p in data["intrinsics_images"].items()},
            entries=[(a, b) for a, b in data["entries"]],
            tracker_sigma_mm=data.get("tracker_sigma_mm"),
        )


def plan_import(names: Sequence[PurePosixPath], manifest: Manifest) -> ImportPlan:
    """The plan of a new session from its entry names (relative to the session folder) and its parsed
    session.json. Raises InvalidInputError naming the file for: a location folder missing or empty, a
    folder no location names, two images with the same stop id, an unsupported file, a bad exclusion, a
    misplaced intrinsics file or robot.csv."""
    tree = Tree(names)
    declared = {loc.label for loc in manifest.locations}
    intrinsics_file, intrinsics_images = plan_intrinsics(tree, manifest.analysis.intrinsics, declared)
    for name, is_dir in tree.children(""):
        if name == INTRINSICS_DIR and INTRINSICS_DIR not in declared:
            continue
        if is_dir and name not in declared and not is_hidden(name):
            raise InvalidInputError(
                f"folder {name}/ is not a location of {MANIFEST_NAME} (locations: {', '.join(sorted(declared))})"
            )
    locations: dict[str, LocationFiles] = {}
    for loc in manifest.locations:
        files = plan_location(tree, loc.label)
        require_one_source(files)
        check_excluded(loc, files)
        locations[loc.label] = files
    if manifest.tracker is not None and not tree.is_file(TRACKER_NAME):
        raise InvalidInputError(f"{MANIFEST_NAME}: tracker.sigma_mm is declared but the session has no "
                                f"{TRACKER_NAME} (its readings)")
    return ImportPlan(kind="import", source="zip", locations=list(manifest.locations), files=locations,
                      tracker_csv=Path(TRACKER_NAME) if tree.is_file(TRACKER_NAME) else None,
                      robot_csv=robot_pose_file(tree, manifest.robot), robot=manifest.robot,
                      intrinsics_file=intrinsics_file, intrinsics_images=intrinsics_images)


def plan_extension(names: Sequence[PurePosixPath], manifest_data: bytes | None, existing: set[str],
                   stored_robot_rotation: str | None = None) -> ImportPlan:
    """The plan of an extension of a stored session (its location labels `existing`): new locations
    (declared in an optional session.json, `manifest_data`), bursts for existing locations, a tracker.csv
    and/or a robot.csv. Errors name the file."""
    tree = Tree(names)
    parsed = parse_extension(manifest_data) if manifest_data is not None else None
    new, robot = (parsed.locations, parsed.robot) if parsed is not None else ([], None)
    tracker_sigma_mm = parsed.tracker.sigma_mm if parsed is not None and parsed.tracker is not None else None
    clash = sorted({loc.label for loc in new} & existing)
    if clash:
        raise InvalidInputError(f"{MANIFEST_NAME}: location(s) {', '.join(clash)} exist already; "
                                "an extension adds new locations (or bursts to existing ones)")
    declared = {loc.label for loc in new}
    new_files: dict[str, LocationFiles] = {}
    bursts: dict[str, dict[str, list[Path]]] = {}
    for name, is_dir in tree.children(""):
        if not is_dir or is_hidden(name):
            continue
        if name in declared:
            files = plan_location(tree, name)
            require_one_source(files)
            check_excluded(next(loc for loc in new if loc.label == name), files)
            new_files[name] = files
        elif name in existing:
            files = plan_location(tree, name)
            if files.images or files.calibration is not None:
                raise InvalidInputError(f"{name}/: location {name} exists; only bursts/ may be added "
                                        "to it (declare a new location in session.json for new images)")
            bursts[name] = files.bursts
        else:
            raise InvalidInputError(f"folder {name}/ is neither a location of the session "
                                    f"({', '.join(sorted(existing))}) nor declared in {MANIFEST_NAME}")
    missing = sorted(declared - set(new_files))
    if missing:
        raise InvalidInputError(f"location(s) {', '.join(missing)} declared in {MANIFEST_NAME} have no folder")
    tracker = Path(TRACKER_NAME) if tree.is_file(TRACKER_NAME) else None
    if tracker_sigma_mm is not None and tracker is None:
        raise InvalidInputError(f"{MANIFEST_NAME}: tracker.sigma_mm is declared but the extension has no "
                                f"{TRACKER_NAME} (the readings it is the σ of)")
    robot_rel = robot_pose_file(tree, robot, stored_robot_rotation, extension=True)
    if not new_files and not bursts and tracker is None and robot_rel is None:
        raise InvalidInputError("the extension holds nothing to add: new locations, bursts, a tracker.csv "
                                "or a robot.csv")
    return ImportPlan(kind="extend", source="zip", locations=new, files=new_files, bursts=bursts,
                      tracker_csv=tracker, robot_csv=robot_rel, robot=robot, tracker_sigma_mm=tracker_sigma_mm)


def check_tracker_stops(tracker_stops: Sequence[str], stops_seen: set[str]) -> None:
    """Every stop of a tracker.csv must be one a location has an image (or a stored view) of; the one check
    of imports and extensions. Skipped when no location has images (only calibration files, whose stops
    are the file's views)."""
    unmatched = [s for s in tracker_stops if s not in stops_seen]
    if unmatched and stops_seen:
        raise InvalidInputError(
            f"tracker.csv: stop(s) {', '.join(unmatched[:5])} match no image of any location "
            f"(stops with images: {', '.join(sorted(stops_seen)[:8])})"
        )


# --- the source: a zip or a folder, indexed once ----------------------------------------------------------------


@dataclass(frozen=True)
class SourceIndex:
    """The files of an upload: a zip (`archive.index_zip`) or a folder read in place (`index_folder`).

    `entries` maps each file's path in the session folder to its name in the source (a zip entry's name,
    or the path relative to the folder)."""

    kind: Literal["zip", "folder"]
    path: Path
    entries: dict[PurePosixPath, str]
    #: A zip's small top-level files read with its directory (session.json): {name: bytes}.
    small: dict[str, bytes] = field(default_factory=dict)

    @property
    def names(self) -> list[PurePosixPath]:
        return list(self.entries)

    def read(self, rel: str, max_bytes: int, what: str | None = None) -> bytes | None:
        """The bytes of file `rel` of the session folder (None when there is none), at most `max_bytes`."""
        name = self.entries.get(PurePosixPath(rel))
        if name is None:
            return None
        if self.kind == "zip":
            if rel not in self.small:
                raise InvalidInputError(f"{what or rel}: only the zip's top-level {MANIFEST_NAME} is read in the "
                                        "request")
            return self.small[rel]
        path = self.path / name
        size = path.stat().st_size
        if size > max_bytes:
            raise InvalidInputError(f"{what or rel} is {size} bytes; at most {max_bytes >> 10} KiB expected")
        return path.read_bytes()


def index_folder(root: Path, limits: ZipLimits) -> SourceIndex:
    """The files under the session folder `root` (hidden folders and macOS resource forks left out; symbolic
    links to folders are not followed), held to the zip's limits on entry counts."""
    if not root.is_dir():
        raise InvalidInputError(f"{root}: not a session folder")
    names: list[PurePosixPath] = []
    for dirpath, dirs, files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if not is_hidden(d))  # e.g. a .git folder: never part of the layout
        rel_dir = PurePosixPath(Path(dirpath).relative_to(root).as_posix())
        names += [rel_dir / f if rel_dir.parts else PurePosixPath(f) for f in sorted(files)
                  if not f.startswith("._")]
    archive.check_entry_counts(names, limits)
    return SourceIndex("folder", root, {n: n.as_posix() for n in names})


def index_source(path: Path, limits: ZipLimits) -> SourceIndex:
    """The index of an upload: a folder's files, or the zip's checked directory (`archive.index_zip`)."""
    if path.is_dir():
        return index_folder(path, limits)
    entries, small = archive.index_zip(path, limits, read=(MANIFEST_NAME,), max_read_bytes=MAX_MANIFEST_BYTES)
    return SourceIndex("zip", path, entries, small)


def _manifest_bytes(index: SourceIndex, required: bool) -> bytes | None:
    data = index.read(MANIFEST_NAME, MAX_MANIFEST_BYTES, MANIFEST_NAME)
    if data is None and required:
        where = "zip (or in its single top folder)" if index.kind == "zip" else "session folder"
        raise InvalidInputError(f"no {MANIFEST_NAME} at the top of the {where}")
    return data


def _with_entries(plan: ImportPlan, index: SourceIndex) -> ImportPlan:
    plan.source = index.kind
    plan.entries = [(index.entries[PurePosixPath(rel.as_posix())], rel.as_posix()) for rel in plan.read_order()]
    return plan


def plan_session_source(index: SourceIndex) -> tuple[Manifest, ImportPlan]:
    """session.json (parsed once) and the plan of a new session from the source's index."""
    data = _manifest_bytes(index, required=True)
    assert data is not None
    manifest = parse_manifest(data)
    return manifest, _with_entries(plan_import(index.names, manifest), index)


def plan_extension_source(index: SourceIndex, existing: set[str], stored_robot_rotation: str | None) -> ImportPlan:
    """The plan of an extension from the source's index (its optional session.json read once)."""
    plan = plan_extension(index.names, _manifest_bytes(index, required=False), existing, stored_robot_rotation)
    return _with_entries(plan, index)


@dataclass
class SessionFolder:
    """A session folder on disk and its plan (`scan_folder`)."""

    root: Path
    manifest: Manifest
    plan: ImportPlan

    @property
    def locations(self) -> dict[str, LocationFiles]:
        return self.plan.files

    @property
    def tracker_csv(self) -> Path | None:
        return self.plan.tracker_csv


def scan_folder(root: Path, limits: ZipLimits | None = None) -> SessionFolder:
    """Read `session.json` and plan the session folder `root` (the checks of `plan_import`)."""
    manifest, plan = plan_session_source(index_folder(root, limits or ZipLimits()))
    return SessionFolder(root, manifest, plan)

