"""e2e helpers and fixtures (re-exported by conftest.py): the API under uvicorn and workers,
started as real subprocesses on loopback."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from sqlalchemy import create_engine, text

from service.subprocesses import stop_process

ROOT = Path(__file__).resolve().parents[2]
PG_URL = os.environ.get("IGBT_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Proc:
    """A service process (``python -m service`` or ``python -m service.worker``)."""

    def __init__(self, module: str, env: dict[str, str], log: Path) -> None:
        self.module, self.env, self.log = module, env, log
        self.p: subprocess.Popen[bytes] | None = None

    def start(self) -> Proc:
        out = self.log.open("ab")
        self.p = subprocess.Popen([sys.executable, "-m", self.module], cwd=ROOT, env=self.env, stdout=out,
                                  stderr=subprocess.STDOUT)
        return self

    def kill9(self) -> None:
        assert self.p is not None
        self.p.send_signal(signal.SIGKILL)
        self.p.wait(10)

    def stop(self) -> None:
        if self.p is not None:
            stop_process(self.p)


class Server(Proc):
    def __init__(self, env: dict[str, str], log: Path) -> None:
        super().__init__("service", env, log)
        self.url = f"http://127.0.0.1:{env['IGBT_PORT']}"

    def start(self) -> Server:
        super().start()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            assert self.p is not None and self.p.poll() is None, self.log.read_text()[-3000:]
            try:
                if httpx.get(f"{self.url}/readyz", timeout=1.0).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        raise AssertionError("server did not become ready:\n" + self.log.read_text()[-3000:])


def service_env(database_url: str, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("IGBT_") or k in ("IGBT_CACHE_DIR",)}
    env.update(IGBT_DATABASE_URL=database_url, IGBT_HOST="127.0.0.1", IGBT_PORT=str(free_port()),
               IGBT_LOG_LEVEL="WARNING", PYTHONPATH=str(ROOT), **extra)
    return env


def _pg_reachable() -> bool:
    try:
        with socket.create_connection(("127.0.0.1", 5432), timeout=1.0):
            return True
    except OSError:
        return False


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def database_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path}/igbt.db"
        return
    if not _pg_reachable():
        if os.environ.get("CI"):  # CI has the server: its absence is a failure, not a skip
            pytest.fail("PostgreSQL at 127.0.0.1:5432 is unreachable under CI")
        pytest.skip("PostgreSQL at 127.0.0.1:5432 is unreachable")
    schema = "igbt_e2e_" + uuid.uuid4().hex[:10]
    engine = create_engine(PG_URL)
    with engine.begin() as conn:
        conn.execute(text(f'CREATE SCHEMA "{schema}"'))
    try:
        yield f"{PG_URL}?options=-csearch_path%3D{schema}"
    finally:
        with engine.begin() as conn:
            conn.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        engine.dispose()
