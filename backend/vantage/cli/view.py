"""`vantage view SESSION_ID`: a stored session in Rerun (saved as .rrd, or streamed to a spawned native viewer)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from vantage.errors import VantageError


def display_missing() -> str | None:
    """Why the native viewer cannot open a window here, or None when it can (or we cannot tell).

    On Linux and the BSDs a window needs an X11 or Wayland display; without one the spawned viewer neither
    opens nor exits, and the recording stream waits for it."""
    if sys.platform.startswith(("linux", "freebsd", "openbsd", "netbsd")) and not (
            os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "this machine has no display (DISPLAY and WAYLAND_DISPLAY are unset)"
    return None


@click.command("view")
@click.argument("session_id", type=int)
@click.option("--save", "save_path", type=click.Path(dir_okay=False, writable=True, path_type=Path), default=None,
              help="Write the recording (with its layout) to FILE.rrd instead of opening a viewer.")
@click.option("--spawn", is_flag=True, help="Start the native Rerun viewer and stream the recording to it (default).")
@click.option("--location", default=None, help="Location whose camera the layout shows (default: the reference).")
def view(session_id: int, save_path: Path | None, spawn: bool, location: str | None) -> None:
    """Show SESSION_ID's camera frustums, board poses, images and errors in Rerun."""
    if save_path is not None and spawn:
        raise click.UsageError("give either --save FILE.rrd or --spawn, not both")
    if save_path is None and (reason := display_missing()) is not None:
        raise click.ClickException(
            f"{reason}, so the Rerun viewer cannot open: save the recording with `vantage view {session_id} --save "
            f"FILE.rrd` and open it where there is a screen (`rerun FILE.rrd`), or see the session's 3D scene in "
            "the dashboard (`vantage serve`)")
    from vantage.settings import get_settings
    from vantage.store.db import make_engine, make_session_factory
    from vantage_viewer import recording
    from vantage_viewer.reader import read_session

    settings = get_settings()
    engine = make_engine(settings.resolved_database_url)
    try:
        with make_session_factory(engine)() as db:
            session = read_session(db, session_id, settings.data_dir)
        if save_path is not None:
            recording.save(session, save_path, selected=location)
            click.echo(f"wrote {save_path} ({save_path.stat().st_size / 1e6:.2f} MB): open it with `rerun {save_path}`")
        else:
            recording.spawn(session, selected=location)
    except (VantageError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    finally:
        engine.dispose()
