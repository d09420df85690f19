"""view.corners_px and view.residuals_px: N×2 float64 bytes instead of JSON text

Reading a session parsed every corner and residual of every view from JSON text; the binary form is read
with one frombuffer (`vantage.store.arrays`). Existing rows are converted in place, both ways, in batches
by id; NaN and ±inf are kept (JSON's NaN/Infinity tokens ↔ the same float64 bits).

Revision ID: e5b7a2c91d04
Revises: a7e20c4d1f35
Create Date: 2026-12-16 20:50:00
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import sqlalchemy as sa
from alembic import op

revision: str = 'e5b7a2c91d04'
down_revision: str | Sequence[str] | None = 'a7e20c4d1f35'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

COLUMNS = ("corners_px", "residuals_px")
BATCH = 500
F8 = np.dtype("<f8")


def _to_blob(points: list[Any] | None) -> bytes | None:
    """N×2 numbers as the JSON column read them (NaN/Infinity tokens included) → float64 bytes."""
    if points is None:
        return None
    a = np.asarray(points, dtype=F8)
    return b"" if a.size == 0 else np.ascontiguousarray(a.reshape(-1, 2)).tobytes()


def _to_list(blob: bytes | None) -> list[Any] | None:
    """float64 bytes → [[x, y], …] for the JSON column (which writes NaN/Infinity tokens, as before)."""
    return None if blob is None else np.frombuffer(blob, dtype=F8).reshape(-1, 2).tolist()


def _convert(source: sa.types.TypeEngine[Any], target: sa.types.TypeEngine[Any],
             convert: Callable[[Any], Any]) -> None:
    """Add `<column>_new` of `target`, fill it from `<column>` (read as `source`) with `convert`, swap them."""
    with op.batch_alter_table('view') as batch_op:
        for c in COLUMNS:
            batch_op.add_column(sa.Column(f"{c}_new", target, nullable=True))
    bind = op.get_bind()
    view = sa.table('view', sa.column('id', sa.Integer), *(sa.column(c, source) for c in COLUMNS),
                    *(sa.column(f"{c}_new", target) for c in COLUMNS))
    last = -1
    while True:
        rows = bind.execute(sa.select(view.c.id, *(view.c[c] for c in COLUMNS))
                            .where(view.c.id > last).order_by(view.c.id).limit(BATCH)).all()
        if not rows:
            break
        bind.execute(view.update().where(view.c.id == sa.bindparam("row_id")).values(
            {f"{c}_new": sa.bindparam(f"v_{c}") for c in COLUMNS}),
            [{"row_id": r[0], **{f"v_{c}": convert(v) for c, v in zip(COLUMNS, r[1:], strict=True)}} for r in rows])
        last = rows[-1][0]
    with op.batch_alter_table('view') as batch_op:
        for c in COLUMNS:
            batch_op.drop_column(c)
    with op.batch_alter_table('view') as batch_op:
        for c in COLUMNS:
            batch_op.alter_column(f"{c}_new", new_column_name=c, existing_type=target, existing_nullable=True)


def upgrade() -> None:
    _convert(sa.JSON(), sa.LargeBinary(), _to_blob)


def downgrade() -> None:
    _convert(sa.LargeBinary(), sa.JSON(), _to_list)
