"""Model improvement: a ``diagnostics`` table (one finished diagnosis per study, model version and
estimate revision) and job kinds (``reidentify``, ``diagnose``) coalesced separately: at most one
queued job per study *and kind*.

Revision ID: 0002
Revises: 0001
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

JSON = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

_QUEUED = "status = 'queued'"


def upgrade() -> None:
    with op.batch_alter_table("jobs", schema=None) as batch_op:
        batch_op.drop_index(
            "uq_jobs_one_queued_per_study", sqlite_where=sa.text(_QUEUED), postgresql_where=sa.text(_QUEUED)
        )
        batch_op.create_index(
            "uq_jobs_one_queued_per_study_kind",
            ["study_id", "kind"],
            unique=True,
            sqlite_where=sa.text(_QUEUED),
            postgresql_where=sa.text(_QUEUED),
        )
    op.create_table(
        "diagnostics",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("study_id", sa.String(length=32), nullable=False),
        sa.Column("model_version", sa.Integer(), nullable=False),
        sa.Column("revision", sa.Integer(), nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("body", JSON, nullable=False),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("job_pk", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["study_id"], ["studies.id"], name=op.f("fk_diagnostics_study_id_studies"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("pk", name=op.f("pk_diagnostics")),
        sa.UniqueConstraint("study_id", "model_version", "revision", name="uq_diagnostics_study_version_revision"),
    )


def downgrade() -> None:
    op.drop_table("diagnostics")
    op.execute("DELETE FROM jobs WHERE kind <> 'reidentify' AND status IN ('queued', 'running')")
    with op.batch_alter_table("jobs", schema=None) as batch_op:
        batch_op.drop_index(
            "uq_jobs_one_queued_per_study_kind", sqlite_where=sa.text(_QUEUED), postgresql_where=sa.text(_QUEUED)
        )
        batch_op.create_index(
            "uq_jobs_one_queued_per_study",
            ["study_id"],
            unique=True,
            sqlite_where=sa.text(_QUEUED),
            postgresql_where=sa.text(_QUEUED),
        )
