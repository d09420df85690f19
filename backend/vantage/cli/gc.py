"""`vantage db gc`: delete stored images (rows and files) and cached copies that nothing uses any more."""

from __future__ import annotations

import json

import click

from vantage.settings import get_settings


def _mib(n: int) -> str:
    return f"{n / 2**20:.1f} MiB"


@click.command("gc")
@click.option("--dry-run", is_flag=True, help="Report what would be removed; remove nothing.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@click.option("--force", is_flag=True,
              help="Delete the store's files even when the database names no image at all (by default that "
                   "is taken for a wrong VANTAGE_DATABASE_URL and nothing is deleted).")
def gc_cmd(dry_run: bool, as_json: bool, force: bool) -> None:
    """Delete image rows no view or burst frame names (left by deleted sessions and replaced bursts), the
    files under VANTAGE_DATA_DIR/images no row names, and the cached undistorted copies of those images.

    Refused (exit status 1) while an import or extension is queued or running, in this or another process.
    """
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import OperationalError, ProgrammingError

    from vantage.errors import VantageError
    from vantage.services.cleanup import collect_garbage
    from vantage.store.db import make_engine, make_session_factory

    settings = get_settings()
    engine = make_engine(settings.resolved_database_url)
    try:
        report = collect_garbage(make_session_factory(engine), settings.data_dir, dry_run=dry_run, force=force)
    except VantageError as exc:
        raise click.ClickException(f"garbage collection refused: {exc}") from None
    except (OperationalError, ProgrammingError) as exc:
        url = make_url(settings.resolved_database_url).render_as_string(hide_password=True)
        hint = "another process holds it; try again" if "locked" in str(exc.orig) else \
            "run `vantage db upgrade` first"
        raise click.ClickException(f"database {url} is not usable ({exc.orig}); {hint}") from None
    finally:
        engine.dispose()
    if as_json:
        click.echo(json.dumps(report.as_dict()))
        return
    verb = "would remove" if dry_run else "removed"
    click.echo(f"{verb}: {report.rows} image row(s), {report.files} image file(s) ({_mib(report.bytes)}), "
               f"{report.cache_files} cache file(s) ({_mib(report.cache_bytes)}), "
               f"{report.board_rows} board and {report.camera_rows} camera row(s)")
