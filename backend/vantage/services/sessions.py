"""Session use cases: list, get, rename, delete, and the rows an import creates up front."""

from __future__ import annotations

from typing import Any, cast

from sqlalchemy import CursorResult, delete, exists, select
from sqlalchemy.orm import Session, selectinload

from vantage.core import targets
from vantage.errors import NotFoundError
from vantage.jobs.active import ensure_no_active_job
from vantage.jobs.queue import JobQueue
from vantage.services.manifest import Manifest
from vantage.store.models import (
    BoardSpec,
    Camera,
    CameraLocation,
    EdgePairing,
    SessionStatus,
)
from vantage.store.models import Session as SessionRow


def list_sessions(db: Session, include_importing: bool = False) -> list[SessionRow]:
    q = select(SessionRow).options(selectinload(SessionRow.locations), selectinload(SessionRow.camera),
                                   selectinload(SessionRow.board_spec))
    if not include_importing:
        q = q.where(SessionRow.status == SessionStatus.READY)
    return list(db.scalars(q.order_by(SessionRow.created_at.desc(), SessionRow.id.desc())).all())


def get_session(db: Session, session_id: int, *, allow_importing: bool = False) -> SessionRow:
    session = db.get(SessionRow, session_id)
    if session is None or (session.status != SessionStatus.READY and not allow_importing):
        raise NotFoundError(f"session {session_id} does not exist")
    return session


def get_location(db: Session, session_id: int, label: str) -> CameraLocation:
    session = get_session(db, session_id)
    for loc in session.locations:
        if loc.label == label:
            return loc
    labels = ", ".join(loc.label for loc in session.locations)
    raise NotFoundError(f"session {session_id} has no location {label!r} (it has {labels})")


def delete_session(db: Session, session_id: int, queue: JobQueue | None = None) -> None:
    """Delete a ready session and everything under it; refused while one of its jobs runs (a job that
    waits on `queue` with no worker on it yet is taken off it instead)."""
    session = get_session(db, session_id, allow_importing=True)
    dispose = None if queue is None else (lambda job: queue.cancel_queued(db, job))
    ensure_no_active_job(db, session_id, dispose=dispose)
    delete_session_rows(db, session)


def delete_session_rows(db: Session, session: SessionRow) -> None:
    """Delete `session` with everything under it, and its board and camera rows (each import makes its own)
    when no other session names them."""
    board_id, camera_id = session.board_spec_id, session.camera_id
    db.delete(session)
    db.flush()
    delete_unused_specs(db, board_ids=[board_id], camera_ids=[camera_id])


def delete_unused_specs(db: Session, board_ids: list[int] | None = None,
                        camera_ids: list[int] | None = None) -> tuple[int, int]:
    """Delete the board_spec and camera rows no session names (among the given ids; None: all of them).
    Returns how many of each were deleted."""
    counts = []
    for model, column, ids in ((BoardSpec, SessionRow.board_spec_id, board_ids),
                               (Camera, SessionRow.camera_id, camera_ids)):
        unused = ~exists().where(column == model.id)
        if ids is not None:
            unused = unused & model.id.in_(ids)
        deleted = cast(CursorResult[Any], db.execute(delete(model).where(unused)))  # a DML statement's result
        counts.append(deleted.rowcount)
    return counts[0], counts[1]


def update_session(db: Session, session_id: int, *, name: str | None = None, notes: str | None = None) -> SessionRow:
    """Rename a ready session and/or replace its notes (None leaves a field as it is); the name is stripped."""
    session = get_session(db, session_id)
    if name is not None:
        session.name = name.strip()
    if notes is not None:
        session.notes = notes
    db.flush()
    return session


def _target_columns(b: Any) -> dict[str, Any]:
    """board_spec's target_type and target of session.json's board (`vantage.core.targets`)."""
    if b.type == "chessboard":
        return {}
    target = targets.target_from_fields(b.model_dump())
    fields = targets.target_fields(target)
    kind = fields.pop("type")
    return {"target_type": kind, "target": fields}


def create_session_rows(db: Session, manifest: Manifest, *, status: SessionStatus, is_demo: bool = False) -> SessionRow:
    """The session, its board and camera rows from a validated manifest (locations come with analysis)."""
    b = manifest.board
    board = BoardSpec(
        name=f"{'' if b.type == 'chessboard' else b.type + ' '}{b.cols}x{b.rows} @ {b.square_mm:g} mm",
        cols=b.cols, rows=b.rows, square_mm=b.square_mm,
        pairing=EdgePairing(b.pairing), use_outline=b.use_outline,
        outline_width_mm=b.outline_width_mm, outline_height_mm=b.outline_height_mm,
        **_target_columns(b),
    )
    c = manifest.camera
    camera = Camera(name=c.name, width_px=c.width_px, height_px=c.height_px, pixel_size_um=c.pixel_size_um,
                    lens_mm=c.lens_mm, serial=c.serial)
    session = SessionRow(name=manifest.name, notes=manifest.notes, board_spec=board, camera=camera,
                         status=status, is_demo=is_demo, analysis=manifest.analysis.model_dump(),
                         tracker_sigma_mm=manifest.tracker.sigma_mm if manifest.tracker is not None else None)
    db.add(session)
    db.flush()
    return session
