"""Re-solve a stored location (views excluded or included again) from its stored corners; only the averaging
study reads images (its burst frames, from the store)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sqlalchemy.orm import Session

from vantage.core.calibration import CalibrationOptions
from vantage.errors import ConflictError, InvalidInputError
from vantage.services import analysis
from vantage.services import handeye as handeye_svc
from vantage.services.sessions import active_job
from vantage.store.files import ImageStore
from vantage.store.models import CalibrationSource, CameraLocation


def tracker_points(location: CameraLocation) -> dict[str, np.ndarray]:
    return {t.stop_id: np.array([t.x_mm, t.y_mm, t.z_mm]) for t in location.session.tracker_readings}


def resolve_location(db: Session, location: CameraLocation, exclude: list[str], data_dir: Path) -> None:
    """Calibrate `location` again without the stops in `exclude`; update ΔY, the registration and (its
    poses depend on the calibration) the averaging study, whose burst frames are read from the store
    under `data_dir`. Refused while a job of the session runs (it would overwrite this result)."""
    job = active_job(db, location.session_id)
    if job is not None:
        raise ConflictError(f"session {location.session_id} has a {job.status.value} job {job.id}; "
                            "wait for it to finish")
    cal = location.calibration
    if cal is None or cal.source != CalibrationSource.IMAGES:
        raise InvalidInputError(
            f"location {location.label}: views can only be excluded from a calibration made from images"
        )
    known = {v.stop_id for v in location.views}
    unknown = sorted(set(exclude) - known)
    if unknown:
        raise InvalidInputError(f"location {location.label} has no stop(s) {', '.join(unknown)}")
    undetected = sorted(v.stop_id for v in location.views if not v.detected and v.stop_id in exclude)
    if undetected:
        raise InvalidInputError(
            f"location {location.label}: stop(s) {', '.join(undetected)} have no detected board to exclude"
        )
    board = analysis.board_from_spec(location.session.board_spec)
    corners = {v.stop_id: np.asarray(v.corners_px, dtype=np.float64) for v in location.views
               if v.detected and v.corners_px is not None}
    failures = {v.stop_id: v.failure_reason or "not found" for v in location.views if not v.detected}
    options = CalibrationOptions(dist_model=(location.session.analysis or {}).get("dist_model", cal.dist_model))
    outcome = analysis.solve_location(location.label, board, corners, (cal.image_width, cal.image_height),
                                      failures, options, exclude=exclude)
    analysis.apply_outcome(location, outcome)
    tracker = tracker_points(location)
    method = (location.session.analysis or {}).get("registration", "svd")
    analysis.apply_registration(location, analysis.register_location(board, outcome, tracker, method)
                                if tracker else None)
    handeye_svc.apply(location, handeye_svc.solve(board, outcome.model, handeye_svc.views_of_outcome(outcome),
                                                  handeye_svc.robot_of(location.session), tracker, outcome.std))
    if location.burst_frames:
        store = ImageStore(data_dir)
        bursts: dict[str, list[Path]] = {}
        for f in sorted(location.burst_frames, key=lambda f: (f.stop_id, f.frame_index)):
            bursts.setdefault(f.stop_id, []).append(store.absolute(f.image.path))
        analysis.apply_averaging(location, analysis.averaging_study(board, outcome.model, bursts, tracker or None,
                                                                    method=method))
    db.flush()
