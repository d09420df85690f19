"""the tracker's declared σ per axis of a reading (session.json tracker.sigma_mm) of a session

Revision ID: c5f2a8d1e630
Revises: c5d2e8a1f406
Create Date: 2026-12-24 02:40:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "c5f2a8d1e630"
down_revision: str | Sequence[str] | None = "c5d2e8a1f406"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("session", schema=None) as batch_op:
        batch_op.add_column(sa.Column("tracker_sigma_mm", sa.Float(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("session", schema=None) as batch_op:
        batch_op.drop_column("tracker_sigma_mm")
