"""board_spec holds its calibration target type (chessboard, charuco, aprilgrid) and the type's fields

Existing boards are chessboards (the server default); `target` is null for them.

Revision ID: a7c3e9f2b418
Revises: e5b7a2c91d04
Create Date: 2026-12-23 16:40:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = 'a7c3e9f2b418'
down_revision: str | Sequence[str] | None = 'e5b7a2c91d04'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('board_spec', schema=None) as batch_op:
        batch_op.add_column(sa.Column('target_type', sa.String(length=20), server_default='chessboard',
                                      nullable=False))
        batch_op.add_column(sa.Column('target', sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('board_spec', schema=None) as batch_op:
        batch_op.drop_column('target')
        batch_op.drop_column('target_type')
