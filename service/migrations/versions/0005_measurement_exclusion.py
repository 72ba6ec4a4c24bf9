"""Measurement exclusion and correction with an audit trail: nothing is deleted.

``measurements`` gains ``excluded_at``, ``excluded_by`` (the key id), ``excluded_by_label`` (its
label then), ``exclusion_reason``, ``excluded_revision`` (the data revision the exclusion created;
an estimate at an earlier revision still uses the row), ``superseded_by`` (the correcting
measurement) and ``supersedes`` (on a correction: the measurement it replaces). The dedup
constraint on ``(experiment_pk, t, output, value)`` becomes a unique index over rows not excluded,
so a correction may keep the value and change σ; ingest still treats an excluded row's
``(t, output, value)`` as a duplicate (a retried post does not bring it back).

Revision ID: 0005
Revises: 0004
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

_ACTIVE = sa.text("excluded_at IS NULL")


def upgrade() -> None:
    with op.batch_alter_table("measurements") as batch:
        batch.add_column(sa.Column("excluded_at", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("excluded_by", sa.String(length=32), nullable=True))
        batch.add_column(sa.Column("excluded_by_label", sa.String(length=200), nullable=True))
        batch.add_column(sa.Column("exclusion_reason", sa.Text(), nullable=True))
        batch.add_column(sa.Column("excluded_revision", sa.Integer(), nullable=True))
        batch.add_column(sa.Column("superseded_by", sa.Integer(), nullable=True))
        batch.add_column(sa.Column("supersedes", sa.Integer(), nullable=True))
        batch.drop_constraint("uq_measurements_dedup", type_="unique")
    op.create_index("uq_measurements_dedup", "measurements", ["experiment_pk", "t", "output", "value"], unique=True,
                    sqlite_where=_ACTIVE, postgresql_where=_ACTIVE)


def downgrade() -> None:
    op.drop_index("uq_measurements_dedup", table_name="measurements")
    # a correction that kept the value would break the old constraint: drop excluded rows' twins first
    op.execute("DELETE FROM measurements WHERE excluded_at IS NOT NULL AND superseded_by IS NOT NULL AND EXISTS ("
               "SELECT 1 FROM measurements m2 WHERE m2.pk = measurements.superseded_by "
               "AND m2.value = measurements.value)")
    with op.batch_alter_table("measurements") as batch:
        batch.create_unique_constraint("uq_measurements_dedup", ["experiment_pk", "t", "output", "value"])
        for name in ("supersedes", "superseded_by", "excluded_revision", "exclusion_reason", "excluded_by_label",
                     "excluded_by", "excluded_at"):
            batch.drop_column(name)
