"""Migration 0005 (measurement exclusion): stored measurements survive the upgrade, in use; the
dedup holds over rows in use only (a correction may keep the value); downgrade restores 0004."""

from __future__ import annotations

from pathlib import Path

import pytest
from alembic import command
from alembic.config import Config
from sqlalchemy import text
from sqlalchemy.exc import IntegrityError

from service.db import make_engine, run_migrations

_ROW = ("INSERT INTO measurements (experiment_pk, t, output, value, sigma, revision, created_at) "
        "VALUES (1, :t, 'c_X', :v, NULL, 1, CURRENT_TIMESTAMP)")


def test_0005_keeps_measurements_in_use_and_dedups_rows_in_use(database_url: str) -> None:
    engine = make_engine(database_url)
    try:
        run_migrations(engine, "0004")
        with engine.begin() as conn:
            conn.execute(text("INSERT INTO studies (id, name, config, revision, model_version, created_at) "
                              "VALUES ('st_a', 'a', '{}', 1, 1, CURRENT_TIMESTAMP)"))
            conn.execute(text("INSERT INTO experiments (pk, study_id, exp_id, role, initial_state, inputs, constants, "
                              "t0, t_end, t_out, description, created_at, updated_at) VALUES (1, 'st_a', 'AV1', 'fit', "
                              "'{}', '{}', '{}', 0, 48, '[]', '', CURRENT_TIMESTAMP, CURRENT_TIMESTAMP)"))
            conn.execute(text(_ROW), {"t": 1.0, "v": 3.1})
        run_migrations(engine)
        with engine.connect() as conn:
            rows = conn.execute(text("SELECT t, value, excluded_at, superseded_by FROM measurements")).all()
        assert [tuple(r) for r in rows] == [(1.0, 3.1, None, None)]
        with pytest.raises(IntegrityError), engine.begin() as conn:  # a twin of a row in use
            conn.execute(text(_ROW), {"t": 1.0, "v": 3.1})
        with engine.begin() as conn:  # excluded: its twin (a correction keeping the value) may be stored
            conn.execute(text("UPDATE measurements SET excluded_at = CURRENT_TIMESTAMP, exclusion_reason = 'σ'"))
            conn.execute(text(_ROW), {"t": 1.0, "v": 3.1})
            conn.execute(text("UPDATE measurements SET superseded_by = (SELECT max(pk) FROM measurements) "
                              "WHERE excluded_at IS NOT NULL"))
        cfg = Config()
        cfg.set_main_option("script_location", str(Path(__file__).parents[2] / "service" / "migrations"))
        with engine.connect() as conn:
            cfg.attributes["connection"] = conn
            command.downgrade(cfg, "0004")
            conn.commit()
            left = conn.execute(text("SELECT t, value FROM measurements")).all()
        assert [tuple(r) for r in left] == [(1.0, 3.1)]
    finally:
        engine.dispose()
