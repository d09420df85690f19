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
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any, Literal

from vantage.core.robot_pose import ROTATIONS
from vantage.errors import InvalidInputError
from vantage.services import archive
from vantage.services.archive import ZipLimits
from vantage.services.manifest import (
    CALIBRATION_STEMS,
    CALIBRATION_SUFFIXES,
    IMAGE_SUFFIXES,
    MANIFEST_NAME,
    ROBOT_NAME,
    STOP_RE,
    TRACKER_NAME,
    LocationIn,
    Manifest,
    RobotIn,
    parse_extension_manifest,
    parse_manifest,
)

INTRINSICS_STEM = "intrinsics"
INTRINSICS_DIR = "intrinsics"
#: Largest session.json read (README "Import layout", limits).
MAX_MANIFEST_BYTES = 1 << 20
PLAN_VERSION = 1


# --- the layout, from names -----------------------------------------------------------------------------------


class Tree:
    """The folders and files that a list of entry names (relative, POSIX) makes, for the layout checks.

    Raises InvalidInputError when a name appears twice or is both a file and a folder."""

    def __init__(self, names: Iterable[PurePosixPath]) -> None:
        self.files: dict[str, set[str]] = {}
        self.dirs: dict[str, set[str]] = {"": set()}
        for name in names:
            parts = name.parts
            for k in range(len(parts) - 1):
                parent, child = "/".join(parts[:k]), parts[k]
                self.dirs.setdefault(parent, set()).add(child)
                self.dirs.setdefault("/".join(parts[:k + 1]), set())
            parent = "/".join(parts[:-1])
            if parts[-1] in self.files.setdefault(parent, set()):
                raise InvalidInputError("the zip names one path twice (two files, or a file and a folder)")
            self.files[parent].add(parts[-1])
        for parent, files in self.files.items():
            if files & self.dirs.get(parent, set()):
                raise InvalidInputError("the zip names one path twice (two files, or a file and a folder)")

    def is_file(self, rel: str) -> bool:
        parent, _, name = rel.rpartition("/")
        return name in self.files.get(parent, ())

    def is_dir(self, rel: str) -> bool:
        return rel in self.dirs

    def children(self, rel: str) -> list[tuple[str, bool]]:
        """(name, is a folder) of what folder `rel` ("" = the top) holds, sorted by name."""
        out = [(n, False) for n in self.files.get(rel, ())] + [(n, True) for n in self.dirs.get(rel, ())]
        return sorted(out)


def _join(*parts: str) -> str:
    return "/".join(p for p in parts if p)


def _stop_id(name: str, where: str) -> str:
    stop = PurePosixPath(name).stem
    if not STOP_RE.fullmatch(stop):
        raise InvalidInputError(
            f"{where}: file name {name!r} does not give a valid stop id "
            "(letters, digits, '_', '-', '.'; at most 128 characters)"
        )
    return stop


@dataclass
class LocationFiles:
    """What the folder of one location holds (paths relative to the session folder)."""

    label: str
    images: dict[str, Path] = field(default_factory=dict)  # stop id -> image
    bursts: dict[str, list[Path]] = field(default_factory=dict)  # stop id -> frames, sorted
    calibration: Path | None = None


def plan_location(tree: Tree, label: str) -> LocationFiles:
    """Index the folder `label`: images by stop id, bursts, a calibration file."""
    if not tree.is_dir(label):
        raise InvalidInputError(f"location {label}: folder {label}/ is missing")
    files = LocationFiles(label=label)
    for name, is_dir in tree.children(label):
        rel = _join(label, name)
        if name.startswith("."):
            continue
        if is_dir:
            if name != "bursts":
                raise InvalidInputError(f"{rel}/: unexpected folder (only bursts/ may sit in a location)")
            files.bursts = _plan_bursts(tree, rel)
            continue
        path = PurePosixPath(name)
        suffix = path.suffix.lower()
        if path.stem.lower() in CALIBRATION_STEMS and suffix in CALIBRATION_SUFFIXES:
            files.calibration = Path(rel)
        elif suffix in IMAGE_SUFFIXES:
            stop = _stop_id(name, rel)
            if stop in files.images:
                raise InvalidInputError(
                    f"location {label}: two images for stop {stop!r} ({files.images[stop].name} and {name})"
                )
            files.images[stop] = Path(rel)
        else:
            raise InvalidInputError(
                f"{rel}: unsupported file (images: {', '.join(IMAGE_SUFFIXES)}; "
                "or calibration.yml/json/xml/cameramodel)"
            )
    return files


