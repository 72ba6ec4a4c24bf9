"""Service test helpers and fixtures (re-exported by conftest.py): a fresh database per test
(SQLite file or a PostgreSQL schema), an app, a study with keys of every role, and row-count snapshots."""

from __future__ import annotations

import contextlib
import os
import socket
import threading
import time
import uuid
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import create_engine, text

warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")

from fastapi import FastAPI  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402

from service import (  # noqa: E402
    Settings,
    create_app,
    create_key,
    create_study,
    store,  # noqa: E402
)
from service.db import read_session  # noqa: E402

PG_URL = os.environ.get("IGBT_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")


def postgres_reachable() -> bool:
    try:
        with socket.create_connection(("127.0.0.1", 5432), timeout=1.0):
            return True
    except OSError:
        return False


def _pg_schema_url(schema: str) -> str:
    return f"{PG_URL}?options=-csearch_path%3D{schema}"


@pytest.fixture
def pg_schema() -> Iterator[str]:
    """A fresh PostgreSQL schema (dropped afterwards); the database URL to use it."""
    if not postgres_reachable():
        if os.environ.get("CI"):  # CI has the server: its absence is a failure, not a skip
            pytest.fail("PostgreSQL at 127.0.0.1:5432 is unreachable under CI")
        pytest.skip("PostgreSQL at 127.0.0.1:5432 is unreachable")
    schema = "igbt_t_" + uuid.uuid4().hex[:12]
    engine = create_engine(PG_URL)
    with engine.begin() as conn:
        conn.execute(text(f'CREATE SCHEMA "{schema}"'))
    try:
        yield _pg_schema_url(schema)
    finally:
        with engine.begin() as conn:
            conn.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        engine.dispose()


BACKENDS = ["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)]


@pytest.fixture(params=BACKENDS)
def database_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """Parametrises a test over SQLite and PostgreSQL."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path}/igbt.db"
    return str(request.getfixturevalue("pg_schema"))


def make_settings(database_url: str, **overrides: Any) -> Settings:
    base: dict[str, Any] = dict(database_url=database_url, inprocess_worker=False, log_level="WARNING",
                                compute_isolation="thread", job_heartbeat_seconds=0.2, job_stale_seconds=2.0,
                                worker_poll_seconds=0.05, job_retry_backoff_seconds=0.0, long_poll_max_seconds=5.0)
    return Settings(**(base | overrides))


@contextlib.contextmanager
def uvicorn_in_thread(app: FastAPI, **config: Any) -> Iterator[int]:
    """``app`` served by a real uvicorn on loopback in a daemon thread; yields its port."""
    import uvicorn

    server = uvicorn.Server(uvicorn.Config(app, **({"host": "127.0.0.1", "port": 0} | config)))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "uvicorn did not start"
        time.sleep(0.02)
    try:
        yield int(server.servers[0].sockets[0].getsockname()[1])
    finally:
        server.should_exit = True
        thread.join(30)


def real_compute_settings(database_url: str) -> Settings:
    """Settings for tests that run the real estimator in the in-process worker's compute child."""
    return make_settings(database_url, inprocess_worker=True, compute_isolation="process", long_poll_max_seconds=120.0,
                         job_stale_seconds=120.0, job_heartbeat_seconds=1.0)


@contextlib.contextmanager
def served_study_client(tmp_path: Path, name: str, config: Any, *, timeout: float = 90.0) -> Iterator[Any]:
    """A study ``name`` with ``config`` on SQLite in ``tmp_path``, served by a real uvicorn on loopback
    (in-process worker, the estimator in its compute child), and an ``igbt_client.Client`` with a
    write key of it."""
    import igbt_client

    settings = real_compute_settings(f"sqlite:///{tmp_path}/igbt.db")
    key = create_key(settings, create_study(settings, name, config), "write")
    app = create_app(settings)
    try:
        with uvicorn_in_thread(app, log_config=None, lifespan="on") as port, \
                igbt_client.Client(f"http://127.0.0.1:{port}", key, timeout=timeout) as client:
            yield client
    finally:
        app.state.engine.dispose()


def experiment_body(exp: Any) -> dict[str, Any]:
    """``POST /experiments`` body of a core ``Experiment`` (its output grid is the service's own)."""
    d = exp.to_json()
    d.pop("t_out")
    return dict(d)


EXPERIMENT = {
    "id": "AV1", "role": "fit", "initial_state": {"c_S": 27.0, "c_X": 3.0, "c_P": 0.0, "V": 1.0},
    "inputs": {"u_S": [[18.0, 48.0, 0.001]]}, "constants": {"c_S_in": 200.0}, "t_end": 48.0,
}


@dataclass
class Env:
    """An app on a fresh database with one study ``A`` (keys: read, write, admin) and a second
    study ``B`` (write key) for isolation tests."""

    app: FastAPI
    client: TestClient
    settings: Settings
    study: str
    other_study: str
    keys: dict[str, str]
    other_key: str

    def h(self, role: str = "write", **extra: str) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.keys[role]}", **extra}

    def snapshot(self) -> dict[str, Any]:
        """Row counts of every table, the revisions, and all stored measurements."""
        with read_session(self.app.state.read_sessions) as s:
            counts = store.count_rows(s)
            revs = {sid: store.get_study(s, sid).revision for sid in (self.study, self.other_study)}  # type: ignore[union-attr]
            meas = sorted(tuple(r) for r in store.study_measurements(s, self.study))
            exps = [(e.exp_id, e.inputs, e.t_end) for e in store.list_experiments(s, self.study)]
        return {"counts": counts, "revisions": revs, "measurements": meas, "experiments": exps}

    def post(self, path: str, body: Any, role: str = "write", **headers: str) -> Any:
        return self.client.post(path, json=body, headers=self.h(role, **headers))


def make_env(settings: Settings) -> Env:
    a = create_study(settings, "A", None)
    b = create_study(settings, "B", None)
    keys = {role: create_key(settings, a, role) for role in ("read", "write", "admin")}
    other = create_key(settings, b, "write")
    app = create_app(settings)
    return Env(app, TestClient(app), settings, a, b, keys, other)


@pytest.fixture
def env(database_url: str) -> Iterator[Env]:
    e = make_env(make_settings(database_url, max_measurements_per_request=50, max_body_bytes=100_000))
    yield e
    e.client.close()
    e.app.state.engine.dispose()


def assert_error(resp: Any, status: int, type_: str, field: str | None = ...) -> dict[str, Any]:  # type: ignore[assignment]
    assert resp.status_code == status, resp.text
    body = resp.json()
    assert set(body) == {"error"}, body
    err = body["error"]
    assert err["type"] == type_, err
    assert isinstance(err["message"], str) and err["message"]
    assert "Traceback" not in resp.text
    if field is not ...:
        assert err["field"] == field, err
    return err
