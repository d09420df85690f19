"""The import layout: `session.json` and the folder around it (README "Import layout").

A session folder (or a zip of one) holds::

    session.json             name, notes, board, camera, locations (label, d_mm, reference, position)
    LOC1/01.png 02.png ...   one image per robot stop; the file stem is the stop id
    LOC1/bursts/01/*.png     optional: K frames taken at stop 01, for the averaging study
    LOC2/calibration.yml     optional, instead of images: a calibration with per-view extrinsics
    tracker.csv              optional: stop,x_mm,y_mm,z_mm (tracker frame)
    robot.csv                optional: the flange pose per stop (robot base frame; "robot" in session.json)

`session.json` is validated here and the folder's layout, from its names, in `vantage.services.import_plan`,
before anything is written; every error names the file and field.
"""

from __future__ import annotations

import json
import re
from typing import Annotated, Any, Final, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from vantage.core import formats, targets
from vantage.core.camera_model import MAX_IMAGE_SIDE_PX, DistortionModel
from vantage.core.detection import Detector
from vantage.core.filters import parse_filters
from vantage.core.registration import Method
from vantage.core.robot_pose import Rotation
from vantage.errors import InvalidInputError
from vantage.services.analysis_options import DEFAULTS, Adjustment, IntrinsicsMode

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
    # The calibration target (vantage.core.targets); a board without `type` is a chessboard, as before.
    type: str = Field(default="chessboard", description="chessboard, charuco or aprilgrid", examples=["charuco"])
    dictionary: str | None = Field(default=None, max_length=40, description="charuco: OpenCV's ArUco dictionary",
                                   examples=["DICT_5X5_100"])
    marker_mm: float | None = Field(default=None, gt=0, le=1000, description="charuco: marker side, mm")
    legacy_pattern: bool = Field(default=False, description="charuco: pattern of OpenCV < 4.6 / calib.io")
    first_marker: int = Field(default=0, ge=0, le=100_000, description="charuco: id of the board's first marker")

    @model_validator(mode="after")
    def _target(self) -> BoardIn:
        if self.type in targets.TARGET_KINDS and self.type not in targets.detector_kinds():
            raise InvalidInputError(f"board.type: {self.type!r} targets have no detector in Vantage yet (detectors: "
                                    f"{', '.join(targets.detector_kinds())})")
        targets.target_from_fields(self.model_dump())  # InvalidInputError naming board.<field> and its value
        return self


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
    """`analysis` of session.json; the defaults are `analysis_options.DEFAULTS`, which the job parses it into."""

    dist_model: DistortionModel | None = Field(
        default=DEFAULTS.dist_model, description="distortion model; null or absent: chosen by the data "
                                                 "(k1k2p1p2k3, k3 dropped when its σ exceeds its value)")
    detector: Detector = DEFAULTS.detector
    registration: Method = DEFAULTS.registration
    filters: list[dict[str, Any]] | None = Field(
        default=None, description="candidate image filters of the filter study (vantage.core.filters); "
                                  "null = the default set")
    intrinsics: IntrinsicsMode = Field(
        default=DEFAULTS.intrinsics,
        description="one camera model per location, one joint model for all, or the model of "
                    "intrinsics.yml / the intrinsics/ image set (README \"Intrinsics\")")
    skew: bool = Field(default=DEFAULTS.skew, description="estimate the skew γ = K[0, 1], px (Zhang's 7-parameter "
                                                          "intrinsics; OpenCV's solve refined by least squares)")
    adjustment: Adjustment = Field(default=DEFAULTS.adjustment,
                                   description="hand-eye numbers from the sequential path or from one joint "
                                               "adjustment over every corner of every location")


class RepeatabilityIn(_Strict):
    """The robot's declared repeatability: σ per axis of a reported flange pose (position mm, base frame;
    orientation deg). A datasheet's ISO 9283 "±0.03 mm" is about 3σ of the position's scatter: write 0.01."""

    translation_mm: float = Field(gt=0, le=100, description="σ per axis of the reported flange position, mm",
                                  examples=[0.01])
    rotation_deg: float = Field(gt=0, le=10, description="σ per axis of the reported flange orientation, deg",
                                examples=[0.002])


