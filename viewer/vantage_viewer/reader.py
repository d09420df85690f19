"""Stored rows → plain dataclasses the scene is built from (the only module that touches the database).

Units and frames are those of the store (`vantage.store.models`): mm, radians, OpenCV pixels; a view's
pose is cam_from_board (X_cam = R(rvec)·X_board + tvec).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import re
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import LargeBinary, Text, cast, select, type_coerce
from sqlalchemy.orm import Session, selectinload

from vantage.core.board import Board
from vantage.core.camera_model import CameraModel
from vantage.core.handeye import FRAMES as HANDEYE_FRAMES
from vantage.core.location_analysis import HandEyeResult, LocationAnalysis
from vantage.core.registration import Registration as TrackerRegistration
from vantage.core.result import ViewResult
from vantage.core.rotation import matrix_from_rvec
from vantage.services.sessions import get_session
from vantage.store.arrays import points_from_blob
from vantage.store.models import BurstFrame, CameraLocation, Image, View
from vantage.store.results import location_result, registration_of

Rigid = tuple[NDArray[np.float64], NDArray[np.float64]]


def stop_sort_key(stop: str) -> tuple[tuple[int, int, str], ...]:
    """Natural order of stop ids: '2' < '10', 'a2' < 'a10'; digits compare as numbers."""
    return tuple((0, int(p), "") if p.isdigit() else (1, 0, p) for p in re.split(r"(\d+)", stop) if p)


@dataclass(frozen=True, eq=False)
class ViewData(ViewResult):
    """One stop seen from one location (`ViewResult`) and its stored image: `image_path` absolute (data_dir
    joined) or None, with its media type."""

    image_path: Path | None = None
    media_type: str | None = None

    @classmethod
    def of(cls, view: ViewResult, image_path: Path | None = None, media_type: str | None = None) -> ViewData:
        """`view` with its image."""
        return cls(**{f.name: getattr(view, f.name) for f in dataclasses.fields(ViewResult)},
                   image_path=image_path, media_type=media_type)

    @functools.cached_property
    def cam_from_board_rt(self) -> Rigid:
        """cam_from_board as (R (3, 3), t (3,) mm), computed once; ValueError if the view has no pose."""
        if self.rvec is None or self.tvec_mm is None:
            raise ValueError(f"stop {self.stop!r} has no board pose")
        return matrix_from_rvec(self.rvec), np.asarray(self.tvec_mm, dtype=np.float64)


@dataclass
class LocationData:
    """A stored location as the scene shows it: its analysis (`LocationAnalysis`: the result with the camera
    model, ΔY and views, the tracker registration and the hand-eye result; None while it has no camera model)
    and what the store keeps beside it: d (mm), the reference flag, its views with their stored images (the
    analysis's own views, in natural stop order), and the filter comparison's frames."""

    label: str
    d_mm: float
    is_reference: bool
    analysis: LocationAnalysis | None = None
    views: list[ViewData] = field(default_factory=list)
    #: The filter study's recommendation ({"filter", "kind", "params"}) and the burst frames of the stop shown
    #: raw beside filtered: the first stop (natural order) with enough frames for it.
    best_filter: dict[str, Any] | None = None
    filter_stop: str | None = None
    filter_frames: list[Path] = field(default_factory=list)

    @property
    def camera(self) -> CameraModel | None:
        """The location's camera model (K px, OpenCV distortion, image size px), or None before it has one."""
        return None if self.analysis is None else self.analysis.result.model

    @property
    def registration(self) -> TrackerRegistration | None:
        """The usable tracker registration (tracker_from_cam, mm): None without one or when it is degenerate."""
        reg = None if self.analysis is None else self.analysis.registration
        return None if reg is None or reg.degenerate else reg

    @property
    def registration_note(self) -> str | None:
        """Why the stored registration does not place the camera (degenerate), or None."""
        reg = None if self.analysis is None else self.analysis.registration
        if reg is None or not reg.degenerate:
            return None
        sv = ", ".join(f"{s:.3g}" for s in reg.singular_values_mm)
        return f"registration is degenerate (singular values {sv} mm): not used to place the camera"

    @property
    def handeye(self) -> HandEyeResult | None:
        """The solved hand-eye result (`solved_handeye`), or None."""
        return None if self.analysis is None else solved_handeye(self.analysis.handeye)

    @property
    def delta_y_mean_mm(self) -> float | None:
        """ΔY of the location (mean of its views' Δy, mm), or None before it has a posed view."""
        result = None if self.analysis is None else self.analysis.result
        return None if result is None or result.n_views == 0 else result.delta_y_mean_mm

    @property
    def overall_error_mm(self) -> float | None:
        """The tracker registration's overall detection error (mm), or None without a usable registration."""
        reg = self.registration
        return None if reg is None else reg.overall_mm

    @property
    def rms_px(self) -> float | None:
        """The calibration's reprojection RMS (px), or None."""
        camera = self.camera
        return None if camera is None else camera.rms_px

    def posed_views(self) -> list[ViewData]:
        return [v for v in self.views if v.posed]


@dataclass
class SessionData:
    id: int
    name: str
    board: Board
    locations: list[LocationData]
    tracker: dict[str, NDArray[np.float64]] = field(default_factory=dict)  # stop → (3,) mm, tracker frame
    cache_dir: Path | None = None  # where derived images are cached (`vantage_viewer.undistort`); None: no cache
    robot: dict[str, NDArray[np.float64]] = field(default_factory=dict)  # stop → base_from_flange (4, 4), mm
    #: eye_to_hand (the cameras stand still, the board rides on the flange) or eye_in_hand (the camera rides on
    #: the flange, the board stands still)
    robot_mount: str = "eye_to_hand"

    @property
    def stops(self) -> list[str]:
        """Every stop id any location saw or the tracker measured, in natural order (the `stop` timeline)."""
        ids = {v.stop for loc in self.locations for v in loc.views} | set(self.tracker)
        return sorted(ids, key=stop_sort_key)


def _array(value: object, shape: tuple[int, ...]) -> NDArray[np.float64] | None:
    return None if value is None else np.asarray(value, dtype=np.float64).reshape(shape)


def _json_text(column: Any) -> Any:
    """The JSON column as its text (CAST in SQL, no JSON type processing): `view_data` parses it."""
    return cast(column, Text)


#: The View columns the scene shows (not corners_cam_mm), with the stored image's path and media type.
#: The JSON arrays come as text: json.loads straight into numpy is twice as fast as the ORM's JSON type;
#: the corner and residual arrays as their stored bytes, read with one frombuffer each.
_VIEW_COLUMNS = (View.location_id, View.stop_id, View.detected, View.excluded, View.failure_reason,
                 _json_text(View.rvec), _json_text(View.tvec_mm), View.rms_px,
                 type_coerce(View.corners_px, LargeBinary), type_coerce(View.residuals_px, LargeBinary),
                 View.delta_y_mm, Image.path, Image.media_type)


def _loads(text: str | None) -> Any:
    return None if text is None else json.loads(text)


def view_data(row: Sequence[Any], data_dir: Path) -> ViewData:
    """A ViewData from one row of `_VIEW_COLUMNS` (JSON as text; image path joined to `data_dir`)."""
    (_, stop, detected, excluded, reason, rvec, tvec, rms, corners, residuals, dy, path, media) = row
    rvec, tvec = _loads(rvec), _loads(tvec)
    return ViewData(
        stop=stop, detected=detected, excluded=excluded, failure_reason=reason, rvec=_array(rvec, (3,)),
        tvec_mm=_array(tvec, (3,)), rms_px=rms, corners_px=None if corners is None else points_from_blob(corners),
        residuals_px=None if residuals is None else points_from_blob(residuals), delta_y_mm=dy,
        image_path=None if path is None else data_dir / path, media_type=media,
    )


def location_data(loc: CameraLocation, views: list[ViewData]) -> LocationData:
    """A location's analysis read back from its rows (`vantage.store.results`) with its `views` (sorted by stop
    in natural order here): the result, the single-frame registration and the stored hand-eye result."""
    views = sorted(views, key=lambda v: stop_sort_key(v.stop))
    analysis = None
    if loc.calibration is not None:
        single = [r for r in loc.registrations if r.n_frames == 1]
        analysis = LocationAnalysis(result=location_result(loc, views),
                                    registration=registration_of(single[0]) if single else None,
                                    handeye=loc.hand_eye.result if loc.hand_eye is not None else None)
    return LocationData(label=loc.label, d_mm=loc.d_mm, is_reference=loc.is_reference, analysis=analysis,
                        views=views, best_filter=(loc.filter_study or {}).get("best"))


def solved_handeye(result: HandEyeResult | None) -> HandEyeResult | None:
    """A stored hand-eye result that has a camera transform (eye_to_hand: base_from_cam + flange_from_board;
    eye_in_hand: flange_from_cam + base_from_board, mm), else None (a `{"message": ...}` of a refused solve)."""
    if result is None:
        return None
    cam_key, board_key = HANDEYE_FRAMES.get(result.get("mount", "eye_to_hand"), HANDEYE_FRAMES["eye_to_hand"])
    return result if result.get(cam_key) is not None and result.get(board_key) is not None else None


def _add_filter_frames(db: Session, rows: Sequence[CameraLocation], locations: list[LocationData],
                       data_dir: Path) -> None:
    """One query for the burst frames of the locations that have a recommended filter: each gets the frames
    of its first stop with enough of them for that filter (`n` in its params, 1 for a spatial filter)."""
    wanted = {row.id: loc for row, loc in zip(rows, locations, strict=True) if loc.best_filter is not None}
    if not wanted:
        return
    frames: dict[tuple[int, str], list[Path]] = defaultdict(list)
    for loc_id, stop, path in db.execute(
            select(BurstFrame.location_id, BurstFrame.stop_id, Image.path).join(Image, BurstFrame.image_id == Image.id)
            .where(BurstFrame.location_id.in_(list(wanted))).order_by(BurstFrame.frame_index)):
        frames[(loc_id, stop)].append(data_dir / path)
    for loc_id, loc in wanted.items():
        n = int((loc.best_filter or {}).get("params", {}).get("n", 1))
        stops = sorted((s for (i, s), ps in frames.items() if i == loc_id and len(ps) >= n), key=stop_sort_key)
        if stops:
            loc.filter_stop, loc.filter_frames = stops[0], frames[(loc_id, stops[0])][:n]


def read_session(db: Session, session_id: int, data_dir: Path) -> SessionData:
    """Everything the recording shows of session `session_id`; NotFoundError if it does not exist (or is importing).

    Six queries whatever the size (session, locations with calibration, registrations and hand-eye, views
    joined to their images, tracker readings, robot poses), and one more for the burst frames of the filter
    comparisons when a location has a filter study: lazy loading cost one query per location and per image.
    """
    s = get_session(db, session_id)
    b = s.board_spec
    board = Board(cols=b.cols, rows=b.rows, square_mm=b.square_mm, pairing=b.pairing.value,
                  use_outline=b.use_outline, outline_width_mm=b.outline_width_mm,
                  outline_height_mm=b.outline_height_mm)
    rows = db.scalars(select(CameraLocation).where(CameraLocation.session_id == s.id)
                      .options(selectinload(CameraLocation.calibration), selectinload(CameraLocation.registrations),
                               selectinload(CameraLocation.hand_eye))
                      .order_by(CameraLocation.d_mm, CameraLocation.id)).all()
    views: dict[int, list[ViewData]] = defaultdict(list)
    for row in db.execute(select(*_VIEW_COLUMNS).outerjoin(Image, View.image_id == Image.id)
                          .join(CameraLocation, View.location_id == CameraLocation.id)
                          .where(CameraLocation.session_id == s.id)):
        views[row[0]].append(view_data(row, data_dir))
    locations = [location_data(loc, views[loc.id]) for loc in rows]
    _add_filter_frames(db, rows, locations, data_dir)
    tracker = {t.stop_id: np.array([t.x_mm, t.y_mm, t.z_mm]) for t in s.tracker_readings}
    robot = {}
    for p in s.robot_poses:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = matrix_from_rvec(p.rvec), (p.x_mm, p.y_mm, p.z_mm)
        robot[p.stop_id] = T
    return SessionData(id=s.id, name=s.name, board=board, locations=locations, tracker=tracker,
                       cache_dir=data_dir / "cache", robot=robot, robot_mount=s.robot_mount or "eye_to_hand")
