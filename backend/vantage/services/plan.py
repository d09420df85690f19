"""Plans: from a cell file's contents, or from a stored session (`vantage.core.plan_session`)."""

from __future__ import annotations

from typing import Any, cast

import numpy as np
from sqlalchemy.orm import Session

from vantage.core.board import Board
from vantage.core.camera_model import CameraModel, DistortionModel
from vantage.core.plan_cell import cell_from_dict, plan_cell
from vantage.core.plan_session import MeasuredLocation, plan_measured
from vantage.core.rotation import matrix_from_rvec, matrix_from_zyx
from vantage.errors import InvalidInputError
from vantage.services.sessions import get_session
from vantage.store.models import CameraLocation

#: σ per axis of a tracker reading assumed when planning from a session, mm (the simulator's default;
#: a laser tracker's is ≈ 0.015–0.03 mm at these ranges).
SESSION_TRACKER_NOISE_MM = 0.02


def plan_from_cell(data: Any, seed: int = 4) -> dict[str, Any]:
    """The plan of a CELL.json document (already parsed JSON); `InvalidInputError` names a bad field."""
    return plan_cell(cell_from_dict(data), seed)


def _pose(rvec: list[float], tvec_mm: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = matrix_from_rvec(rvec), tvec_mm
    return T


def _measured(loc: CameraLocation) -> MeasuredLocation:
    used = [v for v in loc.views if v.detected and not v.excluded and v.rvec is not None]
    reg = next((r for r in loc.registrations if r.n_frames == 1), None)
    tracker_from_cam = None
    if reg is not None:
        tracker_from_cam = np.eye(4)
        tracker_from_cam[:3, :3] = matrix_from_zyx(reg.alpha_rad, reg.beta_rad, reg.gamma_rad)
        tracker_from_cam[:3, 3] = [reg.x_mm, reg.y_mm, reg.z_mm]
    residuals = [np.asarray(v.residuals_px, dtype=np.float64) for v in used if v.residuals_px]
    return MeasuredLocation(
        label=loc.label, d_mm=loc.d_mm, is_reference=loc.is_reference,
        cam_from_board={v.stop_id: _pose(v.rvec, v.tvec_mm) for v in used
                        if v.rvec is not None and v.tvec_mm is not None},
        tracker_from_cam=tracker_from_cam, overall_error_mm=loc.overall_error_mm, dY_mean_mm=loc.delta_y_mean_mm,
        residual_sq_px2=float(sum(np.sum(r**2) for r in residuals)), n_corners=sum(len(r) for r in residuals))


def plan_session(db: Session, session_id: int, *, averaging_n: int = 1) -> dict[str, Any]:
    """The plan of stored session `session_id`: its reference calibration, board, stops and residual σ."""
    session = get_session(db, session_id)
    located = [loc for loc in session.locations if loc.calibration is not None and loc.views]
    if not located:
        raise InvalidInputError(f"session {session_id} has no calibrated location to plan from")
    reference = next((loc for loc in located if loc.is_reference), located[0])
    cal = reference.calibration
    assert cal is not None
    model = CameraModel(fx=cal.fx, fy=cal.fy, cx=cal.cx, cy=cal.cy, dist=np.asarray(cal.dist, dtype=np.float64),
                        dist_model=cast(DistortionModel, cal.dist_model),  # stored by the import, which checked it
                        image_size=(cal.image_width, cal.image_height),
                        skew=cal.skew)
    b = session.board_spec
    board = Board(cols=b.cols, rows=b.rows, square_mm=b.square_mm, pairing=b.pairing.value,
                  use_outline=b.use_outline, outline_width_mm=b.outline_width_mm,
                  outline_height_mm=b.outline_height_mm)
    measured = [_measured(loc) for loc in located]
    if not any(m.cam_from_board for m in measured):
        raise InvalidInputError(f"session {session_id} has no board poses to plan from")
    out = plan_measured(model, board, measured, dist_model=cal.dist_model, tracker_noise_mm=SESSION_TRACKER_NOISE_MM,
                        averaging_n=averaging_n, source=f"session {session_id} ('{session.name}')")
    out["session_id"] = session_id
    out["assumptions"]["tracker_noise_source"] = "assumed (a session does not measure it)"
    return out
