"""Calibration targets: the types (`types`), one view's observation (`observation`), the detector of
each type, registered the way camera-model formats are (`register_detector`), and the board spec of
session.json read into a target (`target_from_fields`).

Frames and units: board frame mm (OpenCV object points, origin at the first inner corner), pixels
OpenCV's (centre of the top-left pixel is (0, 0)). README "Conventions".
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vantage.core.board import Board
from vantage.core.detection import Detection, detect_corners, read_image
from vantage.core.targets.charuco import detect_charuco
from vantage.core.targets.observation import MIN_CORNERS, Observation, on_grid, view_points, visible
from vantage.core.targets.types import (
    DICTIONARIES,
    TARGET_KINDS,
    AprilGrid,
    Charuco,
    CircleGrid,
    Target,
    TargetKind,
    describe,
    kind_of,
)
from vantage.errors import InvalidInputError

__all__ = ["DICTIONARIES", "MIN_CORNERS", "TARGET_KINDS", "AprilGrid", "Charuco", "CircleGrid", "Observation",
           "Target",
           "TargetKind", "describe", "detect", "detect_file_as_detection", "detector_kinds", "kind_of",
           "on_grid", "register_detector", "target_fields", "target_from_fields", "view_points", "visible"]

#: A target's detector: (grey image (h, w), target, name) → Observation.
TargetDetector = Callable[[NDArray[np.generic], Any, str], Observation]

_LOCK = threading.Lock()
_DETECTORS: dict[str, TargetDetector] = {}


def register_detector(kind: str, fn: TargetDetector) -> None:
    """Make `fn` the detector of targets of `kind` ("charuco", …); a kind has one detector."""
    with _LOCK:
        if kind in _DETECTORS:
            raise ValueError(f"a detector for {kind!r} targets is registered already")
        _DETECTORS[kind] = fn


def unregister_detector(kind: str) -> None:
    """Remove the detector of `kind` (a test's throwaway detector)."""
    with _LOCK:
        _DETECTORS.pop(kind, None)


def detector_kinds() -> tuple[str, ...]:
    """The target kinds that have a detector."""
    with _LOCK:
        return tuple(_DETECTORS)


def detect(image: NDArray[np.generic], target: Board, *, name: str = "image") -> Observation:
    """The corners of `target` in a grey (h, w) or BGR image, by the detector registered for its kind.

    Raises InvalidInputError naming `board.type` when no detector is registered for the target's kind."""
    kind = kind_of(target)
    with _LOCK:
        fn = _DETECTORS.get(kind)
    if fn is None:
        raise InvalidInputError(f"board.type: no detector for {kind!r} targets in Vantage (detectors: "
                                f"{', '.join(detector_kinds())})")
    return fn(image, target, name)


def detect_file_as_detection(path: str | Path, target: Board) -> Detection:
    """The import's hook: `detect` on an image file, as a `Detection` whose corners are the full corner
    list with NaN rows for corners not seen (`Observation.as_detection`); unreadable files are data."""
    p = Path(path)
    try:
        img = read_image(p)
    except InvalidInputError as exc:
        return Detection(p.name, (0, 0), reason="unreadable", message=str(exc))
    return detect(img, target, name=p.name).as_detection(target)


def _chessboard(image: NDArray[np.generic], board: Board, name: str) -> Observation:
    d = detect_corners(image, board, name=name)
    if d.corners_px is None:
        return Observation(name, d.image_size, reason=d.reason, message=d.message, seconds=d.seconds)
    return Observation(name, d.image_size, ids=np.arange(board.n_corners, dtype=np.int64), corners_px=d.corners_px,
                       weights=np.ones(board.n_corners), detector=d.detector or "", square_px=d.square_px,
                       seconds=d.seconds)


register_detector("chessboard", _chessboard)
register_detector("charuco", lambda image, target, name: detect_charuco(image, target, name=name))


def _field(fields: Mapping[str, Any], key: str, kind: str) -> Any:
    if fields.get(key) is None:
        raise InvalidInputError(f"board.{key}: a {kind} board needs it (missing)")
    return fields[key]


def _number(fields: Mapping[str, Any], key: str, kind: str) -> float:
    """board.`key` as a float (a length, mm): refused naming the field when it is not a number."""
    value = _field(fields, key, kind)
    try:
        if isinstance(value, bool):
            raise TypeError
        return float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(f"board.{key}: a number of mm, got {value!r}") from None


def _flag(fields: Mapping[str, Any], key: str) -> bool:
    """board.`key` as true or false (absent: false): a string like 'yes' is refused, not read as true."""
    value = fields.get(key)
    if value is None:
        return False
    if not isinstance(value, bool):
        raise InvalidInputError(f"board.{key}: true or false, got {value!r}")
    return value


def _marker_id(fields: Mapping[str, Any], key: str) -> int:
    """board.`key` as a marker id: a whole number ≥ 0 (absent: 0)."""
    value = fields.get(key)
    if value is None:
        return 0
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value) or value < 0:
        raise InvalidInputError(f"board.{key}: a marker id (a whole number ≥ 0), got {value!r}")
    return int(value)


