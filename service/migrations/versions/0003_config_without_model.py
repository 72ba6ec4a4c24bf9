"""The study config is stored once, without its model: the model lives in ``model_versions``.

Before, ``studies.config`` was ``StudyConfig.to_json()`` with the model the study was created with
embedded — a second copy of model version 1, which workers compared with the current version's
spec by hash to decide whether a supplied M_id still applied. Now ``studies.config`` holds the
settings only (``StudyConfig.to_json(include_model=False)``); a supplied M_id belongs to model
version 1. Upgrade drops the embedded model (creating version 1 from it if a study had none);
downgrade puts version 1's spec back.

Revision ID: 0003
Revises: 0002
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

JSON = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

_studies = sa.table("studies", sa.column("id", sa.String), sa.column("config", JSON))
_versions = sa.table(
    "model_versions",
    sa.column("study_id", sa.String),
    sa.column("version", sa.Integer),
    sa.column("spec", JSON),
    sa.column("content_hash", sa.String),
    sa.column("parent_version", sa.Integer),
    sa.column("note", sa.Text),
    sa.column("created_at", sa.DateTime(timezone=True)),
)


def _initial_spec(conn: sa.Connection, study_id: str) -> Any:
    return conn.execute(
        sa.select(_versions.c.spec).where(_versions.c.study_id == study_id, _versions.c.version == 1)
    ).scalar()


def upgrade() -> None:
    conn = op.get_bind()
    for study_id, config in conn.execute(sa.select(_studies.c.id, _studies.c.config)).all():
        if not isinstance(config, dict) or "model" not in config:
            continue
        settings = dict(config)
        model = settings.pop("model")
        if _initial_spec(conn, study_id) is None:  # every study has one; keep the model if not
            from igbt_core.models import ModelSpec

            conn.execute(sa.insert(_versions).values(
                study_id=study_id, version=1, spec=model, content_hash=ModelSpec.from_json(model).content_hash(),
                parent_version=None, note="initial", created_at=datetime.now(UTC)))
        conn.execute(sa.update(_studies).where(_studies.c.id == study_id).values(config=settings))


def downgrade() -> None:
    conn = op.get_bind()
    for study_id, config in conn.execute(sa.select(_studies.c.id, _studies.c.config)).all():
        if not isinstance(config, dict) or "model" in config:
            continue
        spec = _initial_spec(conn, study_id)
        if spec is not None:
            conn.execute(sa.update(_studies).where(_studies.c.id == study_id).values(config={"model": spec, **config}))
