"""`vantage sessions`: the stored sessions, newest first, so an id can be found from the shell."""

from __future__ import annotations

import json
from typing import Any

import click

from vantage.errors import VantageError


def session_rows(include_importing: bool = True) -> list[dict[str, Any]]:
    """One dict per stored session (newest first): id, name, created (ISO 8601, UTC), camera, board, number of
    locations, status, the headline answer (the report's sentence, or why there is none) and the recommended
    position with its interval as the home page's column gives it (`position`, d in cm; None without one)."""
    from vantage.cli.sessions import _open_db as open_db
    from vantage.services.report import prediction_dict, recommendation_dict
    from vantage.services.sessions import list_sessions
    from vantage.store.models import SessionStatus

    _, engine, factory = open_db()
    try:
        with factory() as db:
            rows = []
            for s in list_sessions(db, include_importing=include_importing):
                b = s.board_spec
                answer: str | None = None
                position: str | None = None
                if s.status == SessionStatus.READY:
                    p = prediction_dict(s)
                    answer = p.get("sentence") or p.get("message")
                    position = _position(recommendation_dict(s))
                rows.append({
                    "id": s.id, "name": s.name, "created_at": s.created_at.isoformat(),
                    "camera": s.camera.name, "board": f"{b.cols}x{b.rows}@{b.square_mm:g}",
                    "locations": len(s.locations), "status": s.status.value, "is_demo": s.is_demo,
                    "answer": answer, "position": position,
                })
            return rows
    finally:
        engine.dispose()


def _position(rec: dict[str, Any] | None) -> str | None:
    """The recommended position (d from the reference, mm in `rec`) as the home page's column writes it, in cm."""
    if not rec or rec.get("d_mm") is None:
        return None
    iv = rec.get("interval_mm")
    span = f"{iv[0] / 10:.1f} … {iv[1] / 10:.1f} cm" if iv else "unbounded"
    return (f"{rec['d_mm'] / 10:.1f} cm from {rec['from_location']}, {round(100 * rec['confidence'])} % interval "
            f"{span} (nearest {rec['nearest_location']})")


def _table(rows: list[dict[str, Any]]) -> str:
    head = ("id", "name", "created (UTC)", "camera", "board", "loc", "status", "answer", "recommended position")
    body = [(str(r["id"]), r["name"] + (" (demo)" if r["is_demo"] else ""), r["created_at"][:16].replace("T", " "),
             r["camera"], r["board"], str(r["locations"]), r["status"], r["answer"] or "—", r["position"] or "—")
            for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    right = {0, 5}  # numbers

    def line(cells: tuple[str, ...]) -> str:
        parts = [c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths, strict=True))]
        return "  ".join(parts).rstrip()

    return "\n".join([line(head), *(line(b) for b in body)])


@click.command("sessions")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON list (the same fields as the table).")
def sessions_cmd(as_json: bool) -> None:
    """List stored sessions, newest first: id, name, created, camera, board (inner corners @ square mm),
    number of locations, status and the headline answer. `vantage report ID` shows one."""
    try:
        rows = session_rows()
    except VantageError as exc:
        raise click.ClickException(str(exc)) from None
    if as_json:
        click.echo(json.dumps(rows, indent=2))
    elif not rows:
        click.echo("no sessions stored yet: `vantage import DIR|ZIP` adds one (`vantage simulate OUT --zip` makes one)")
    else:
        click.echo(_table(rows))
