"""camera_location holds a copy of its session's board (cols, rows, square_mm) for the placements count

A board filter's exact total was a count over sessions → board_spec → each session's locations (one index
seek per session of that board); with the board on the location row it is one range scan of one index.
The store writes the copy with every location (vantage.store.models `_copy_board`); existing rows are
filled here from their session's board_spec.

Revision ID: c5b0a4d3e7f1
Revises: 2858de4fbcfa
Create Date: 2026-12-16 21:10:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = 'c5b0a4d3e7f1'
down_revision: str | Sequence[str] | None = '2858de4fbcfa'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_INDEX = 'ix_camera_location_board_cols_board_rows_overall_error_mm'
_KEEP = {'sqlite_autoincrement': True}


def upgrade() -> None:
    with op.batch_alter_table('camera_location', schema=None) as batch_op:
        batch_op.add_column(sa.Column('board_cols', sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column('board_rows', sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column('board_square_mm', sa.Float(), nullable=True))
    for column, source in (('board_cols', 'cols'), ('board_rows', 'rows'), ('board_square_mm', 'square_mm')):
        op.execute(f'UPDATE camera_location SET {column} = (SELECT board_spec.{source} FROM "session" JOIN '
                   'board_spec ON board_spec.id = "session".board_spec_id '
                   'WHERE "session".id = camera_location.session_id)')
    # SQLite rebuilds the table for NOT NULL: keep its AUTOINCREMENT (ids never reused).
    with op.batch_alter_table('camera_location', schema=None, table_kwargs=_KEEP) as batch_op:
        batch_op.alter_column('board_cols', existing_type=sa.Integer(), nullable=False)
        batch_op.alter_column('board_rows', existing_type=sa.Integer(), nullable=False)
        batch_op.alter_column('board_square_mm', existing_type=sa.Float(), nullable=False)
        batch_op.create_index(_INDEX, ['board_cols', 'board_rows', 'overall_error_mm', 'board_square_mm'],
                              unique=False)


def downgrade() -> None:
    with op.batch_alter_table('camera_location', schema=None, table_kwargs=_KEEP) as batch_op:
        batch_op.drop_index(_INDEX)
        batch_op.drop_column('board_square_mm')
        batch_op.drop_column('board_rows')
        batch_op.drop_column('board_cols')
