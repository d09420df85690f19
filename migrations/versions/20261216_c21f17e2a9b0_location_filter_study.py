"""location filter study

Revision ID: c21f17e2a9b0
Revises: c13a7e5f0d21
Create Date: 2026-12-16 19:05:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "c21f17e2a9b0"
down_revision: str | Sequence[str] | None = "c13a7e5f0d21"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("camera_location", schema=None) as batch_op:
        batch_op.add_column(sa.Column("filter_study", sa.JSON(), nullable=True))
        batch_op.add_column(sa.Column("best_filter", sa.String(length=80), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("camera_location", schema=None) as batch_op:
        batch_op.drop_column("best_filter")
        batch_op.drop_column("filter_study")
