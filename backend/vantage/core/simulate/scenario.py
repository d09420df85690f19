"""A synthetic experiment, every part configurable: dataclasses with the defaults and JSON loading.

World frame (mm): origin at the work-area centre, X horizontal along the rail, Y horizontal from the
rail towards the work area, Z up. The defaults follow the paper's set-up: a 1.23 MP camera with
4.84 µm pixels and an ~8 mm lens on a straight rail 1.5 m from the work area and 0.55 m above it,
looking down; a 12×9-square board of 15 mm carried by the robot to 8 stops.

A scenario JSON file holds any subset of these fields, nested as here (``{"rail": {"locations": 4}}``);
missing fields take the defaults, an unknown field or a value out of range raises
`InvalidInputError` naming the field (``rail.locatons``). A file may also hold a planner's keys
(`PLANNER_KEYS`, see `vantage.core.plan_cell`), which `load_scenario` ignores. Every field, its
unit and meaning is listed in the `doc` of its dataclass field (`describe_fields()` prints them).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

from vantage.core.robot_pose import Rotation
from vantage.core.targets import Charuco
from vantage.errors import InvalidInputError

PathKind = Literal["linear", "pickplace"]
AimKind = Literal["point", "fixed"]


def _f(default: Any, doc: str, check: str | None = None) -> Any:
    """A dataclass field with its documentation and a range check ("positive", "nonneg", "fraction")."""
    meta = {"doc": doc, "check": check}
    if isinstance(default, list):
        return field(default_factory=functools.partial(list, default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class CameraSpec:
    name: str = _f("sim-cam 1.23 MP", "camera name written to session.json")
    width_px: int = _f(1280, "image width, px", "positive")
    height_px: int = _f(960, "image height, px", "positive")
    pixel_size_um: float = _f(4.84, "pixel pitch, µm", "positive")
    lens_mm: float = _f(8.0, "focal length of the lens, mm; fx = lens_mm / pixel_size", "positive")
    fx_px: float | None = _f(None, "focal length in px; null = lens_mm / pixel_size_um · 1000", "positive")
    fy_px: float | None = _f(None, "vertical focal length in px; null = fx_px (square pixels)", "positive")
    principal_offset_px: list[float] = _f([3.2, -2.7], "principal point minus image centre ((w−1)/2, (h−1)/2), px")
    dist: list[float] = _f([-0.1, 0.05, 0.0, 0.0, 0.0], "OpenCV distortion k1 k2 p1 p2 k3 (5 values)")


@dataclass
class BoardSpec:
    cols: int = _f(11, "inner corners along the board x axis (12 squares)", "positive")
    rows: int = _f(8, "inner corners along the board y axis (9 squares)", "positive")
    square_mm: float = _f(15.0, "square side, mm", "positive")
    margin_mm: float = _f(12.0, "white border around the squares, mm", "nonneg")
    black: float = _f(0.06, "reflectance of the dark squares, 0..1", "fraction")
    white: float = _f(0.85, "reflectance of the light squares and the border, 0..1", "fraction")
    pairing: Literal["x_edges", "y_edges"] = _f("x_edges", "corner pairing of the ΔY metric (README \"Conventions\")")
    target: Literal["chessboard", "charuco"] = _f(
        "chessboard", "target type: 'chessboard', or 'charuco' (ArUco markers in the white squares)")
    marker_mm: float = _f(11.0, "charuco: marker side, mm (smaller than square_mm)", "positive")
    dictionary: str = _f("DICT_5X5_100", "charuco: OpenCV's ArUco dictionary of the markers")
    legacy_pattern: bool = _f(False, "charuco: the pattern of OpenCV < 4.6 and calib.io (even row counts differ)")


@dataclass
class RailSpec:
    start_mm: list[float] = _f([-840.0, -1050.0, 385.0], "first location (d = 0) in the world frame, mm")
    direction: list[float] = _f([1.0, 0.0, 0.0], "rail direction in the world frame (normalised on load)")
    length_mm: float = _f(1330.0, "distance from the first to the last location, mm", "positive")
    locations: int = _f(6, "number of locations, evenly spaced over length_mm (ignored if d_mm is given)", "positive")
    d_mm: list[float] | None = _f(None, "explicit distances along the rail from the first location, mm")
    aim: AimKind = _f("point", "'point': every location re-aimed at aim_point_mm; 'fixed': fixed_rzyx_deg")
    aim_point_mm: list[float] = _f([0.0, 0.0, 0.0], "the point every camera looks at (world, mm)")
    fixed_rzyx_deg: list[float] | None = _f(
        None, "world_from_cam rotation Rz(α)·Ry(β)·Rx(γ) as [α, β, γ] degrees, for aim = 'fixed'")


@dataclass
class PathSpec:
    kind: PathKind = _f("linear", "'linear': collinear stops (the paper); 'pickplace': a 3D pick-and-place arc")
    stops: int = _f(8, "robot stops (one image per stop and location)", "positive")
    start_mm: list[float] = _f([-230.0, 0.0, -120.0], "linear: board centre at the first stop (world, mm)")
    end_mm: list[float] = _f([230.0, 0.0, 120.0], "linear: board centre at the last stop (world, mm)")
    pick_mm: list[float] = _f([-225.0, 55.0, -120.0], "pickplace: board centre at the pick (world, mm)")
    place_mm: list[float] = _f([225.0, -55.0, -85.0], "pickplace: board centre at the place (world, mm)")
    lift_mm: float = _f(195.0, "pickplace: height of the arc above the pick–place line, mm", "nonneg")
    bulge_mm: float = _f(85.0, "pickplace: out-of-plane swing of the arc along Y, mm", "nonneg")
    yaw_span_deg: float = _f(12.0, "pickplace: wrist yaw change about the vertical from pick to place, deg")
    base_pitch_deg: float = _f(
        20.0, "board leaned back about its x axis so its face looks up towards the rail, deg")
    tilt_min_deg: float = _f(25.0, "smallest per-stop tilt away from the base orientation, deg", "nonneg")
    tilt_max_deg: float = _f(45.0, "largest per-stop tilt, deg (about board x and y; x stays horizontal)",
                             "nonneg")
    tilt_y_scale: float = _f(0.6, "scale of the tilt about the (vertical) board y axis vs board x", "nonneg")
    max_obliquity_deg: float = _f(
        55.0, "a stop's tilt is redrawn while some location would see the board's normal more than this "
              "far from its line of sight, deg (steep views defeat the corner detector)", "positive")


@dataclass
class RenderSpec:
    supersample: int = _f(3, "sub-samples per pixel side (anti-aliasing)", "positive")
    texels_per_mm: float = _f(4.0, "board texture resolution, texels per mm", "positive")
    blur_sigma_px: float = _f(0.8, "defocus blur, Gaussian σ, px", "nonneg")
    exposure_dn: float = _f(235.0, "DN of a reflectance-1 surface at the image centre", "positive")
    background: float = _f(0.35, "reflectance of the background behind the board, 0..1", "fraction")
    gain_dn_per_e: float = _f(0.013, "shot noise: variance (DN²) = gain · signal (DN); Gaussian approx.",
                              "nonneg")
    read_noise_dn: float = _f(0.8, "read noise σ, DN", "nonneg")
    vignetting: float = _f(0.18, "relative illumination loss at the image corners (r² fall-off), 0..1",
                           "fraction")
    gradient: list[float] = _f([0.08, -0.05], "linear illumination change across the image width, height")
    frame_margin_px: float = _f(20.0, "every board outline must stay this far inside the frame, px", "nonneg")
    partial_fraction: float = _f(
        0.0, "fraction of each location's views pushed partly out of frame (a rendering device: the "
             "board is shifted in that camera's image plane; ground truth records the pose rendered)",
        "fraction")


@dataclass
class BurstSpec:
    frames: int = _f(0, "frames per stop in LOCk/bursts/<stop>/ (0 = no bursts)", "nonneg")
    vibration_step_px: float = _f(
        0.001, "board vibration: random-walk step per frame, σ per image axis, px (default: the default "
               "scene's best N is 16, as in the paper's Table VII)", "nonneg")
    levels: list[int] = _f([1, 2, 4, 8, 16, 32], "averaging levels N compared in ground truth")
    noise_trials: int = _f(24, "Monte-Carlo noise realisations used to measure the per-frame corner noise",
                           "positive")
    spike_rate: float = _f(0.0, "fraction of burst frames (after the first) that are vibration spikes: the "
                                "board jumps by spike_px for that frame only, 0..1", "fraction")
    spike_px: float = _f(1.5, "size of a vibration spike in the image, px", "nonneg")


@dataclass
class TrackerSpec:
    smr_offset_mm: list[float] = _f(
        [0.0, 0.0, 0.0], "SMR position relative to the board centre in the board frame, mm (default: at "
                         "the centre, on the board plane, the point the app registers)")
    noise_mm: float = _f(0.02, "tracker noise σ per axis, mm", "nonneg")
    rzyx_deg: list[float] = _f([35.0, -4.0, 2.5], "tracker_from_world rotation Rz(α)·Ry(β)·Rx(γ), deg")
    translation_mm: list[float] = _f([2500.0, 800.0, -300.0], "tracker_from_world translation, mm")


@dataclass
class RobotSpec:
    enabled: bool = _f(False, "write robot.csv (the flange poses) and the hand-eye truth (`vantage simulate --robot`)")
    name: str = _f("sim-robot", "robot name written to session.json")
    rotation: Rotation = _f("axis_angle_rad", "rotation convention of robot.csv (README \"Robot poses\")")
    mount: Literal["eye_to_hand", "eye_in_hand"] = _f(
        "eye_to_hand", "eye_to_hand: the cameras stand still and the board rides on the flange; eye_in_hand: the "
        "(single) camera rides on the flange and the board stands still where it is at the first stop")
    camera_offset_mm: list[float] = _f([0.0, -60.0, 90.0], "eye_in_hand: flange_from_cam translation (the camera "
                                       "centre in the flange frame), mm")
    camera_rzyx_deg: list[float] = _f([3.0, -2.0, 1.5], "eye_in_hand: flange_from_cam rotation Rz(α)·Ry(β)·Rx(γ), deg")
    base_position_mm: list[float] = _f([0.0, 650.0, -450.0], "robot base origin in the world frame, mm")
    base_rzyx_deg: list[float] = _f([-90.0, 0.0, 0.0], "world_from_base rotation Rz(α)·Ry(β)·Rx(γ), deg")
    board_offset_mm: list[float] = _f([-75.0, -52.5, 110.0],
                                      "flange_from_board translation (the board origin in the flange frame), mm")
    board_rzyx_deg: list[float] = _f([4.0, -3.0, 2.0], "flange_from_board rotation Rz(α)·Ry(β)·Rx(γ), deg")
    position_noise_mm: float = _f(0.01, "repeatability: σ per axis of the reported flange position, mm (an "
                                  "industrial arm of the ±0.03 mm class)", "nonneg")
    rotation_noise_deg: float = _f(0.002, "repeatability: σ per axis of the reported flange orientation, deg",
                                   "nonneg")


@dataclass
class Scenario:
    name: str = _f("", "session name; empty: made from the path, locations, stops, bursts and seed")
    notes: str = _f("", "free text written to session.json")
    camera: CameraSpec = field(default_factory=CameraSpec)
    board: BoardSpec = field(default_factory=BoardSpec)
    rail: RailSpec = field(default_factory=RailSpec)
    path: PathSpec = field(default_factory=PathSpec)
    render: RenderSpec = field(default_factory=RenderSpec)
    burst: BurstSpec = field(default_factory=BurstSpec)
    tracker: TrackerSpec = field(default_factory=TrackerSpec)
    robot: RobotSpec = field(default_factory=RobotSpec)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


_VECTOR_LENGTHS = {
    "camera.principal_offset_px": 2, "camera.dist": 5, "rail.start_mm": 3, "rail.direction": 3,
    "rail.aim_point_mm": 3, "rail.fixed_rzyx_deg": 3, "path.start_mm": 3, "path.end_mm": 3,
    "path.pick_mm": 3, "path.place_mm": 3, "render.gradient": 2, "tracker.smr_offset_mm": 3,
    "tracker.rzyx_deg": 3, "tracker.translation_mm": 3, "robot.base_position_mm": 3, "robot.base_rzyx_deg": 3,
    "robot.board_offset_mm": 3, "robot.board_rzyx_deg": 3, "robot.camera_offset_mm": 3, "robot.camera_rzyx_deg": 3,
}


def _convert(value: Any, tp: Any, name: str) -> Any:
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            if type(None) in get_args(tp):
                return None
            raise InvalidInputError(f"scenario field {name} must not be null")
        return _convert(value, args[0], name)
    if origin is Literal:
        if value not in get_args(tp):
            raise InvalidInputError(f"scenario field {name} must be one of {list(get_args(tp))}, got {value!r}")
        return value
    if origin is list:
        if not isinstance(value, list):
            raise InvalidInputError(f"scenario field {name} must be a list, got {value!r}")
        (item,) = get_args(tp)
        return [_convert(v, item, f"{name}[{i}]") for i, v in enumerate(value)]
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, name)
    if tp is bool:
        if not isinstance(value, bool):
            raise InvalidInputError(f"scenario field {name} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise InvalidInputError(f"scenario field {name} must be an integer, got {value!r}")
        return int(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise InvalidInputError(f"scenario field {name} must be a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise InvalidInputError(f"scenario field {name} must be a string, got {value!r}")
        return value
    raise TypeError(f"unsupported scenario field type {tp} for {name}")  # a programming error, not input


def _check(value: Any, check: str | None, name: str) -> None:
    if value is None or check is None:
        return
    values = value if isinstance(value, list) else [value]
    for v in values:
        if check == "positive" and not v > 0:
            raise InvalidInputError(f"scenario field {name} must be positive, got {value!r}")
        if check == "nonneg" and not v >= 0:
            raise InvalidInputError(f"scenario field {name} must not be negative, got {value!r}")
        if check == "fraction" and not 0 <= v <= 1:
            raise InvalidInputError(f"scenario field {name} must lie in [0, 1], got {value!r}")


def _build(cls: Any, data: Any, prefix: str) -> Any:
    if not isinstance(data, dict):
        raise InvalidInputError(f"scenario field {prefix or '<root>'} must be an object, got {data!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            where = f"{prefix}.{key}" if prefix else key
            raise InvalidInputError(f"unknown scenario field {where!r} (known here: {', '.join(fields)})")
    kwargs = {}
    for key, value in data.items():
        name = f"{prefix}.{key}" if prefix else key
        converted = _convert(value, hints[key], name)
        _check(converted, fields[key].metadata.get("check"), name)
        if name in _VECTOR_LENGTHS and converted is not None and len(converted) != _VECTOR_LENGTHS[name]:
            raise InvalidInputError(
                f"scenario field {name} needs {_VECTOR_LENGTHS[name]} numbers, got {len(converted)}")
        kwargs[key] = converted
    return cls(**kwargs)


def _validate(s: Scenario) -> None:
    """Cross-field checks the per-field ranges cannot express."""
    if s.board.cols < 2 or s.board.rows < 2:
        raise InvalidInputError(f"scenario field board.cols/rows need at least 2 inner corners, "
                                f"got {s.board.cols}x{s.board.rows}")
    if s.board.target == "charuco":
        try:  # the target's own checks (dictionary, marker)
            Charuco(cols=s.board.cols, rows=s.board.rows, square_mm=s.board.square_mm, pairing=s.board.pairing,
                    marker_mm=s.board.marker_mm, dictionary=s.board.dictionary, legacy_pattern=s.board.legacy_pattern)
        except InvalidInputError as exc:
            raise InvalidInputError(f"scenario field {exc}") from None
    if s.board.black >= s.board.white:
        raise InvalidInputError(f"scenario field board.black ({s.board.black}) must be darker than board.white "
                                f"({s.board.white})")
    if s.path.tilt_min_deg > s.path.tilt_max_deg:
        raise InvalidInputError(f"scenario field path.tilt_min_deg ({s.path.tilt_min_deg}) exceeds "
                                f"path.tilt_max_deg ({s.path.tilt_max_deg})")
    if s.rail.aim == "fixed" and s.rail.fixed_rzyx_deg is None:
        raise InvalidInputError("scenario field rail.fixed_rzyx_deg is required when rail.aim is 'fixed'")
    if s.rail.d_mm is not None:
        d = s.rail.d_mm
        if not d or d[0] != 0.0 or any(b <= a for a, b in zip(d, d[1:], strict=False)):
            raise InvalidInputError(f"scenario field rail.d_mm must start at 0 and increase strictly, got {d}")
    if sum(x * x for x in s.rail.direction) < 1e-12:
        raise InvalidInputError("scenario field rail.direction must not be the zero vector")
    if any(n < 1 for n in s.burst.levels):
        raise InvalidInputError(f"scenario field burst.levels must be positive frame counts, got {s.burst.levels}")
    n_locations = len(s.rail.d_mm) if s.rail.d_mm is not None else s.rail.locations
    if s.robot.enabled and s.robot.mount == "eye_in_hand" and n_locations != 1:
        raise InvalidInputError(f"scenario field robot.mount 'eye_in_hand' puts one camera on the flange: "
                                f"rail.locations must be 1, got {n_locations}")
    if s.rail.locations > 99 or s.path.stops > 999:
        raise InvalidInputError(f"at most 99 locations and 999 stops, got {s.rail.locations} and {s.path.stops}")


#: Top-level keys a planner's cell file adds to a scenario (`vantage plan`); `load_scenario` ignores them,
#: so one CELL.json drives both `vantage plan` and `vantage simulate --scenario`.
PLANNER_KEYS = ("candidates", "corner_noise_px", "averaging_n", "intrinsics", "visibility")


def scenario_from_dict(data: dict[str, Any]) -> Scenario:
    """A validated `Scenario` from a (possibly partial) nested dict; raises `InvalidInputError` naming the field."""
    s: Scenario = _build(Scenario, data, "")
    _validate(s)
    return s


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario JSON file (see module docstring); a parse error names the file and line."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InvalidInputError(f"cannot read scenario file {p}: {exc.strerror}") from exc
    except json.JSONDecodeError as exc:
        raise InvalidInputError(f"scenario file {p} is not JSON: {exc.msg} at line {exc.lineno}") from exc
    if isinstance(data, dict):
        data = {k: v for k, v in data.items() if k not in PLANNER_KEYS}
    return scenario_from_dict(data)


#: The ChArUco board `--target charuco` renders in place of the default chessboard: 9 × 7 squares of 20 mm
#: (180 × 140 mm, the default board's extent) with 15 mm DICT_4X4_50 markers.
CHARUCO_PRESET: dict[str, Any] = {"cols": 8, "rows": 6, "square_mm": 20.0, "marker_mm": 15.0,
                                  "dictionary": "DICT_4X4_50"}


def with_overrides(s: Scenario, *, locations: int | None = None, stops: int | None = None,
                   burst: int | None = None, path: str | None = None,
                   image_size: tuple[int, int] | None = None, robot: bool | None = None,
                   mount: str | None = None, target: str | None = None) -> Scenario:
    """A copy of `s` with the CLI's overrides applied.

    `target` "charuco" renders a ChArUco board; a board left at the default chessboard's size becomes
    `CHARUCO_PRESET` (about the same extent, squares large enough for its markers to be read).

    `image_size` (w, h) keeps the field of view: the pixel pitch, explicit focal lengths and the
    principal-point offset scale with the width ratio (a smaller sensor behind the same optics).
    """
    d = s.to_dict()
    if locations is not None:
        d["rail"]["locations"] = locations
        d["rail"]["d_mm"] = None
    if stops is not None:
        d["path"]["stops"] = stops
    if burst is not None:
        d["burst"]["frames"] = burst
    if path is not None:
        d["path"]["kind"] = path
    if robot is not None:
        d["robot"]["enabled"] = robot
    if mount is not None:
        d["robot"]["mount"] = mount
    if target is not None:
        default = BoardSpec()
        if target == "charuco" and (d["board"]["cols"], d["board"]["rows"], d["board"]["square_mm"]) == (
                default.cols, default.rows, default.square_mm):
            d["board"].update(CHARUCO_PRESET)
        d["board"]["target"] = target
    if image_size is not None:
        w, h = image_size
        scale = w / d["camera"]["width_px"]
        cam = d["camera"]
        cam["width_px"], cam["height_px"] = w, h
        cam["pixel_size_um"] = cam["pixel_size_um"] / scale
        cam["principal_offset_px"] = [v * scale for v in cam["principal_offset_px"]]
        for key in ("fx_px", "fy_px"):
            if cam[key] is not None:
                cam[key] = cam[key] * scale
        d["render"]["frame_margin_px"] = d["render"]["frame_margin_px"] * scale
    return scenario_from_dict(d)


def describe_fields() -> list[tuple[str, str, str]]:
    """(dotted name, default as JSON, doc) of every scenario field — the reference the docs print."""
    rows: list[tuple[str, str, str]] = []

    def walk(cls: Any, prefix: str) -> None:
        for f in dataclasses.fields(cls):
            name = f"{prefix}{f.name}"
            if "doc" in f.metadata:
                default = f.default if f.default_factory is dataclasses.MISSING else f.default_factory()
                rows.append((name, json.dumps(default), f.metadata["doc"]))
            else:
                walk(get_type_hints(cls)[f.name], name + ".")

    walk(Scenario, "")
    return rows
