"""ΔY spelled delta_y_* in the store: view.dy_mm → view.delta_y_mm, and the σ(ΔY) keys of camera_location.uncertainty

The code, the API and the report spell ΔY `delta_y_*` in every layer now. The per-view Δy column (paper eq. 1,
camera y, mm) is renamed, and the resampled σ of ΔY stored in each location's `uncertainty` document
(`dY_mean_sigma_mm`, `dY_sum_sigma_mm`, `dY_intrinsics_sigma_mm`, `dY_views_sigma_mm`, mm) get the new key
names, in batches by id; every other key and value of the document is kept as it was. Downgrade renames both
back. No other stored JSON document holds a ΔY key (filter_study, hand_eye.result, job.params/plan have none).

Revision ID: d4e1a7c0b953
Revises: b81e4c2d9a07
Create Date: 2026-12-23 23:00:00
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import sqlalchemy as sa
from alembic import op

revision: str = 'd4e1a7c0b953'
down_revision: str | Sequence[str] | None = "b81e4c2d9a07"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

#: camera_location.uncertainty keys, old → new (σ of ΔY, mm).
UNCERTAINTY_KEYS = {
    "dY_mean_sigma_mm": "delta_y_mean_sigma_mm",
    "dY_sum_sigma_mm": "delta_y_sum_sigma_mm",
    "dY_intrinsics_sigma_mm": "delta_y_intrinsics_sigma_mm",
    "dY_views_sigma_mm": "delta_y_views_sigma_mm",
}
BATCH = 500


def renamed_keys(doc: dict[str, Any], names: Mapping[str, str]) -> dict[str, Any]:
    """`doc` with its top-level keys renamed by `names` (old → new), in the same order; other keys unchanged.

    A key whose new name is already present is dropped in favour of the present one (a document written by a
    version that knew both cannot lose the newer value)."""
    return {names.get(k, k): v for k, v in doc.items() if not (k in names and names[k] in doc)}


def _rename_uncertainty(names: Mapping[str, str]) -> None:
    """Rewrite camera_location.uncertainty where it holds a key of `names`, BATCH rows at a time by id."""
    bind = op.get_bind()
    loc = sa.table('camera_location', sa.column('id', sa.Integer), sa.column('uncertainty', sa.JSON))
    last = -1
    while True:
        rows = bind.execute(sa.select(loc.c.id, loc.c.uncertainty).where(loc.c.id > last)
                            .order_by(loc.c.id).limit(BATCH)).all()
        if not rows:
            break
        changed = [{"row_id": rid, "doc": renamed_keys(doc, names)} for rid, doc in rows
                   if isinstance(doc, dict) and any(k in doc for k in names)]
        if changed:
            bind.execute(loc.update().where(loc.c.id == sa.bindparam("row_id"))
                         .values(uncertainty=sa.bindparam("doc", type_=sa.JSON)), changed)
        last = rows[-1][0]


def upgrade() -> None:
    with op.batch_alter_table('view') as batch_op:
        batch_op.alter_column('dy_mm', new_column_name='delta_y_mm', existing_type=sa.Float(), existing_nullable=True)
    _rename_uncertainty(UNCERTAINTY_KEYS)


def downgrade() -> None:
    _rename_uncertainty({new: old for old, new in UNCERTAINTY_KEYS.items()})
    with op.batch_alter_table('view') as batch_op:
        batch_op.alter_column('delta_y_mm', new_column_name='dy_mm', existing_type=sa.Float(), existing_nullable=True)