class RobotIn(_Strict):
    """The robot whose flange poses robot.csv holds: the rotation convention of that file (README "Robot poses");
    or `poses`, a pose file as a robot or a ROS tool wrote it (docs/robot-poses.md), with its format and units."""

    rotation: Rotation | None = Field(default=None, description="rotation columns of robot.csv (needed with "
                                      "robot.csv)", examples=["axis_angle_rad"])
    poses: str | None = Field(default=None, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$",
                              description="instead of robot.csv: a pose file at the top of the session folder, "
                              "one pose per image in capture order", examples=["RobotPosesVec.txt"])
    format: Literal["auto", "matrix", "easy_handeye", "moveit"] = Field(
        default="auto", description="the pose file's format (auto: .yaml/.yml/.samples by their keys, else matrix)")
    units: Literal["auto", "mm", "m"] = Field(default="auto", description="the pose file's position units "
                                              "(auto: detected, and stated in the report)")
    name: str = Field(default="", max_length=200, examples=["UR10e"])
    mount: Literal["eye_to_hand", "eye_in_hand"] | None = Field(
        default=None, description="not given: found from the data (eye_to_hand unless the poses fit only the other "
        "way); eye_to_hand: the camera stands still and the board rides on the flange "
        "(solved: base_from_cam, flange_from_board); eye_in_hand: the camera rides on the flange (flange_from_cam, "
        "base_from_board)")
    repeatability: RepeatabilityIn | None = Field(
        default=None, description="σ per axis of the reported flange poses, the prior of their adjustment in "
        "analysis.adjustment: joint; not given: 0.01 mm / 0.002° assumed, and the report says so")

    @model_validator(mode="after")
    def _source(self) -> RobotIn:
        if self.poses is None and self.rotation is None:
            raise ValueError("robot.rotation is required with robot.csv (or name a pose file in robot.poses)")
        if self.poses is not None and self.rotation is not None:
            raise ValueError(f"robot.rotation is for robot.csv; robot.poses {self.poses!r} is read by its format")
        return self


class TrackerIn(_Strict):
    """The tracker whose readings tracker.csv holds: its declared σ per axis of a reading (tracker frame, mm), the
    weight of each reading in `analysis.adjustment: joint`. A datasheet's MPE (e.g. "±15 µm + 6 µm/m") is about 2σ
    at the distance it is stated for: at 5 m it is 0.045 mm, so write 0.023."""

    sigma_mm: float = Field(gt=0, le=10, description="σ per axis of a tracker reading, mm", examples=[0.02])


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
    tracker: TrackerIn | None = Field(
        default=None, description="the tracker of tracker.csv: its σ per axis of a reading, the weight of the "
        "readings in analysis.adjustment: joint; not given: 0.02 mm assumed, and the report says so")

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
    except ValueError:  # Python refuses integers of more than 4300 digits
        raise InvalidInputError(f"{source}: a number has more than 4300 digits") from None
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


class ExtensionManifest(_Strict):
    """`session.json` of an extension zip: only the new locations (board and camera are the session's), the robot
    block of its poses, and the tracker of its tracker.csv (its σ replaces the session's)."""

    format: Literal["vantage-session/1"] = FORMAT_TAG
    locations: list[LocationIn] = Field(default_factory=list)
    robot: RobotIn | None = None
    tracker: TrackerIn | None = Field(
        default=None, description="the tracker of the extension's tracker.csv: its σ per axis of a reading, stored "
        "as the session's and used by every later adjustment; not given: the session's σ is kept")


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


def parse_extension_manifest(data: bytes) -> tuple[list[LocationIn], RobotIn | None]:
    """The new locations and the robot block of an extension's `session.json` (`parse_extension`)."""
    parsed = parse_extension(data)
    return parsed.locations, parsed.robot


def parse_extension(data: bytes) -> ExtensionManifest:
    """An extension's `session.json`: its new locations, robot block and tracker block; errors name the field."""
    try:
        raw = json.loads(data.decode("utf-8-sig"))
        _refuse_full_session(raw)
        parsed = ExtensionManifest.model_validate(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InvalidInputError(f"{MANIFEST_NAME}: not valid UTF-8 JSON ({exc})") from None
    except RecursionError:
        raise InvalidInputError(f"{MANIFEST_NAME}: JSON nested too deeply") from None
    except ValidationError as exc:
        raise InvalidInputError(_describe(exc, MANIFEST_NAME)) from None
    except InvalidInputError:
        raise
    except ValueError:  # Python refuses integers of more than 4300 digits
        raise InvalidInputError(f"{MANIFEST_NAME}: a number has more than 4300 digits") from None
    return parsed
