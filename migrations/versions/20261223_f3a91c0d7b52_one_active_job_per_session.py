"""job: at most one queued or running job per session, kept by the database (a unique partial index)

Two requests that start a job on one session in the same instant (an extension and a re-solve) each saw no
active job and both got 202; with this index the second insert fails and is answered 409. Active jobs that
already share a session (from before the index) are failed, all but the newest, so the index can be made.

Revision ID: f3a91c0d7b52
Revises: f3a1d0e8b7c2
Create Date: 2026-12-23 16:55:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = 'f3a91c0d7b52'
down_revision: str | Sequence[str] | None = 'f3a1d0e8b7c2'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

ACTIVE = "status IN ('queued', 'running')"


def upgrade() -> None:
    op.execute(sa.text(
        "UPDATE job SET status = 'failed', error = 'superseded: another job of this session was started at the "
        f"same time' WHERE {ACTIVE} AND session_id IS NOT NULL AND EXISTS (SELECT 1 FROM job AS newer WHERE "
        "newer.session_id = job.session_id AND newer.status IN ('queued', 'running') AND (newer.created_at > "
        "job.created_at OR (newer.created_at = job.created_at AND newer.id > job.id)))"))
    op.create_index("uq_job_active_session", "job", ["session_id"], unique=True,
                    sqlite_where=sa.text(ACTIVE), postgresql_where=sa.text(ACTIVE))


def downgrade() -> None:
    op.drop_index("uq_job_active_session", table_name="job")
