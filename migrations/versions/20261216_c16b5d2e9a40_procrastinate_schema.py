"""procrastinate's schema (the task queue of VANTAGE_QUEUE=procrastinate), on PostgreSQL only

The SQL is the `schema.sql` of the procrastinate package installed (3.10: tables procrastinate_jobs,
_workers, _events, _periodic_defers, their types, functions and triggers). A later procrastinate version
that changes it comes with a migration of its own applying that version's `sql/migrations/*.sql`.
SQLite has no task queue (jobs run in the server's process), so this step does nothing there.

Revision ID: c16b5d2e9a40
Revises: c16a0e7f3b21
Create Date: 2026-12-16 18:00:01.000000
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from alembic import op

revision: str = "c16b5d2e9a40"
down_revision: str | Sequence[str] | None = "c16a0e7f3b21"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

#: Everything procrastinate creates is named procrastinate_*; dropped by kind, dependants first.
DROP_ALL = r"""
DO $$
DECLARE r record;
BEGIN
    FOR r IN SELECT c.relname FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace
              WHERE n.nspname = current_schema() AND c.relkind = 'r' AND c.relname LIKE 'procrastinate\_%'
    LOOP EXECUTE format('DROP TABLE IF EXISTS %I CASCADE', r.relname); END LOOP;
    FOR r IN SELECT p.oid::regprocedure AS sig FROM pg_proc p JOIN pg_namespace n ON n.oid = p.pronamespace
              WHERE n.nspname = current_schema() AND p.proname LIKE 'procrastinate\_%'
    LOOP EXECUTE format('DROP ROUTINE IF EXISTS %s CASCADE', r.sig); END LOOP;
    FOR r IN SELECT t.typname FROM pg_type t JOIN pg_namespace n ON n.oid = t.typnamespace
              WHERE n.nspname = current_schema() AND t.typtype IN ('e', 'c') AND t.typname LIKE 'procrastinate\_%'
    LOOP EXECUTE format('DROP TYPE IF EXISTS %I CASCADE', r.typname); END LOOP;
END
$$;
"""


def _driver_connection() -> Any:
    """The psycopg connection of Alembic's transaction (SQLAlchemy types a driver's connection as Any): the
    schema is many statements with `%` in them, which psycopg runs as one simple query when no parameters
    are given."""
    return op.get_bind().connection.driver_connection


def upgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    from procrastinate.schema import SchemaManager

    _driver_connection().execute(SchemaManager.get_schema())


def downgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    _driver_connection().execute(DROP_ALL)
