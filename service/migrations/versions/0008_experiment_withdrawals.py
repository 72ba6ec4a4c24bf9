"""Sample withdrawals: ``experiments`` gains ``withdrawals``, the experiment's sample withdrawals
``[[t, volume], …]`` (sorted by time; ``NULL`` in rows from before: none), which the simulator
applies as jumps of the model's volume state and extensive states (docs/models.md).

Revision ID: 0008
Revises: 0007
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import JSONB

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("experiments") as batch:
        batch.add_column(sa.Column("withdrawals", sa.JSON().with_variant(JSONB(), "postgresql"), nullable=True))


def downgrade() -> None:
    # recreate="never": a plain ALTER TABLE … DROP COLUMN (SQLite >= 3.35). Batch mode's default
    # copies and drops ``experiments`` on SQLite, and with foreign keys on that drop cascades to
    # every measurement of the study.
    with op.batch_alter_table("experiments", recreate="never") as batch:
        batch.drop_column("withdrawals")
