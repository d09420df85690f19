"""the robot's declared repeatability (session.json robot.repeatability) of a session

Revision ID: b81e4c2d9a07
Revises: f3a91c0d7b52
Create Date: 2026-12-23 23:00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "b81e4c2d9a07"
down_revision: str | Sequence[str] | None = "f3a91c0d7b52"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("session", schema=None) as batch_op:
        batch_op.add_column(sa.Column("robot_repeatability", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("session", schema=None) as batch_op:
        batch_op.drop_column("robot_repeatability")
