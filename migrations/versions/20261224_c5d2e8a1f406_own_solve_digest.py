"""the digest of the inputs of a location's own solve (calibration.own_solve_digest), so that a re-solve can
reuse a stored own solve whose inputs did not change instead of calibrating again

Revision ID: c5d2e8a1f406
Revises: d4e1a7c0b953
Create Date: 2026-12-24 02:10:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "c5d2e8a1f406"
down_revision: str | Sequence[str] | None = "d4e1a7c0b953"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("calibration", schema=None) as batch_op:
        batch_op.add_column(sa.Column("own_solve_digest", sa.String(length=64), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("calibration", schema=None) as batch_op:
        batch_op.drop_column("own_solve_digest")
