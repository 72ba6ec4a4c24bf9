"""Experiment design: a ``designs`` table (one row per ``POST /design``: the request, status,
result body, error, seed, seconds, and the experiment it was applied to).

Revision ID: 0004
Revises: 0003
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

JSON = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "designs",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("study_id", sa.String(length=32), nullable=False),
        sa.Column("model_version", sa.Integer(), nullable=False),
        sa.Column("revision", sa.Integer(), nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("request", JSON, nullable=False),
        sa.Column("body", JSON, nullable=True),
        sa.Column("error", JSON, nullable=True),
        sa.Column("seed", sa.Integer(), nullable=False),
        sa.Column("seconds", sa.Float(), nullable=True),
        sa.Column("applied_to", sa.String(length=64), nullable=True),
        sa.Column("job_pk", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(
            ["study_id"], ["studies.id"], name=op.f("fk_designs_study_id_studies"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("pk", name=op.f("pk_designs")),
    )
    op.create_index("ix_designs_study_status", "designs", ["study_id", "status"])


def downgrade() -> None:
    op.drop_index("ix_designs_study_status", table_name="designs")
    op.drop_table("designs")
    op.execute("DELETE FROM jobs WHERE kind = 'design' AND status IN ('queued', 'running')")
