"""Alembic: the migrated schema equals the ORM metadata; upgrading twice is a no-op."""

from __future__ import annotations

import json
from pathlib import Path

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
            assert MigrationContext.configure(conn).get_current_revision() == "0008"
        tables = set(inspect(engine).get_table_names())
        assert {"studies", "api_keys", "experiments", "experiment_inputs", "measurements", "idempotency_records",
                "model_versions", "estimates", "jobs", "online_state", "diagnostics", "designs"} <= tables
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


def test_0003_moves_the_model_out_of_the_stored_config_and_back(database_url: str) -> None:
    """Migration 0003: ``studies.config`` keeps the settings only (the model is model version 1);
    a study without version 1 gets it from the config; downgrading puts the model back."""
    from alembic import command
    from alembic.config import Config
    from sqlalchemy import text

    from igbt_core.estimation.config import StudyConfig
    from igbt_core.models import fedbatch
    from service.compute import study_config

    engine = make_engine(database_url)
    try:
        run_migrations(engine, "0002")
        config = StudyConfig(model=fedbatch(), noise=StudyConfig.default().noise, n_sim=60, m_id="table3", seed=3)
        old = config.to_json()  # the model embedded, as stored before
        spec = fedbatch().with_bounds({"K_SX": (0.01, 5.0)}).to_json()  # version 1 of study a
        insert_study = text("INSERT INTO studies (id, name, config, revision, model_version, created_at) "
                            "VALUES (:id, :id, :config, 0, 1, CURRENT_TIMESTAMP)")
        with engine.begin() as conn:
            for sid in ("st_a", "st_b"):
                conn.execute(insert_study, {"id": sid, "config": json.dumps(old)})
            conn.execute(text("INSERT INTO model_versions (study_id, version, spec, content_hash, note, created_at) "
                              "VALUES ('st_a', 1, :spec, 'h', 'initial', CURRENT_TIMESTAMP)"),
                         {"spec": json.dumps(spec)})
        run_migrations(engine)
        with engine.connect() as conn:
            rows = dict(conn.execute(text("SELECT id, config FROM studies ORDER BY id")).all())
            specs = dict(conn.execute(text("SELECT study_id, spec FROM model_versions WHERE version = 1")).all())
        stored = {sid: c if isinstance(c, dict) else json.loads(c) for sid, c in rows.items()}
        specs = {sid: s if isinstance(s, dict) else json.loads(s) for sid, s in specs.items()}
        assert stored["st_a"] == stored["st_b"] == config.to_json(include_model=False)
        assert specs["st_a"] == spec and specs["st_b"] == old["model"]  # b's version 1 made from its config
        assert study_config(stored["st_b"], config.model, model_version=1) == config
        assert study_config(stored["st_b"], config.model, model_version=2).m_id == "computed"
        cfg = Config()
        cfg.set_main_option("script_location", str(Path(__file__).parents[2] / "service" / "migrations"))
        with engine.connect() as conn:
            cfg.attributes["connection"] = conn
            command.downgrade(cfg, "0002")
            conn.commit()
            back = dict(conn.execute(text("SELECT id, config FROM studies ORDER BY id")).all())
        back = {sid: c if isinstance(c, dict) else json.loads(c) for sid, c in back.items()}
        assert back["st_a"] == {"model": spec, **stored["st_a"]} and back["st_b"] == old
    finally:
        engine.dispose()
