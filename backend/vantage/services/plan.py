"""Plans: from a cell file's contents, or from a stored session (`vantage.core.plan_session`)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from vantage.core import targets
from vantage.core.corner_noise import view_rms_px
from vantage.core.plan_cell import cell_from_dict, plan_cell
from vantage.core.plan_session import MeasuredLocation, plan_measured
from vantage.core.planner import IntrinsicsMode, PlanBudget
from vantage.errors import InvalidInputError
from vantage.services.analysis import board_from_spec
from vantage.services.analysis_options import AnalysisOptions
from vantage.services.sessions import get_session
from vantage.settings import Settings
from vantage.store.models import CameraLocation
from vantage.store.results import camera_model, location_result, registration_of

#: σ per axis of a tracker reading assumed when planning from a session, mm (the simulator's default;
#: a laser tracker's is ≈ 0.015–0.03 mm at these ranges).
SESSION_TRACKER_NOISE_MM = 0.02


#: The planner's intrinsics mode of a session's `analysis.intrinsics`: an intrinsics file is a known model.
_PLANNER_MODE: dict[str, IntrinsicsMode] = {"shared": "shared", "per_location": "per_location", "file": "known"}


def budget_of(settings: Settings, *, timed: bool = False, cancelled: Callable[[], bool] | None = None
              ) -> PlanBudget:
    """The plan bounds of VANTAGE_PLAN_*; `timed`: with a deadline VANTAGE_PLAN_TIMEOUT_S from now."""
    return PlanBudget(max_candidates=settings.plan_max_candidates, max_work=settings.plan_max_work,
                      max_memory_mb=settings.plan_max_memory_mb,
                      timeout_s=settings.plan_timeout_s if timed else None,
                      deadline=time.monotonic() + settings.plan_timeout_s if timed else None, cancelled=cancelled)


def plan_from_cell(data: Any, seed: int = 4, budget: PlanBudget | None = None) -> dict[str, Any]:
    """The plan of a CELL.json document (already parsed JSON); `InvalidInputError` names a bad field,
    `PlanTooLargeError` a passed bound."""
    return plan_cell(cell_from_dict(data), seed, budget)


def _measured(loc: CameraLocation) -> MeasuredLocation:
    """The planner's view of a stored location, from its result (`vantage.store.results`)."""
    result = location_result(loc)
    used = result.used_views()
    reg = next((r for r in loc.registrations if r.n_frames == 1), None)
    residuals = [v.residuals_px for v in used if v.residuals_px is not None and v.residuals_px.size]
    return MeasuredLocation(
        label=loc.label, d_mm=loc.d_mm, is_reference=loc.is_reference,
        cam_from_board={v.stop: v.cam_from_board for v in used},
        tracker_from_cam=None if reg is None else registration_of(reg).tracker_from_cam,
        overall_error_mm=loc.overall_error_mm, delta_y_mean_mm=loc.delta_y_mean_mm,
        residual_sq_px2=float(sum(np.nansum(r**2) for r in residuals)),
        n_corners=sum(int(np.isfinite(r).all(axis=1).sum()) for r in residuals),  # partial views: NaN unseen
        view_sigma_px={v.stop: view_rms_px(v.residuals_px) for v in used
                       if v.residuals_px is not None and np.isfinite(v.residuals_px).all(axis=1).sum() > 3})


def plan_session(db: Session, session_id: int, *, averaging_n: int = 1, budget: PlanBudget | None = None,
                 noise_shape: bool = True) -> dict[str, Any]:
    """The plan of stored session `session_id`: its reference calibration, board, stops and residual σ
    (`noise_shape`: shaped per view by the session's residuals, `plan_measured`)."""
    session = get_session(db, session_id)
    located = [loc for loc in session.locations if loc.calibration is not None and loc.views]
    if not located:
        raise InvalidInputError(f"session {session_id} has no calibrated location to plan from")
    reference = next((loc for loc in located if loc.is_reference), located[0])
    cal = reference.calibration
    assert cal is not None
    model = camera_model(cal)
    board = board_from_spec(session.board_spec)  # the stored target's own type and object points
    measured = [_measured(loc) for loc in located]
    if not any(m.cam_from_board for m in measured):
        raise InvalidInputError(f"session {session_id} has no board poses to plan from")
    stored_mode = AnalysisOptions.of_stored(session.analysis).intrinsics
    mode = _PLANNER_MODE[stored_mode]
    out = plan_measured(model, board, measured, dist_model=cal.dist_model, tracker_noise_mm=SESSION_TRACKER_NOISE_MM,
                        averaging_n=averaging_n, source=f"session {session_id} ('{session.name}')", budget=budget,
                        intrinsics=mode, noise_shape=noise_shape)
    out["assumptions"]["intrinsics_source"] = f"the session's own analysis.intrinsics ({stored_mode!r})"
    out["assumptions"]["target"] = targets.describe(board)
    out["session_id"] = session_id
    out["assumptions"]["tracker_noise_source"] = "assumed (a session does not measure it)"
    return out
