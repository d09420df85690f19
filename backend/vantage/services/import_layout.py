"""The layout of an upload (README "Import layout"), checked from its entry names alone: the folders and files
they make (`Tree`), each location's stop images, bursts and calibration file (`plan_location`), the intrinsics
file or folder (`plan_intrinsics`) and the robot's pose file (`robot_pose_file`). No file is read. Paths are
relative to the session folder, POSIX-style; `vantage.services.import_plan` makes the plan from them.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from vantage.core.robot_pose import ROTATIONS
from vantage.errors import InvalidInputError
from vantage.services.manifest import (
    CALIBRATION_STEMS,
    CALIBRATION_SUFFIXES,
    IMAGE_SUFFIXES,
    MANIFEST_NAME,
    ROBOT_NAME,
    STOP_RE,
    LocationIn,
    RobotIn,
)

INTRINSICS_STEM = "intrinsics"
INTRINSICS_DIR = "intrinsics"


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


def require_one_source(files: LocationFiles) -> None:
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


def robot_pose_file(tree: Tree, robot: RobotIn | None, stored_rotation: str | None = None,
               extension: bool = False) -> Path | None:
    """robot.csv (relative to the session folder) if present; it needs a rotation convention, from the
    `robot` block of session.json or (an extension) the stored session's. Or the pose file robot.poses names
    (imports and extensions alike)."""
    if robot is not None and robot.poses is not None:  # a pose file as a robot or a ROS tool wrote it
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


def is_hidden(name: str) -> bool:
    return name.startswith((".", "__MACOSX"))
