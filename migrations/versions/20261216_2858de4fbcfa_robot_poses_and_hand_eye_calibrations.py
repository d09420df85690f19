"""robot poses and hand-eye calibrations: robot.csv per session, base_from_cam per location

The robot-based detection error is denormalised onto camera_location (handeye_overall_mm) with an index
that also holds the session id, as the tracker-based error is, for the placements filter.

Revision ID: 2858de4fbcfa
Revises: c21f17e2a9b0
Create Date: 2026-12-16 18:06:51.903933
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '2858de4fbcfa'
down_revision: str | Sequence[str] | None = 'c21f17e2a9b0'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('robot_pose',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('session_id', sa.Integer(), nullable=False),
    sa.Column('stop_id', sa.String(length=128), nullable=False),
    sa.Column('x_mm', sa.Float(), nullable=False),
    sa.Column('y_mm', sa.Float(), nullable=False),
    sa.Column('z_mm', sa.Float(), nullable=False),
    sa.Column('rvec', sa.JSON(), nullable=False),
    sa.ForeignKeyConstraint(['session_id'], ['session.id'], name=op.f('fk_robot_pose_session_id_session'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_robot_pose')),
    sa.UniqueConstraint('session_id', 'stop_id', name=op.f('uq_robot_pose_session_id_stop_id'))
    )
    with op.batch_alter_table('robot_pose', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_robot_pose_session_id'), ['session_id'], unique=False)

    op.create_table('hand_eye',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('location_id', sa.Integer(), nullable=False),
    sa.Column('overall_mm', sa.Float(), nullable=True),
    sa.Column('rms_mm', sa.Float(), nullable=True),
    sa.Column('max_mm', sa.Float(), nullable=True),
    sa.Column('loo_overall_mm', sa.Float(), nullable=True),
    sa.Column('result', sa.JSON(), nullable=False),
    sa.ForeignKeyConstraint(['location_id'], ['camera_location.id'], name=op.f('fk_hand_eye_location_id_camera_location'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_hand_eye')),
    sa.UniqueConstraint('location_id', name=op.f('uq_hand_eye_location_id'))
    )
    with op.batch_alter_table('camera_location', schema=None) as batch_op:
        batch_op.add_column(sa.Column('handeye_overall_mm', sa.Float(), nullable=True))
        batch_op.create_index('ix_camera_location_handeye_overall_mm_session_id', ['handeye_overall_mm', 'session_id'], unique=False)

    with op.batch_alter_table('session', schema=None) as batch_op:
        batch_op.add_column(sa.Column('robot_name', sa.String(length=200), nullable=True))
        batch_op.add_column(sa.Column('robot_rotation', sa.String(length=32), nullable=True))



def downgrade() -> None:
    with op.batch_alter_table('session', schema=None) as batch_op:
        batch_op.drop_column('robot_rotation')
        batch_op.drop_column('robot_name')

    with op.batch_alter_table('camera_location', schema=None) as batch_op:
        batch_op.drop_index('ix_camera_location_handeye_overall_mm_session_id')
        batch_op.drop_column('handeye_overall_mm')

    op.drop_table('hand_eye')
    with op.batch_alter_table('robot_pose', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_robot_pose_session_id'))

    op.drop_table('robot_pose')
