"""`vantage db backup FILE`: a consistent copy of the SQLite database, also while the server runs."""

from __future__ import annotations

import json
from pathlib import Path

import click

from vantage.settings import get_settings


@click.command("backup")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--force", is_flag=True, help="Replace FILE if it exists.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def backup_cmd(file: Path, force: bool, as_json: bool) -> None:
    """Copy the SQLite database to FILE (SQLite's online backup: consistent while Vantage serves).

    Stored images live as files under VANTAGE_DATA_DIR/images, written once and never changed; copy that
    folder with cp or rsync. For PostgreSQL use pg_dump.
    """
    from vantage.errors import VantageError
    from vantage.store.backup import backup_sqlite

    try:
        result = backup_sqlite(get_settings().resolved_database_url, file, overwrite=force)
    except VantageError as exc:
        raise click.ClickException(str(exc)) from None
    if as_json:
        click.echo(json.dumps({"source": str(result.source), "dest": str(result.dest), "bytes": result.bytes,
                               "integrity": "ok", "tables": result.tables}))
        return
    sessions = result.tables.get("session", 0)
    click.echo(f"backed up {result.source} to {result.dest}: {result.bytes / 2**20:.1f} MiB, "
               f"{sessions} session(s), integrity ok")
