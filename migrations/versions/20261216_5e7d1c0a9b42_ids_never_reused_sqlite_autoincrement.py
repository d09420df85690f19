"""ids never reused: SQLite AUTOINCREMENT on session and camera_location

Without AUTOINCREMENT SQLite hands out max(id) + 1, so deleting the newest session and importing again
gave the new session the old one's id (old links and a failed import's session_url then show another
session). With it, SQLite keeps the largest id ever used (sqlite_sequence). Session and location ids are
the ones the API and the pages expose. PostgreSQL sequences never hand an id out twice: nothing to do.

SQLite cannot add AUTOINCREMENT to a table, so the two tables are rebuilt (batch mode: create, copy,
drop, rename); migrations/env.py turns foreign-key enforcement off around the rebuild (dropping the old
`session` would otherwise cascade-delete every location) and checks the keys before committing.

Revision ID: 5e7d1c0a9b42
Revises: 8b40b9cf5631
Create Date: 2026-12-16 18:10:00
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = '5e7d1c0a9b42'
down_revision: str | Sequence[str] | None = '8b40b9cf5631'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

TABLES = ('session', 'camera_location')


def _rebuild(autoincrement: bool) -> None:
    if op.get_bind().dialect.name != 'sqlite':
        return
    for table in TABLES:
        with op.batch_alter_table(table, recreate='always',
                                  table_kwargs={'sqlite_autoincrement': autoincrement}):
            pass


def upgrade() -> None:
    _rebuild(True)


def downgrade() -> None:
    _rebuild(False)
