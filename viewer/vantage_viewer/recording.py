"""The thin entry: a stored session → a Rerun recording (bytes, a file, or a spawned native viewer)."""

from __future__ import annotations

from pathlib import Path

import rerun as rr
from sqlalchemy.orm import Session

from vantage_viewer.blueprint import blueprint, selected_location
from vantage_viewer.geometry import place_locations
from vantage_viewer.reader import SessionData, read_session
from vantage_viewer.scene import log_session

APPLICATION_ID = "vantage"


def recording_id(session_id: int) -> str:
    """One recording id per session, so a live import stream and the stored recording merge in the viewer."""
    return f"vantage-session-{session_id}"


def new_stream(session_id: int) -> rr.RecordingStream:
    return rr.RecordingStream(APPLICATION_ID, recording_id=recording_id(session_id))


def build(rec: rr.RecordingStream, session: SessionData, *, selected: str | None = None,
          undistort: bool = True) -> None:
    """Send the blueprint, then log the whole scene of `session` to `rec` (whatever its sink)."""
    placement = place_locations(session.locations)
    rec.send_blueprint(blueprint(session, placement, selected), make_active=True, make_default=True)
    log_session(rec, session, placement, undistort=undistort, selected=selected_location(session, placement, selected))


def recording_bytes(session: SessionData, *, selected: str | None = None, undistort: bool = True) -> bytes:
    """The .rrd (recording and blueprint, with footer) of a session, built in memory."""
    rec = new_stream(session.id)
    memory = rec.memory_recording()
    build(rec, session, selected=selected, undistort=undistort)
    rec.flush()
    return memory.drain_as_bytes()


def session_recording_bytes(db: Session, session_id: int, data_dir: Path, *, selected: str | None = None) -> bytes:
    """The .rrd of stored session `session_id` (NotFoundError if there is none)."""
    return recording_bytes(read_session(db, session_id, data_dir), selected=selected)


def save(session: SessionData, path: Path, *, selected: str | None = None) -> None:
    path.write_bytes(recording_bytes(session, selected=selected))


def spawn(session: SessionData, *, selected: str | None = None) -> None:
    """Start the native viewer (rerun's own binary) and stream the recording to it."""
    rec = new_stream(session.id)
    rec.spawn(connect=True)
    build(rec, session, selected=selected)
    rec.flush()
    rec.disconnect()
