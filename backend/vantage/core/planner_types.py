"""What a plan takes and gives: the cell, the candidates, the noise and visibility assumed, a prediction.

Frames and units as `vantage.core.planner` (README "Conventions"): lengths mm, camera frame OpenCV's,
transforms 4×4 target first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from vantage.core.board import Board
from vantage.core.camera_model import CameraModel
from vantage.core.corner_noise import NoiseShape
from vantage.errors import InvalidInputError

Mat4 = NDArray[np.float64]
IntrinsicsMode = Literal["shared", "per_location", "known"]
#: The planner's intrinsics modes, the import's default first (`vantage.services.analysis_options`).
INTRINSICS_MODES: tuple[str, ...] = ("shared", "per_location", "known")

@dataclass(frozen=True)
class VisibilityLimits:
    """When a stop counts as visible from a candidate (defaults documented in the README, "Plan").

    `margin_px`: the board outline stays this far inside the image, px (the simulator's
    `render.frame_margin_px`); `max_obliquity_deg`: largest angle between the board normal and the
    line of sight to its centre, degrees (beyond ≈ 55° the classic detector fails on rendered views);
    `min_square_px`: smallest projected square side, px (below ≈ 8 px corners merge at the
    detector's pyramid level); `min_stops`: fewest visible stops for a usable candidate (a registration
    needs 3, a per-location calibration's σ are poor below 4).
    """

    margin_px: float = 20.0
    max_obliquity_deg: float = 55.0
    min_square_px: float = 8.0
    min_stops: int = 4


@dataclass(frozen=True)
class NoiseModel:
    """What the prediction assumes about the measurement.

    `corner_noise_px`: σ of each detected corner coordinate, px, per image axis, for one frame;
    `averaging_n`: frames averaged per stop (σ scales as 1/√N; the detector's bias floor is not
    modelled); `tracker_noise_mm`: σ per axis of a tracker reading, mm; `intrinsics`: "shared" (one model
    from every location's views, the import's default), "per_location" (each location from its own
    views) or "known"; `shared_locations`: in "shared" mode the number L of locations the shared
    solve pools (None: as many as the plan's pool, `predict_candidates`); `dist_model` and
    `fix_aspect_ratio`: the free intrinsics of a calibration (as `CalibrationOptions`); `shape`: how σ
    varies between views (`vantage.core.corner_noise`; None: `corner_noise_px` for every view).
    """

    corner_noise_px: float = 0.03
    averaging_n: int = 1
    tracker_noise_mm: float = 0.0
    intrinsics: IntrinsicsMode = "shared"
    shared_locations: int | None = None
    dist_model: str = "k1k2p1p2k3"
    fix_aspect_ratio: bool = False
    shape: NoiseShape | None = None

    @property
    def sigma_px(self) -> float:
        return self.corner_noise_px / math.sqrt(self.averaging_n)


@dataclass(frozen=True)
class Cell:
    """The fixed part of a plan: camera model, board, the robot's stops and the reporting frame.

    `world_from_board` (M, 4, 4) per stop, mm; `stop_ids` (M,); `ref_from_world` (4, 4): the frame of
    Ex, Ey, Ez (the tracker's); `board_margin_mm`: white border beyond the outer squares, mm (the
    outline is the inner grid plus one square plus this margin on every side).
    """

    model: CameraModel
    board: Board
    world_from_board: NDArray[np.float64]
    stop_ids: tuple[str, ...]
    ref_from_world: Mat4 = field(default_factory=lambda: np.eye(4))
    board_margin_mm: float = 0.0

    def __post_init__(self) -> None:
        T = np.asarray(self.world_from_board, dtype=np.float64)
        if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) == 0:
            raise InvalidInputError(f"world_from_board must be (M, 4, 4) with M ≥ 1, got {T.shape}")
        if len(self.stop_ids) != len(T):
            raise InvalidInputError(f"{len(self.stop_ids)} stop ids for {len(T)} stops")
        object.__setattr__(self, "world_from_board", T)


@dataclass(frozen=True)
class Candidate:
    """A camera pose to predict: `world_from_cam` (4, 4), mm; `d_mm` along a rail (None on a grid).

    `posed_stops`: at a session's own location, the stop ids its import posed (detected, not excluded), each one
    of the cell's `stop_ids` (`plan_pool.posed_stops` refuses any other); its visible stops are then those of
    them in front of the camera with the board facing it, whatever frame, obliquity or square-size limit they
    fail, also among the `min_stops` the survey needs to form its normal equations (the import measured them;
    `plan_pool.posed_visibility`). None: the limits decide (a pose not yet measured)."""

    world_from_cam: Mat4
    d_mm: float | None = None
    label: str | None = None
    posed_stops: tuple[str, ...] | None = None


@dataclass
class CandidatePrediction:
    """The prediction for one candidate (module docstring); lengths mm, errors in the `ref` frame."""

    position_mm: list[float]
    d_mm: float | None
    label: str | None
    usable: bool
    visible_stops: int
    visible_stop_ids: list[str]
    delta_y_mean_mm: float | None  # None only for a candidate no camera pose could be aimed from
    delta_y_sum_mm: float | None
    reasons: list[str]
    ex_mm: float | None = None
    ey_mm: float | None = None
    ez_mm: float | None = None
    overall_mm: float | None = None
    overall_sd_mm: float | None = None
    overall_p10_mm: float | None = None
    overall_p90_mm: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "position_mm": self.position_mm, "d_mm": self.d_mm, "label": self.label, "usable": self.usable,
            "visible_stops": self.visible_stops, "visible_stop_ids": self.visible_stop_ids,
            "predicted_delta_y_mean_mm": self.delta_y_mean_mm, "predicted_delta_y_sum_mm": self.delta_y_sum_mm,
            "predicted_ex_mm": self.ex_mm, "predicted_ey_mm": self.ey_mm, "predicted_ez_mm": self.ez_mm,
            "predicted_overall_mm": self.overall_mm, "predicted_overall_sd_mm": self.overall_sd_mm,
            "predicted_overall_p10_mm": self.overall_p10_mm, "predicted_overall_p90_mm": self.overall_p90_mm,
            "reasons": self.reasons,
        }
