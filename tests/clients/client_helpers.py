"""Client test helpers (fixtures re-exported by conftest.py): the real app in-process, the real
service under uvicorn on loopback, and a fault-injecting TCP proxy on loopback."""

from __future__ import annotations

import contextlib
import itertools
import os
import random
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi import FastAPI

from service import Settings, create_app, create_key, create_study
from service.subprocesses import stop_process

ROOT = Path(__file__).resolve().parents[2]
SMALL_CONFIG: dict[str, Any] = {"model": "fedbatch", "n_sim": 100, "n_ref": 2, "seed": 0}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def case_study_bodies() -> list[dict[str, Any]]:
    from igbt_core.study.dataset import case_study_dataset

    return case_study_dataset().experiment_bodies()


def av1_measurements() -> list[dict[str, Any]]:
    """The case study's noisy AV1 data, one dict per (t, output), in time order."""
    from igbt_core.study.dataset import case_study_dataset

    ms = [m for m in case_study_dataset().measurements if m.experiment_id == "AV1"]
    return [{"t": m.t, "output": m.output, "value": m.value} for m in sorted(ms, key=lambda m: (m.t, m.output))]


def by_time(measurements: list[dict[str, Any]]) -> list[tuple[float, list[dict[str, Any]]]]:
    out: list[tuple[float, list[dict[str, Any]]]] = []
    for t, group in itertools.groupby(measurements, key=lambda m: m["t"]):
        out.append((t, list(group)))
    return out


# ------------------------------------------------------------------------------------ in-process
@dataclass
class Study:
    id: str
    keys: dict[str, str]  # role → secret
    other_key: str  # a write key of another study


def make_study(settings: Settings, config: dict[str, Any] | None = None) -> Study:
    """A study with keys of every role, and a write key of another study (the database is migrated)."""
    settings = settings.model_copy(update={"run_migrations": False})
    sid = create_study(settings, f"s-{uuid.uuid4().hex[:8]}", config or SMALL_CONFIG)
    other = create_study(settings, f"o-{uuid.uuid4().hex[:8]}", config or SMALL_CONFIG)
    keys = {role: create_key(settings, sid, role) for role in ("read", "write", "admin")}
    return Study(sid, keys, create_key(settings, other, "write"))


@dataclass
class InProcess:
    """The real app on a fresh SQLite file, with one study (keys of every role)."""

    app: FastAPI
    settings: Settings
    study: Study

    def transport(self) -> httpx.ASGITransport:
        return httpx.ASGITransport(app=self.app)


@pytest.fixture
def inprocess(tmp_path: Path) -> Iterator[InProcess]:
    settings = Settings(database_url=f"sqlite:///{tmp_path}/igbt.db", inprocess_worker=True, log_level="WARNING",
                        compute_isolation="thread", worker_poll_seconds=0.05, job_heartbeat_seconds=0.5,
                        job_stale_seconds=5.0, job_retry_backoff_seconds=0.0, long_poll_max_seconds=5.0,
                        max_measurements_per_request=50)
    app = create_app(settings)  # migrates
    study = make_study(settings)
    yield InProcess(app, settings, study)
    app.state.engine.dispose()


# --------------------------------------------------------------------------------------- uvicorn
@dataclass
class LiveServer:
    """``python -m service`` on 127.0.0.1 (a subprocess) with its in-process worker."""

    url: str
    port: int
    settings: Settings  # for create_study / create_key on the same database
    proc: subprocess.Popen[bytes]
    log: Path

    def study(self) -> Study:
        return make_study(self.settings)


def _service_env(database_url: str, port: int) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("IGBT_") or k == "IGBT_CACHE_DIR"}
    env.update(IGBT_DATABASE_URL=database_url, IGBT_HOST="127.0.0.1", IGBT_PORT=str(port), IGBT_LOG_LEVEL="WARNING",
               IGBT_INPROCESS_WORKER="true", IGBT_COMPUTE_ISOLATION="thread", IGBT_WORKER_POLL_SECONDS="0.1",
               IGBT_LONG_POLL_MAX_SECONDS="10", PYTHONPATH=str(ROOT))
    return env


