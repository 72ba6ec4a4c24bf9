"""Key revocation records who revoked: ``api_keys`` gains ``revoked_by`` (the revoking admin key's
id, ``cli`` for ``igbt admin revoke-key``, ``no-auth`` in the loopback dev mode); ``revoked_at``
(when) was there already. A revoked key is never deleted.

Revision ID: 0006
Revises: 0005
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("api_keys") as batch:
        batch.add_column(sa.Column("revoked_by", sa.String(length=32), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("api_keys") as batch:
        batch.drop_column("revoked_by")
