"""The import layout: `session.json` and the folder around it (README "Import layout").

A session folder (or a zip of one) holds::

    session.json             name, notes, board, camera, locations (label, d_mm, reference, position)
    LOC1/01.png 02.png ...   one image per robot stop; the file stem is the stop id
    LOC1/bursts/01/*.png     optional: K frames taken at stop 01, for the averaging study
    LOC2/calibration.yml     optional, instead of images: a calibration with per-view extrinsics
    tracker.csv              optional: stop,x_mm,y_mm,z_mm (tracker frame)
    robot.csv                optional: the flange pose per stop (robot base frame; "robot" in session.json)

Everything is validated here, before anything is written, and every error names the file and field.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Final, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from vantage.core import formats
from vantage.core.camera_model import MAX_IMAGE_SIDE_PX
from vantage.core.filters import parse_filters
from vantage.core.robot_pose import ROTATIONS, Rotation
from vantage.errors import InvalidInputError

MANIFEST_NAME = "session.json"
TRACKER_NAME = "tracker.csv"
ROBOT_NAME = "robot.csv"
FORMAT_TAG: Final = "vantage-session/1"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
CALIBRATION_STEMS = ("calibration",)
CALIBRATION_SUFFIXES = formats.CALIBRATION_SUFFIXES  # of every registered camera-model format (live)
LABEL_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
STOP_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")


class _Strict(BaseModel):
    # allow_inf_nan: Python's JSON reads NaN and Infinity, which no length, size or distance may be.
    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True, allow_inf_nan=False)


class BoardIn(_Strict):
    """The checkerboard: inner corners and square size (mm), and the ΔY corner labelling."""

    cols: int = Field(ge=2, le=200, description="inner corners along the board x axis", examples=[11])
    rows: int = Field(ge=2, le=200, description="inner corners along the board y axis", examples=[8])
    square_mm: float = Field(gt=0, le=1000, description="square size, mm", examples=[15.0])
    pairing: Literal["x_edges", "y_edges"] = "x_edges"
    use_outline: bool = False
    outline_width_mm: float | None = Field(default=None, gt=0)
    outline_height_mm: float | None = Field(default=None, gt=0)


class CameraIn(_Strict):
    name: str = Field(min_length=1, max_length=200, examples=["DFK Z12GP031"])
    width_px: int | None = Field(default=None, gt=0, le=MAX_IMAGE_SIDE_PX)
    height_px: int | None = Field(default=None, gt=0, le=MAX_IMAGE_SIDE_PX)
    pixel_size_um: float | None = Field(default=None, gt=0)
    lens_mm: float | None = Field(default=None, gt=0)
    serial: str | None = Field(default=None, max_length=200)


class LocationIn(_Strict):
    label: str = Field(examples=["LOC1"])
    d_mm: float = Field(ge=0, description="distance along the rail from the reference location, mm")
    reference: bool = False
    position_mm: tuple[float, float, float] | None = Field(
        default=None, description="measured optical-centre position (world/tracker frame), mm",
    )
    exclude: list[Annotated[str, Field(max_length=128)]] = Field(
        default_factory=list, max_length=10_000, description="stop ids left out of the calibration")

    @field_validator("label")
    @classmethod
    def _label(cls, v: str) -> str:
        if not LABEL_RE.fullmatch(v):
            raise ValueError("label must be 1-64 letters, digits, '_', '-' or '.', starting with a letter or digit")
        return v


class AnalysisIn(_Strict):
    dist_model: Literal["k1k2", "k1k2p1p2", "k1k2p1p2k3", "rational"] = "k1k2p1p2k3"
    detector: Literal["classic", "sb"] = "classic"
    registration: Literal["svd", "simplex"] = "svd"
    filters: list[dict[str, Any]] | None = Field(
        default=None, description="candidate image filters of the filter study (vantage.core.filters); "
                                  "null = the default set")
    intrinsics: Literal["per_location", "shared", "file"] = Field(
        default="shared", description="one camera model per location, one joint model for all, or the model of "
                                      "intrinsics.yml / the intrinsics/ image set (README \"Intrinsics\")")


class RobotIn(_Strict):
    """The robot whose flange poses robot.csv holds: the rotation convention of that file (README "Robot poses")."""

    rotation: Rotation = Field(description="rotation columns of robot.csv", examples=["axis_angle_rad"])
    name: str = Field(default="", max_length=200, examples=["UR10e"])


class Manifest(_Strict):
    """`session.json`."""

    format: Literal["vantage-session/1"] = FORMAT_TAG
    name: str = Field(min_length=1, max_length=200)
    notes: str = ""
    board: BoardIn
    camera: CameraIn
    locations: list[LocationIn] = Field(min_length=1)
    analysis: AnalysisIn = Field(default_factory=AnalysisIn)
    robot: RobotIn | None = None

    @model_validator(mode="after")
    def _locations(self) -> Manifest:
        labels = [loc.label for loc in self.locations]
        dupes = sorted({x for x in labels if labels.count(x) > 1})
        if dupes:
            raise ValueError(f"duplicate location labels: {', '.join(dupes)}")
        refs = [loc.label for loc in self.locations if loc.reference]
        if len(refs) > 1:
            raise ValueError(f"only one location may be the reference, got {', '.join(refs)}")
        if not refs:
            # The paper's way: the first location (d = 0) is the reference.
            first = min(self.locations, key=lambda loc: loc.d_mm)
            first.reference = True
        return self

    @property
    def reference(self) -> LocationIn:
        return next(loc for loc in self.locations if loc.reference)


def _describe(error: ValidationError, source: str) -> str:
    parts = []
    for e in error.errors()[:5]:
        where = ".".join(str(p) for p in e["loc"]) or "(top level)"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown field"
        elif e["type"] == "missing":
            msg = "missing required field"
        parts.append(f"{where}: {msg}")
    more = f" (+{len(error.errors()) - 5} more)" if len(error.errors()) > 5 else ""
    return f"{source}: " + "; ".join(parts) + more


def parse_manifest(data: bytes | str, source: str = MANIFEST_NAME) -> Manifest:
    """Parse and validate `session.json` content; errors name the field and what was expected."""
    if isinstance(data, bytes):
        try:
            data = data.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            raise InvalidInputError(f"{source}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        raw = json.loads(data)
    except json.JSONDecodeError as exc:
        raise InvalidInputError(f"{source}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise InvalidInputError(f"{source}: JSON nested too deeply") from None
    if not isinstance(raw, dict):
        raise InvalidInputError(f"{source}: expected a JSON object, got {type(raw).__name__}")
    try:
        manifest = Manifest.model_validate(raw)
    except ValidationError as exc:
        raise InvalidInputError(_describe(exc, source)) from None
    if manifest.analysis.filters is not None:
        try:
            parse_filters(manifest.analysis.filters, "analysis.filters")
        except InvalidInputError as exc:
            raise InvalidInputError(f"{source}: {exc}") from None
    return manifest


@dataclass
class LocationFiles:
    """What the folder of one location holds (paths relative to the session folder)."""

    label: str
    images: dict[str, Path] = field(default_factory=dict)  # stop id -> image
    bursts: dict[str, list[Path]] = field(default_factory=dict)  # stop id -> frames, sorted
    calibration: Path | None = None


@dataclass
class SessionFolder:
    root: Path
    manifest: Manifest
    locations: dict[str, LocationFiles]
    tracker_csv: Path | None
    #: `analysis.intrinsics: "file"`: the intrinsics file, or the intrinsics image set (stop → image).
    intrinsics_file: Path | None = None
    intrinsics_images: dict[str, Path] = field(default_factory=dict)
    robot_csv: Path | None = None


def _stop_id(path: Path, where: str) -> str:
    stop = path.stem
    if not STOP_RE.fullmatch(stop):
        raise InvalidInputError(
            f"{where}: file name {path.name!r} does not give a valid stop id "
            "(letters, digits, '_', '-', '.'; at most 128 characters)"
        )
    return stop


def scan_folder(root: Path) -> SessionFolder:
    """Read `session.json` and index the images, bursts, calibrations and tracker file under `root`.

    Raises InvalidInputError naming the file for: a missing manifest, a location folder missing or
    empty, a folder no location names, two images with the same stop id, an unsupported file.
    """
    manifest_path = root / MANIFEST_NAME
    if not manifest_path.is_file():
        raise InvalidInputError(f"no {MANIFEST_NAME} at the top of the session folder (or zip)")
    manifest = parse_manifest(manifest_path.read_bytes())
    declared = {loc.label for loc in manifest.locations}
    intrinsics_file, intrinsics_images = scan_intrinsics(root, manifest, declared)
    for child in sorted(root.iterdir()):
        if child.name == INTRINSICS_DIR and INTRINSICS_DIR not in declared:
            continue
        if child.is_dir() and child.name not in declared and not child.name.startswith((".", "__MACOSX")):
            raise InvalidInputError(
                f"folder {child.name}/ is not a location of {MANIFEST_NAME} (locations: {', '.join(sorted(declared))})"
            )
    locations: dict[str, LocationFiles] = {}
    for loc in manifest.locations:
        files = scan_location(root, loc.label)
        _require_one_source(files)
        check_excluded(loc, files)
        locations[loc.label] = files
    tracker = root / TRACKER_NAME
    return SessionFolder(root=root, manifest=manifest, locations=locations,
                         tracker_csv=tracker.relative_to(root) if tracker.is_file() else None,
                         intrinsics_file=intrinsics_file, intrinsics_images=intrinsics_images,
                         robot_csv=_robot_csv(root, manifest.robot))


INTRINSICS_STEM = "intrinsics"
INTRINSICS_DIR = "intrinsics"


def scan_intrinsics(root: Path, manifest: Manifest, declared: set[str]) -> tuple[Path | None, dict[str, Path]]:
    """The intrinsics file (`intrinsics.yml`, any calibration suffix) or image set (`intrinsics/`) at the top
    of the layout. `analysis.intrinsics: "file"` needs exactly one of them; other modes refuse both."""
    files = sorted(p for p in root.iterdir() if p.is_file() and p.stem.lower() == INTRINSICS_STEM
                   and p.suffix.lower() in CALIBRATION_SUFFIXES)
    folder = root / INTRINSICS_DIR
    has_folder = folder.is_dir() and INTRINSICS_DIR not in declared
    mode = manifest.analysis.intrinsics
    if mode != "file":
        if files or has_folder:
            given = files[0].name if files else f"{INTRINSICS_DIR}/"
            raise InvalidInputError(f"{given}: intrinsics given but {MANIFEST_NAME} analysis.intrinsics is {mode!r}; "
                                    "set it to \"file\" to use them, or leave them out")
        return None, {}
    if len(files) + has_folder > 1:
        names = [p.name for p in files] + ([f"{INTRINSICS_DIR}/"] if has_folder else [])
        raise InvalidInputError("analysis.intrinsics \"file\": give one of intrinsics.yml or intrinsics/, got "
                                + " and ".join(names))
    if files:
        return files[0].relative_to(root), {}
    if not has_folder:
        raise InvalidInputError(f"{MANIFEST_NAME}: analysis.intrinsics is \"file\" but there is no intrinsics.yml "
                                f"(or .json/.xml/.cameramodel) and no {INTRINSICS_DIR}/ folder of board images at the "
                                "top of the session")
    images: dict[str, Path] = {}
    for path in sorted(folder.iterdir()):
        rel = path.relative_to(root)
        if path.name.startswith("."):
            continue
        if path.is_dir() or path.suffix.lower() not in IMAGE_SUFFIXES:
            raise InvalidInputError(f"{rel}: only board images ({', '.join(IMAGE_SUFFIXES)}) may sit in "
                                    f"{INTRINSICS_DIR}/")
        images[_stop_id(path, str(rel))] = rel
    if not images:
        raise InvalidInputError(f"{INTRINSICS_DIR}/: no images; it needs board images that fill the frame")
    return None, images


def _robot_csv(root: Path, robot: RobotIn | None, stored_rotation: str | None = None) -> Path | None:
    """robot.csv (relative to `root`) if present; it needs a rotation convention, from the `robot` block of
    session.json or (an extension) the stored session's."""
    present = (root / ROBOT_NAME).is_file()
    if present and robot is None and stored_rotation is None:
        raise InvalidInputError(f"{ROBOT_NAME}: {MANIFEST_NAME} has no \"robot\" block; robot.csv needs "
                                f"\"robot\": {{\"rotation\": ...}}, one of {', '.join(ROTATIONS)}")
    if robot is not None and not present:
        raise InvalidInputError(f"{MANIFEST_NAME}: robot: a robot is declared but there is no {ROBOT_NAME}")
    return Path(ROBOT_NAME) if present else None


