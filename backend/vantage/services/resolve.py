"""Re-solve a stored location (views excluded or included again) from its stored corners; only the averaging
study reads images (its burst frames, from the store)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sqlalchemy.orm import Session

from vantage.core import resampling
from vantage.core.board import Board
from vantage.core.calibration import CalibrationOptions
from vantage.core.result import LocationResult
from vantage.errors import InvalidInputError
from vantage.services import analysis
from vantage.services import handeye as handeye_svc
from vantage.services import intrinsics as intrinsics_svc
from vantage.services.analysis_options import AnalysisOptions
from vantage.services.jobs import ensure_no_active_job
from vantage.store.files import ImageStore
from vantage.store.models import CalibrationSource, CameraLocation
from vantage.store.models import Session as SessionRow
from vantage.store.results import put_location_result


def tracker_points(location: CameraLocation) -> dict[str, np.ndarray]:
    return {t.stop_id: np.array([t.x_mm, t.y_mm, t.z_mm]) for t in location.session.tracker_readings}


def resolve_location(db: Session, location: CameraLocation, exclude: list[str], data_dir: Path) -> None:
    """Calibrate `location` again without the stops in `exclude`; update ΔY, the registration and (its
    poses depend on the calibration) the averaging study, whose burst frames are read from the store
    under `data_dir`. Refused while a job of the session runs (it would overwrite this result)."""
    ensure_no_active_job(db, location.session_id)
    cal = location.calibration
    if cal is None or cal.source != CalibrationSource.IMAGES:
        raise InvalidInputError(
            f"location {location.label}: views can only be excluded from a calibration made from images"
        )
    known = {v.stop_id for v in location.views}
    unknown = sorted(set(exclude) - known)
    if unknown:
        raise InvalidInputError(f"location {location.label} has no stop(s) {', '.join(unknown)}")
    # a stop whose board was not found is a note of the new verdict (`analysis.solve_location`), not an error
    resolve_session(location.session, data_dir, {location.label: exclude})
    db.flush()


def _stored_solve(board: Board, location: CameraLocation, exclude: list[str], options: CalibrationOptions,
                  resample: int) -> LocationResult:
    """`solve_location` of a stored image-based location from its stored corners."""
    cal = location.calibration
    assert cal is not None
    corners = {v.stop_id: np.asarray(v.corners_px, dtype=np.float64) for v in location.views
               if v.detected and v.corners_px is not None}
    failures = {v.stop_id: v.failure_reason or "not found" for v in location.views if not v.detected}
    return analysis.solve_location(location.label, board, corners, (cal.image_width, cal.image_height),
                                   failures, options, exclude=exclude, resample=resample)


def resolve_session(session: SessionRow, data_dir: Path, exclude: dict[str, list[str]] | None = None,
                    resample: int = resampling.DEFAULT_GROUPS) -> None:
    """Re-solve every image-based location of `session` from its stored corners under the session's
    `analysis.intrinsics` mode, with `exclude` (label → stops) replacing those locations' exclusions.

    Registrations and averaging studies (burst frames read from the store under `data_dir`) are redone
    where the camera model changed: every location in `shared` mode (one model), the re-solved ones
    (those in `exclude`, or all when it is None) otherwise.
    """
    opts = AnalysisOptions.of_stored(session.analysis, resample=resample)
    mode = opts.intrinsics
    board = analysis.board_from_spec(session.board_spec)
    options = opts.options
    located = [loc for loc in session.locations
               if loc.calibration is not None and loc.calibration.source == CalibrationSource.IMAGES]
    overrides = exclude or {}
    outcomes = [_stored_solve(board, loc, overrides.get(loc.label, [v.stop_id for v in loc.views if v.excluded]),
                              options, resample) for loc in located]
    file_shared = None
    if mode == "file":
        stored = next(((loc.uncertainty or {}).get("shared_intrinsics") for loc in located
                       if (loc.uncertainty or {}).get("shared_intrinsics")), None)
        if stored is None:
            raise InvalidInputError(f"session {session.id}: analysis.intrinsics is 'file' but no stored model "
                                    "of the intrinsics file is left to re-solve with")
        file_shared = intrinsics_svc.SharedModel.from_dict(stored)
    outcomes = intrinsics_svc.apply_mode(mode, board, outcomes, options, resample, file_shared)
    tracker = {t.stop_id: np.array([t.x_mm, t.y_mm, t.z_mm]) for t in session.tracker_readings}
    method = opts.registration
    store = ImageStore(data_dir)
    for loc, outcome in zip(located, outcomes, strict=True):
        changed = mode == "shared" or exclude is None or loc.label in overrides
        if not changed:
            # Same corners, same exclusions: only the consistency reference (the joint solve) moved.
            loc.uncertainty = {**(loc.uncertainty or {}), **{k: outcome.uncertainty[k] for k in
                                                               ("consistency", "shared_intrinsics")
                                                               if k in outcome.uncertainty}}
            continue
        registration = analysis.register_location(board, outcome, tracker, method) if tracker else None
        outcome = analysis.with_error_sigma(board, outcome, tracker, registration)
        put_location_result(loc, outcome)
        analysis.apply_registration(loc, registration)
        handeye_svc.apply(loc, handeye_svc.solve(board, outcome.model, handeye_svc.views_of_outcome(outcome),
                                                 handeye_svc.robot_of(session), tracker, outcome.std))
        if loc.burst_frames:
            bursts: dict[str, list[Path]] = {}
            for f in sorted(loc.burst_frames, key=lambda f: (f.stop_id, f.frame_index)):
                bursts.setdefault(f.stop_id, []).append(store.absolute(f.image.path))
            analysis.apply_averaging(loc, analysis.averaging_study(board, outcome.model, bursts, tracker or None,
                                                                   method=method))
            analysis.apply_filters(loc, analysis.filter_study(board, outcome.model, bursts, tracker or None,
                                                              opts.filters, method=method))
