"""robot mount (eye_to_hand or eye_in_hand) of a session's robot

Revision ID: f3a1d0e8b7c2
Revises: a7c3e9f2b418
Create Date: 2026-12-23 16:40:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "f3a1d0e8b7c2"
down_revision: str | Sequence[str] | None = "a7c3e9f2b418"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("session", schema=None) as batch_op:
        batch_op.add_column(sa.Column("robot_mount", sa.String(length=16), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("session", schema=None) as batch_op:
        batch_op.drop_column("robot_mount")