@pytest.fixture(scope="session")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    root = tmp_path_factory.mktemp("live")
    database_url = f"sqlite:///{root}/igbt.db"
    settings = Settings(database_url=database_url)
    create_study(settings, "bootstrap", SMALL_CONFIG)  # migrate before the server starts
    port = free_port()
    log = root / "server.log"
    with log.open("ab") as out:
        proc = subprocess.Popen([sys.executable, "-m", "service"], cwd=ROOT, env=_service_env(database_url, port),
                                stdout=out, stderr=subprocess.STDOUT)
    server = LiveServer(f"http://127.0.0.1:{port}", port, settings, proc, log)
    try:
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None, log.read_text()[-3000:]
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"{server.url}/readyz", timeout=1.0).status_code == 200:
                    break
            assert time.monotonic() < deadline, "server did not become ready:\n" + log.read_text()[-3000:]
            time.sleep(0.1)
        yield server
    finally:
        stop_process(proc)


# ------------------------------------------------------------------------------------ TCP proxy
Fault = Callable[[int, str, str], str | None]  # (request number, method, path) → None | drop | throttle | hang


def drop_fraction(fraction: float, seed: int = 0, methods: tuple[str, ...] = ("GET", "POST", "PUT")) -> Fault:
    """Drop a seeded-random ``fraction`` of the requests with the given methods."""
    rng = random.Random(seed)
    lock = threading.Lock()

    def fault(n: int, method: str, path: str) -> str | None:
        with lock:
            hit = rng.random() < fraction
        return "drop" if hit and method in methods else None

    return fault


@dataclass
class FaultyProxy:
    """A loopback HTTP/1.1 proxy in front of ``upstream`` (host, port), one request per connection.

    ``fault(n, method, path)`` decides per request: ``None`` forwards it; ``"drop"`` forwards it, reads
    the whole upstream response (the server has done the work, e.g. stored the data) and closes the
    client's connection without answering; ``"throttle"`` answers 429 with ``Retry-After:
    throttle_after`` without forwarding; ``"hang"`` never answers."""

    upstream: tuple[str, int]
    fault: Fault = lambda n, method, path: None  # noqa: E731
    throttle_after: str = "1"
    log: list[tuple[int, str, str, str | None]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._sock = socket.socket()
        self._sock.bind(("127.0.0.1", 0))
        self._sock.listen(64)
        self.port = int(self._sock.getsockname()[1])
        self.url = f"http://127.0.0.1:{self.port}"
        self._n = itertools.count()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._accept, daemon=True)
        self._thread.start()

    def count(self, action: str) -> int:
        return sum(1 for *_, a in self.log if a == action)

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_RDWR)  # wakes the blocked accept()
        self._sock.close()
        self._thread.join(5)

    def __enter__(self) -> FaultyProxy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    @staticmethod
    def _read_request(conn: socket.socket) -> tuple[bytes, bytes] | None:
        buf = b""
        while b"\r\n\r\n" not in buf:
            chunk = conn.recv(65536)
            if not chunk:
                return None
            buf += chunk
        head, _, body = buf.partition(b"\r\n\r\n")
        length = 0
        for line in head.split(b"\r\n")[1:]:
            name, _, value = line.partition(b":")
            if name.strip().lower() == b"content-length":
                length = int(value.strip())
        while len(body) < length:
            chunk = conn.recv(65536)
            if not chunk:
                return None
            body += chunk
        return head, body

    def _serve(self, conn: socket.socket) -> None:
        with conn:
            request = self._read_request(conn)
            if request is None:
                return
            head, body = request
            method, path, _ = head.split(b"\r\n", 1)[0].decode().split(" ", 2)
            n = next(self._n)
            action = self.fault(n, method, path)
            with self._lock:
                self.log.append((n, method, path, action))
            if action == "throttle":
                conn.sendall(f"HTTP/1.1 429 Too Many Requests\r\nRetry-After: {self.throttle_after}\r\n"
                             "Content-Type: application/json\r\nContent-Length: 2\r\nConnection: close\r\n\r\n{}"
                             .encode())
                return
            if action == "hang":
                self._stop.wait(30)
                return
            lines = [ln for ln in head.split(b"\r\n") if not ln.lower().startswith(b"connection:")]
            upstream_head = b"\r\n".join([*lines, b"Connection: close"]) + b"\r\n\r\n"
            with socket.create_connection(self.upstream, timeout=60) as up:
                up.sendall(upstream_head + body)
                response = b""
                while chunk := up.recv(65536):
                    response += chunk
            if action == "drop":
                return  # the server answered; the client never sees it
            conn.sendall(response)
