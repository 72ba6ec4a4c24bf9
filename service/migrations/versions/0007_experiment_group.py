"""Per-group parameters: ``experiments`` gains ``group_label``, the experiment's group (a strain, a
replicate series; ``NULL``: none) that sets its group indicators when the study estimates some
parameters per group (the study setting ``per_group``, ``igbt_core.estimation.groups``).

Revision ID: 0007
Revises: 0006
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("experiments") as batch:
        batch.add_column(sa.Column("group_label", sa.String(length=32), nullable=True))


def downgrade() -> None:
    # recreate="never": a plain ALTER TABLE … DROP COLUMN (SQLite >= 3.35). Batch mode's default
    # copies and drops ``experiments`` on SQLite, and with foreign keys on that drop cascades to
    # every measurement of the study.
    with op.batch_alter_table("experiments", recreate="never") as batch:
        batch.drop_column("group_label")
