"""Calibrations in and out of the store, in the formats of neighbouring tools (docs/formats.md)."""

from __future__ import annotations

import numpy as np
from sqlalchemy.orm import Session

from vantage.core.formats import detect_format, get_format, read_file_board, read_model, write_model
from vantage.errors import ConflictError, InvalidInputError
from vantage.jobs.active import ensure_no_active_job
from vantage.services import analysis, pipeline
from vantage.services import handeye as handeye_svc
from vantage.services.analysis_options import AnalysisOptions
from vantage.services.manifest import LABEL_RE
from vantage.services.resolve import store_analysis, tracker_points
from vantage.services.sessions import get_session
from vantage.store.models import CameraLocation
from vantage.store.models import Session as SessionRow
from vantage.store.results import stored_model

model_of = stored_model
#: Largest calibration file read (upload or `LOCx/calibration.*` of an import); real ones are kilobytes.
MAX_CALIBRATION_BYTES = 8 << 20


def export_location(db: Session, session_id: int, label: str, fmt: str) -> tuple[str, str, str]:
    """(text, media type, file name) of one location's calibration in format `fmt`."""
    spec = get_format(fmt)
    session = get_session(db, session_id)
    location = next((loc for loc in session.locations if loc.label == label), None)
    if location is None:
        raise InvalidInputError(f"session {session_id} has no location {label!r}")
    board = analysis.board_from_spec(session.board_spec)
    model = model_of(location)
    text = write_model(model, fmt, board=board)
    return text, spec.media_type, f"session{session_id}-{label}-{fmt}{spec.suffixes[0]}"


def session_image_size(session: SessionRow) -> tuple[tuple[int, int] | None, str]:
    """(width, height) px of a session's images and where that comes from: its camera's stated size,
    else the calibration of its first location; (None, "") when neither is known."""
    cam = session.camera
    if cam is not None and cam.width_px and cam.height_px:
        return (cam.width_px, cam.height_px), f"the session's camera {cam.name!r}"
    for loc in session.locations:
        if loc.calibration is not None:
            return (loc.calibration.image_width, loc.calibration.image_height), f"location {loc.label}"
    return None, ""


def add_location_from_calibration(
    db: Session, session_id: int, label: str, d_mm: float, data: bytes, filename: str,
    fmt: str | None = None, length_unit: str | None = None, reference: bool = False,
) -> CameraLocation:
    """A new location from an imported calibration file with per-view extrinsics (ΔY and registration
    are computed from those extrinsics)."""
    session = get_session(db, session_id)
    ensure_no_active_job(db, session_id)
    if not LABEL_RE.fullmatch(label):
        raise InvalidInputError(f"location label {label!r}: use 1-64 letters, digits, '_', '-' or '.'")
    if any(loc.label == label for loc in session.locations):
        raise ConflictError(f"session {session_id} already has a location {label!r}")
    if not (np.isfinite(d_mm) and d_mm >= 0):
        raise InvalidInputError(f"d_mm must be a distance ≥ 0 mm from the reference, got {d_mm}")
    fmt = fmt or detect_format(data, filename)
    model = read_model(data, fmt, length_unit=length_unit, filename=filename)
    board = analysis.board_from_spec(session.board_spec)
    size, source = session_image_size(session)
    try:
        file_board = read_file_board(data, fmt, length_unit=length_unit)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{filename}: {exc}") from None
    analysis.check_imported_calibration(label, filename, model, file_board, board, size, source)
    outcome = analysis.location_from_model(label, board, model, fmt)
    if reference:
        for loc in session.locations:
            loc.is_reference = False
    location = CameraLocation(label=label, d_mm=float(d_mm), is_reference=reference or not session.locations)
    session.locations.append(location)
    tracker = tracker_points(location)
    method = AnalysisOptions.of_stored(session.analysis).registration
    store_analysis(location, pipeline.measure(board, outcome, tracker, method, handeye_svc.robot_of(session)))
    db.flush()
    return location