def scan_location(root: Path, label: str) -> LocationFiles:
    """Index the folder `root/label`: images by stop id, bursts, a calibration file."""
    folder = root / label
    if not folder.is_dir():
        raise InvalidInputError(f"location {label}: folder {label}/ is missing")
    files = LocationFiles(label=label)
    for path in sorted(folder.iterdir()):
        rel = path.relative_to(root)
        if path.name.startswith("."):
            continue
        if path.is_dir():
            if path.name != "bursts":
                raise InvalidInputError(f"{rel}/: unexpected folder (only bursts/ may sit in a location)")
            files.bursts = _scan_bursts(root, path)
            continue
        suffix = path.suffix.lower()
        if path.stem.lower() in CALIBRATION_STEMS and suffix in CALIBRATION_SUFFIXES:
            files.calibration = rel
        elif suffix in IMAGE_SUFFIXES:
            stop = _stop_id(path, str(rel))
            if stop in files.images:
                raise InvalidInputError(
                    f"location {label}: two images for stop {stop!r} ({files.images[stop].name} and {path.name})"
                )
            files.images[stop] = rel
        else:
            raise InvalidInputError(
                f"{rel}: unsupported file (images: {', '.join(IMAGE_SUFFIXES)}; "
                "or calibration.yml/json/xml/cameramodel)"
            )
    return files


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