def target_from_fields(fields: Mapping[str, Any]) -> Board:
    """The target a board spec declares (session.json's `board`: `type` and its fields; the chessboard's
    cols, rows, square_mm, pairing, use_outline, outline_*). Errors name the field and what was found."""
    kind = fields.get("type") or "chessboard"
    if kind not in TARGET_KINDS:
        raise InvalidInputError(f"board.type: unknown target type {kind!r}; one of {', '.join(TARGET_KINDS)}")
    common = {k: fields[k] for k in ("cols", "rows", "square_mm", "pairing", "use_outline", "outline_width_mm",
                                     "outline_height_mm") if fields.get(k) is not None}
    if kind == "chessboard":
        extra = sorted(k for k in ("dictionary", "marker_mm", "tag_cols", "tag_rows", "tag_mm")
                       if fields.get(k) is not None)
        if extra:
            raise InvalidInputError(f"board.{extra[0]}: a chessboard has no {extra[0]} (found "
                                    f"{fields[extra[0]]!r}); set board.type to 'charuco' or 'aprilgrid'")
        return Board(**common)
    if kind == "charuco":
        return Charuco(**common, marker_mm=_number(fields, "marker_mm", kind),
                       dictionary=str(_field(fields, "dictionary", kind)),
                       legacy_pattern=_flag(fields, "legacy_pattern"), first_marker=_marker_id(fields, "first_marker"))
    if kind == "circlegrid":
        return CircleGrid.of(int(_field(fields, "cols", kind)), int(_field(fields, "rows", kind)),
                             float(_field(fields, "square_mm", kind)), bool(fields.get("asymmetric") or False))
    grid = AprilGrid.of(int(_field(fields, "tag_cols", kind)), int(_field(fields, "tag_rows", kind)),
                        float(_field(fields, "tag_mm", kind)), float(fields.get("tag_spacing") or 0.3),
                        str(fields.get("family") or "tag36h11"))
    return grid


def target_fields(target: Board) -> dict[str, Any]:
    """The fields of session.json's `board` that declare `target` beyond the chessboard's (type, …)."""
    if isinstance(target, Charuco):
        return {"type": "charuco", "dictionary": target.dictionary, "marker_mm": target.marker_mm,
                "legacy_pattern": target.legacy_pattern, "first_marker": target.first_marker}
    if isinstance(target, AprilGrid):
        return {"type": "aprilgrid", "tag_cols": target.tag_cols, "tag_rows": target.tag_rows,
                "tag_mm": target.tag_mm, "tag_spacing": target.spacing, "family": target.family}
    if isinstance(target, CircleGrid):
        return {"type": "circlegrid", "asymmetric": target.asymmetric}
    return {"type": "chessboard"}