def _plan_bursts(tree: Tree, bursts_dir: str) -> dict[str, list[Path]]:
    bursts: dict[str, list[Path]] = {}
    for name, is_dir in tree.children(bursts_dir):
        rel = _join(bursts_dir, name)
        if not is_dir:
            raise InvalidInputError(f"{rel}: expected a folder per stop under bursts/")
        stop = _stop_id(name, rel)
        inside = tree.children(rel)
        frames = [n for n, d in inside if not d and PurePosixPath(n).suffix.lower() in IMAGE_SUFFIXES]
        others = [n for n, d in inside if d or PurePosixPath(n).suffix.lower() not in IMAGE_SUFFIXES]
        if others:
            raise InvalidInputError(f"{rel}/: not image files: {', '.join(others[:3])}")
        if not frames:
            raise InvalidInputError(f"{rel}/: empty burst folder")
        bursts[stop] = [Path(_join(rel, n)) for n in frames]
    return bursts


def check_excluded(loc: LocationIn, files: LocationFiles) -> None:
    """Every stop a location excludes must name one of its images (checked on names, before detection);
    excluding a stop whose board is then not found is only a note (`analysis.solve_location`)."""
    if not loc.exclude:
        return
    if files.calibration is not None:
        raise InvalidInputError(f"{MANIFEST_NAME}: location {loc.label} excludes stop(s) {', '.join(loc.exclude)}, "
                                f"but its views come from {files.calibration.name}, not from images")
    unknown = [s for s in loc.exclude if s not in files.images]
    if unknown:
        stops = sorted(files.images)
        raise InvalidInputError(f"{MANIFEST_NAME}: location {loc.label} excludes stop(s) {', '.join(unknown)}, which "
                                f"name no image in {loc.label}/ (stops: {', '.join(stops[:10])}"
                                f"{' …' if len(stops) > 10 else ''})")


def _require_one_source(files: LocationFiles) -> None:
    if not files.images and files.calibration is None:
        raise InvalidInputError(f"location {files.label}: no images and no calibration file in {files.label}/")
    if files.images and files.calibration is not None:
        raise InvalidInputError(
            f"location {files.label}: both images and {files.calibration.name}; give one or the other"
        )


def plan_intrinsics(tree: Tree, mode: str, declared: set[str]) -> tuple[Path | None, dict[str, Path]]:
    """The intrinsics file (`intrinsics.yml`, any calibration suffix) or image set (`intrinsics/`) at the top
    of the layout. `analysis.intrinsics: "file"` needs exactly one of them; other modes refuse both."""
    files = sorted(n for n, d in tree.children("") if not d and PurePosixPath(n).stem.lower() == INTRINSICS_STEM
                   and PurePosixPath(n).suffix.lower() in CALIBRATION_SUFFIXES)
    has_folder = tree.is_dir(INTRINSICS_DIR) and INTRINSICS_DIR not in declared
    if mode != "file":
        if files or has_folder:
            given = files[0] if files else f"{INTRINSICS_DIR}/"
            raise InvalidInputError(f"{given}: intrinsics given but {MANIFEST_NAME} analysis.intrinsics is {mode!r}; "
                                    "set it to \"file\" to use them, or leave them out")
        return None, {}
    if len(files) + has_folder > 1:
        names = files + ([f"{INTRINSICS_DIR}/"] if has_folder else [])
        raise InvalidInputError("analysis.intrinsics \"file\": give one of intrinsics.yml or intrinsics/, got "
                                + " and ".join(names))
    if files:
        return Path(files[0]), {}
    if not has_folder:
        raise InvalidInputError(f"{MANIFEST_NAME}: analysis.intrinsics is \"file\" but there is no intrinsics.yml "
                                f"(or .json/.xml/.cameramodel) and no {INTRINSICS_DIR}/ folder of board images at the "
                                "top of the session")
    images: dict[str, Path] = {}
    for name, is_dir in tree.children(INTRINSICS_DIR):
        rel = _join(INTRINSICS_DIR, name)
        if name.startswith("."):
            continue
        if is_dir or PurePosixPath(name).suffix.lower() not in IMAGE_SUFFIXES:
            raise InvalidInputError(f"{rel}: only board images ({', '.join(IMAGE_SUFFIXES)}) may sit in "
                                    f"{INTRINSICS_DIR}/")
        images[_stop_id(name, rel)] = Path(rel)
    if not images:
        raise InvalidInputError(f"{INTRINSICS_DIR}/: no images; it needs board images that fill the frame")
    return None, images


