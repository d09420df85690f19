"""the stages a job has passed, with the seconds spent in each (job.stages), so a poller misses none

Revision ID: e7b3c9d2a514
Revises: c5f2a8d1e630
Create Date: 2026-12-24 05:00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "e7b3c9d2a514"
down_revision: str | Sequence[str] | None = "c5f2a8d1e630"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("job", schema=None) as batch_op:
        batch_op.add_column(sa.Column("stages", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("job", schema=None) as batch_op:
        batch_op.drop_column("stages")
