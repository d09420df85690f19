"""camera_location.uncertainty: resampled σ of ΔY and of the detection error, the intrinsics decision

Revision ID: c13a7e5f0d21
Revises: c16b5d2e9a40
Create Date: 2026-12-16 18:30:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = 'c13a7e5f0d21'
down_revision: str | Sequence[str] | None = 'c16b5d2e9a40'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('camera_location', schema=None) as batch_op:
        batch_op.add_column(sa.Column('uncertainty', sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('camera_location', schema=None) as batch_op:
        batch_op.drop_column('uncertainty')