def _robot_csv(tree: Tree, robot: RobotIn | None, stored_rotation: str | None = None,
               extension: bool = False) -> Path | None:
    """robot.csv (relative to the session folder) if present; it needs a rotation convention, from the
    `robot` block of session.json or (an extension) the stored session's. Or the pose file robot.poses names
    (imports only)."""
    if robot is not None and robot.poses is not None:  # a pose file as a robot or a ROS tool wrote it
        if extension:
            raise InvalidInputError(f"{MANIFEST_NAME}: robot.poses: an extension adds robot poses as {ROBOT_NAME}")
        if not tree.is_file(robot.poses):
            raise InvalidInputError(f"{MANIFEST_NAME}: robot.poses names {robot.poses!r}, which is not a file at "
                                    "the top of the session")
        if tree.is_file(ROBOT_NAME):
            raise InvalidInputError(f"{MANIFEST_NAME}: robot.poses names {robot.poses!r} and there is a "
                                    f"{ROBOT_NAME} too; give one of them")
        return Path(robot.poses)
    present = tree.is_file(ROBOT_NAME)
    if present and robot is None and stored_rotation is None:
        raise InvalidInputError(f"{ROBOT_NAME}: {MANIFEST_NAME} has no \"robot\" block; robot.csv needs "
                                f"\"robot\": {{\"rotation\": ...}}, one of {', '.join(ROTATIONS)}")
    if robot is not None and not present:
        raise InvalidInputError(f"{MANIFEST_NAME}: robot: a robot is declared but there is no {ROBOT_NAME}")
    return Path(ROBOT_NAME) if present else None


def _is_hidden(name: str) -> bool:
    return name.startswith((".", "__MACOSX"))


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
        if is_dir and name not in declared and not _is_hidden(name):
            raise InvalidInputError(
                f"folder {name}/ is not a location of {MANIFEST_NAME} (locations: {', '.join(sorted(declared))})"
            )
    locations: dict[str, LocationFiles] = {}
    for loc in manifest.locations:
        files = plan_location(tree, loc.label)
        _require_one_source(files)
        check_excluded(loc, files)
        locations[loc.label] = files
    return ImportPlan(kind="import", source="zip", locations=list(manifest.locations), files=locations,
                      tracker_csv=Path(TRACKER_NAME) if tree.is_file(TRACKER_NAME) else None,
                      robot_csv=_robot_csv(tree, manifest.robot), robot=manifest.robot,
                      intrinsics_file=intrinsics_file, intrinsics_images=intrinsics_images)


def plan_extension(names: Sequence[PurePosixPath], manifest_data: bytes | None, existing: set[str],
                   stored_robot_rotation: str | None = None) -> ImportPlan:
    """The plan of an extension of a stored session (its location labels `existing`): new locations
    (declared in an optional session.json, `manifest_data`), bursts for existing locations, a tracker.csv
    and/or a robot.csv. Errors name the file."""
    tree = Tree(names)
    new, robot = parse_extension_manifest(manifest_data) if manifest_data is not None else ([], None)
    clash = sorted({loc.label for loc in new} & existing)
    if clash:
        raise InvalidInputError(f"{MANIFEST_NAME}: location(s) {', '.join(clash)} exist already; "
                                "an extension adds new locations (or bursts to existing ones)")
    declared = {loc.label for loc in new}
    new_files: dict[str, LocationFiles] = {}
    bursts: dict[str, dict[str, list[Path]]] = {}
    for name, is_dir in tree.children(""):
        if not is_dir or _is_hidden(name):
            continue
        if name in declared:
            files = plan_location(tree, name)
            _require_one_source(files)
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
    robot_rel = _robot_csv(tree, robot, stored_robot_rotation, extension=True)
    if not new_files and not bursts and tracker is None and robot_rel is None:
        raise InvalidInputError("the extension holds nothing to add: new locations, bursts, a tracker.csv "
                                "or a robot.csv")
    return ImportPlan(kind="extend", source="zip", locations=new, files=new_files, bursts=bursts,
                      tracker_csv=tracker, robot_csv=robot_rel, robot=robot)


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
        dirs[:] = sorted(d for d in dirs if not _is_hidden(d))  # e.g. a .git folder: never part of the layout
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

