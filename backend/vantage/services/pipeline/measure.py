"""Stage `measure`: a calibrated location against the references — its registration to the tracker
(tracker_from_cam on the board centres, mm), the jackknife σ of its detection error (mm), and its hand-eye
calibration against the robot's flange poses (base_from_cam, mm)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from vantage.core.board import Board
from vantage.core.location_analysis import HandEyeResult, LocationAnalysis
from vantage.core.registration import Method, Registration
from vantage.core.result import LocationResult
from vantage.services.analysis import register_location, with_error_sigma
from vantage.services.handeye import solve, views_of_outcome


def register(board: Board, result: LocationResult, tracker: Mapping[str, np.ndarray],
             method: Method) -> Registration | None:
    """tracker_from_cam of `result` from its board centres and `tracker` (stop → point in the tracker frame,
    mm), fitted by `method`; None with fewer than 3 shared stops (or no tracker)."""
    return register_location(board, result, dict(tracker), method) if tracker else None


def hand_eye(board: Board, result: LocationResult, robot: Mapping[str, np.ndarray],
             tracker: Mapping[str, np.ndarray], views: Sequence[Any] | None = None,
             intrinsics_std: Mapping[str, Any] | None = None) -> HandEyeResult | None:
    """The hand-eye result of `result` against `robot` (stop → base_from_flange 4×4, mm); None without robot
    poses. `views` default to the result's own (stop, rvec, tvec mm, corners px); `intrinsics_std` to its σ."""
    if not robot:
        return None
    own = views_of_outcome(result) if views is None else list(views)
    return solve(board, result.model, own, robot, dict(tracker),  # as given: a FlangePoses carries mount, units
                 result.std if intrinsics_std is None else intrinsics_std)


def measure(board: Board, result: LocationResult, tracker: Mapping[str, np.ndarray], method: Method,
            robot: Mapping[str, np.ndarray]) -> LocationAnalysis:
    """`result` registered to `tracker` (stop → tracker frame, mm) by `method`, with the detection error's
    jackknife σ added to its uncertainty, and solved for hand-eye against `robot` (stop → base_from_flange,
    mm): the one sequence an import, an extension, an added calibration and a re-solve all run."""
    registration = register(board, result, tracker, method)
    result = with_error_sigma(board, result, dict(tracker), registration)
    return LocationAnalysis(result, registration, hand_eye(board, result, robot, tracker))
