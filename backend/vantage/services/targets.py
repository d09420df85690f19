"""The calibration target of a stored session, as the printable SVG the user prints (`vantage.core.targets.svg`)."""

from __future__ import annotations

from sqlalchemy.orm import Session

from vantage.core.targets.svg import target_svg
from vantage.services import analysis
from vantage.services.sessions import get_session


def session_board_svg(db: Session, session_id: int) -> str:
    """The SVG (true size, mm) of the board session `session_id` declares, titled with the session's name.
    Raises NotFoundError for a missing session."""
    session = get_session(db, session_id)
    return target_svg(analysis.board_from_spec(session.board_spec), title=f"Vantage session {session.name}")
