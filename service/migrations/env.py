"""Alembic environment: run with a connection passed in ``config.attributes["connection"]``
(see :func:`service.db.run_migrations`), or with ``sqlalchemy.url`` / ``IGBT_DATABASE_URL``."""

from __future__ import annotations

import os

from alembic import context
from sqlalchemy import create_engine

from service.models import Base

target_metadata = Base.metadata


def _run(connection) -> None:  # type: ignore[no-untyped-def]
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        render_as_batch=connection.dialect.name == "sqlite",
        compare_type=True,
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = context.config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    url = context.config.get_main_option("sqlalchemy.url") or os.environ.get("IGBT_DATABASE_URL", "sqlite:///./igbt.db")
    engine = create_engine(url)
    with engine.begin() as conn:
        _run(conn)


run_migrations_online()
