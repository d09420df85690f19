"""A consistent copy of the SQLite database, taken while the server runs (SQLite's online backup API)."""

from __future__ import annotations

import os
import sqlite3
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy.engine import make_url

from vantage.errors import ConfigurationError, InvalidInputError


@dataclass(frozen=True)
class BackupResult:
    source: Path
    dest: Path
    bytes: int
    tables: dict[str, int]  #: row count of every table in the copy


def sqlite_path(database_url: str) -> Path:
    """The database file of a SQLite URL; PostgreSQL (or anything else) raises `ConfigurationError`."""
    url = make_url(database_url)
    if url.get_backend_name() != "sqlite":
        raise ConfigurationError(
            f"the database is {url.get_backend_name()} ({url.render_as_string(hide_password=True)}); back it up "
            "with its own tools, e.g. pg_dump --format=custom --file=vantage.dump <database>")
    if not url.database or url.database == ":memory:":
        raise ConfigurationError("an in-memory SQLite database has nothing to back up")
    return Path(url.database)


def backup_sqlite(database_url: str, dest: Path, overwrite: bool = False) -> BackupResult:
    """Copy the database at `database_url` to the new file `dest`.

    The copy is one read transaction of the source (`Connection.backup` with all pages in one step): in WAL
    mode other connections keep reading and writing meanwhile, and the copy holds exactly the transactions
    committed when it started. It is written beside `dest` and renamed into place once
    `PRAGMA integrity_check` passes, switched to a rollback journal so it is one self-contained file.
    """
    source = sqlite_path(database_url)
    if not source.is_file():
        raise InvalidInputError(f"no database at {source}; nothing to back up")
    dest = dest.resolve()
    if dest == source.resolve():
        raise InvalidInputError(f"{dest} is the database itself; choose another file")
    if dest.exists() and not overwrite:
        raise InvalidInputError(f"{dest} exists; choose a new file (or --force to replace it)")
    if not dest.parent.is_dir():
        raise InvalidInputError(f"folder {dest.parent} does not exist")
    partial = dest.with_name(f".{dest.name}.partial")
    partial.unlink(missing_ok=True)
    src = sqlite3.connect(source, timeout=15)
    try:
        out = sqlite3.connect(partial)
        try:
            src.backup(out, pages=-1)
            out.execute("PRAGMA journal_mode=DELETE")
            check = out.execute("PRAGMA integrity_check").fetchall()
            if check != [("ok",)]:
                raise InvalidInputError(f"the copy failed its integrity check: {check[:3]}")
            names = [r[0] for r in out.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%' ORDER BY name")]
            tables = {n: out.execute(f'SELECT count(*) FROM "{n}"').fetchone()[0] for n in names}
        finally:
            out.close()
        os.replace(partial, dest)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    finally:
        src.close()
    return BackupResult(source=source, dest=dest, bytes=dest.stat().st_size, tables=tables)