class ExtensionManifest(_Strict):
    """`session.json` of an extension zip: only the new locations (board and camera are the session's)."""

    format: Literal["vantage-session/1"] = FORMAT_TAG
    locations: list[LocationIn] = Field(default_factory=list)
    robot: RobotIn | None = None


@dataclass
class ExtensionFolder:
    root: Path
    new_locations: list[LocationIn]
    new_files: dict[str, LocationFiles]
    bursts: dict[str, dict[str, list[Path]]]  # existing label -> stop -> frames
    tracker_csv: Path | None
    robot_csv: Path | None = None
    robot: RobotIn | None = None


#: Fields only a whole session's session.json has: an extension takes the board and camera of its session.
FULL_SESSION_FIELDS = ("board", "camera")


def _refuse_full_session(raw: object) -> None:
    """A whole session's session.json given as an extension: say so, instead of listing its fields as unknown."""
    if isinstance(raw, dict) and all(key in raw for key in FULL_SESSION_FIELDS):
        name = f" {raw['name']!r}" if isinstance(raw.get("name"), str) else ""
        raise InvalidInputError(
            f"{MANIFEST_NAME}: this is a full session{name} (it has a board and a camera) — use Upload to import "
            "it as a new session; a zip that extends this one holds a session.json with only `locations`, "
            "LOCx/bursts/ folders and/or a tracker.csv")


