"""`vantage view SESSION_ID`: a stored session in Rerun (saved as .rrd, or streamed to a spawned native viewer)."""

from __future__ import annotations

from pathlib import Path

import click

from vantage.errors import VantageError
from vantage.settings import get_settings
from vantage.store.db import make_engine, make_session_factory


@click.command("view")
@click.argument("session_id", type=int)
@click.option("--save", "save_path", type=click.Path(dir_okay=False, writable=True, path_type=Path), default=None,
              help="Write the recording (with its layout) to FILE.rrd instead of opening a viewer.")
@click.option("--spawn", is_flag=True, help="Start the native Rerun viewer and stream the recording to it (default).")
@click.option("--location", default=None, help="Location whose camera the layout shows (default: the reference).")
def view(session_id: int, save_path: Path | None, spawn: bool, location: str | None) -> None:
    """Show SESSION_ID's camera frustums, board poses, images and errors in Rerun."""
    from vantage_viewer import recording
    from vantage_viewer.reader import read_session

    if save_path is not None and spawn:
        raise click.UsageError("give either --save FILE.rrd or --spawn, not both")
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
