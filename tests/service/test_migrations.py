"""Alembic: the migrated schema equals the ORM metadata; upgrading twice is a no-op."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect

from service.db import make_engine, run_migrations
from service.models import Base


def test_migrations_match_models_and_are_idempotent(database_url: str) -> None:
    engine = make_engine(database_url)
    try:
        run_migrations(engine)
        run_migrations(engine)
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
            assert diff == []
            assert MigrationContext.configure(conn).get_current_revision() == "0002"
        tables = set(inspect(engine).get_table_names())
        assert {"studies", "api_keys", "experiments", "experiment_inputs", "measurements", "idempotency_records",
                "model_versions", "estimates", "jobs", "online_state", "diagnostics"} <= tables
        if engine.dialect.name == "sqlite":
            with engine.connect() as conn:
                assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
                assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30000
    finally:
        engine.dispose()


def test_a_read_session_sees_one_snapshot(database_url: str) -> None:
    """A reader's statements agree with each other even when a writer commits between them
    (PostgreSQL's default READ COMMITTED would not: the diagnostics long-poll once saw neither
    the estimate nor the finished job that wrote it)."""
    from sqlalchemy import text

    from service.db import make_sessionmaker, read_session, write_session

    engine = make_engine(database_url)
    try:
        with engine.begin() as conn:
            conn.exec_driver_sql("CREATE TABLE snapshot_probe (v INTEGER)")
        read, write = make_sessionmaker(engine)
        with read_session(read) as r:
            assert r.execute(text("SELECT count(*) FROM snapshot_probe")).scalar() == 0
            with write_session(write) as w:
                w.execute(text("INSERT INTO snapshot_probe VALUES (1)"))
            assert r.execute(text("SELECT count(*) FROM snapshot_probe")).scalar() == 0
        with read_session(read) as r:  # a new read sees the commit
            assert r.execute(text("SELECT count(*) FROM snapshot_probe")).scalar() == 1
    finally:
        engine.dispose()