def scan_extension(root: Path, existing: set[str], stored_robot_rotation: str | None = None) -> ExtensionFolder:
    """Index an extension of a stored session: new locations (declared in an optional session.json),
    bursts for existing locations, a tracker.csv and/or a robot.csv. Errors name the file."""
    manifest_path = root / MANIFEST_NAME
    new: list[LocationIn] = []
    robot: RobotIn | None = None
    if manifest_path.is_file():
        try:
            raw = json.loads(manifest_path.read_bytes().decode("utf-8-sig"))
            _refuse_full_session(raw)
            parsed = ExtensionManifest.model_validate(raw)
            new, robot = parsed.locations, parsed.robot
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InvalidInputError(f"{MANIFEST_NAME}: not valid UTF-8 JSON ({exc})") from None
        except RecursionError:
            raise InvalidInputError(f"{MANIFEST_NAME}: JSON nested too deeply") from None
        except ValidationError as exc:
            raise InvalidInputError(_describe(exc, MANIFEST_NAME)) from None
    clash = sorted({loc.label for loc in new} & existing)
    if clash:
        raise InvalidInputError(f"{MANIFEST_NAME}: location(s) {', '.join(clash)} exist already; "
                                "an extension adds new locations (or bursts to existing ones)")
    declared = {loc.label for loc in new}
    new_files: dict[str, LocationFiles] = {}
    bursts: dict[str, dict[str, list[Path]]] = {}
    for child in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith((".", "__MACOSX"))):
        if child.name in declared:
            files = scan_location(root, child.name)
            _require_one_source(files)
            check_excluded(next(loc for loc in new if loc.label == child.name), files)
            new_files[child.name] = files
        elif child.name in existing:
            files = scan_location(root, child.name)
            if files.images or files.calibration is not None:
                raise InvalidInputError(f"{child.name}/: location {child.name} exists; only bursts/ may be added "
                                        "to it (declare a new location in session.json for new images)")
            bursts[child.name] = files.bursts
        else:
            raise InvalidInputError(f"folder {child.name}/ is neither a location of the session "
                                    f"({', '.join(sorted(existing))}) nor declared in {MANIFEST_NAME}")
    missing = sorted(declared - set(new_files))
    if missing:
        raise InvalidInputError(f"location(s) {', '.join(missing)} declared in {MANIFEST_NAME} have no folder")
    tracker = root / TRACKER_NAME
    tracker_rel = tracker.relative_to(root) if tracker.is_file() else None
    robot_rel = _robot_csv(root, robot, stored_robot_rotation)
    if not new_files and not bursts and tracker_rel is None and robot_rel is None:
        raise InvalidInputError("the extension holds nothing to add: new locations, bursts, a tracker.csv "
                                "or a robot.csv")
    return ExtensionFolder(root, new, new_files, bursts, tracker_rel, robot_rel, robot)


def _scan_bursts(root: Path, bursts_dir: Path) -> dict[str, list[Path]]:
    bursts: dict[str, list[Path]] = {}
    for stop_dir in sorted(bursts_dir.iterdir()):
        rel = stop_dir.relative_to(root)
        if not stop_dir.is_dir():
            raise InvalidInputError(f"{rel}: expected a folder per stop under bursts/")
        stop = _stop_id(stop_dir, str(rel))
        frames = sorted(p for p in stop_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        others = sorted(p.name for p in stop_dir.iterdir() if p.suffix.lower() not in IMAGE_SUFFIXES)
        if others:
            raise InvalidInputError(f"{rel}/: not image files: {', '.join(others[:3])}")
        if not frames:
            raise InvalidInputError(f"{rel}/: empty burst folder")
        bursts[stop] = [f.relative_to(root) for f in frames]
    return bursts
