"""Issue 14, item 1 (the expression bomb) against ``igbt serve`` over loopback HTTP with auth on, on
SQLite and PostgreSQL: ``POST /model/effects`` with a custom term whose constants sympy would fold
into 2^(2^30) answers 422 naming ``custom.expression`` at once, ``/healthz`` stays responsive while
it is sent, and nothing is stored (the model versions and the revision are unchanged).

Before the fix the probe's request took 13.6 s (31 s on the loaded test machine) and held the GIL,
blocking ``/healthz`` for up to 9 s (18 s)."""

from __future__ import annotations

import statistics
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from e2e_helpers import Server, service_env

from service import Settings, create_key, create_study

BOMBS = [
    "kq*m_X*((((((((2)**16)**16)**16)**16)**16)**16)**16)**4",
    "kq*((((((((m_X*2)**16)**16)**16)**16)**16)**16)**16)",
    "kq*(((((((((m_X + 1/3)**16)**16)**16)**16)**16)**16)**16))",
    "(-8)**(1/3)*kq*m_X",
]


@pytest.fixture
def served(database_url: str, tmp_path: Path) -> Iterator[tuple[str, dict[str, str]]]:
    settings = Settings(database_url=database_url, inprocess_worker=False)
    study = create_study(settings, "bomb", None)
    key = create_key(settings, study, "write")
    server = Server(service_env(database_url, IGBT_INPROCESS_WORKER="false"), tmp_path / "server.log").start()
    try:
        yield server.url, {"Authorization": f"Bearer {key}"}
    finally:
        server.stop()


class _HealthPoller:
    """Polls ``/healthz`` every 10 ms in a thread and records each latency (s)."""

    def __init__(self, url: str) -> None:
        self.url, self.latencies = url, []  # type: tuple[str, list[float]]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        with httpx.Client(timeout=60.0) as c:
            while not self._stop.is_set():
                t0 = time.perf_counter()
                assert c.get(f"{self.url}/healthz").status_code == 200
                self.latencies.append(time.perf_counter() - t0)
                time.sleep(0.01)

    def __enter__(self) -> _HealthPoller:
        self._thread.start()
        time.sleep(0.3)
        return self

    def __exit__(self, *exc: Any) -> None:
        time.sleep(0.3)
        self._stop.set()
        self._thread.join(10)


def test_expression_bomb_is_refused_fast_and_healthz_stays_responsive(served: tuple[str, dict[str, str]]) -> None:
    url, auth = served
    with httpx.Client(base_url=url, timeout=120.0) as c:
        before = (c.get("/model/versions", headers=auth).json(), c.get("/study", headers=auth).json()["revision"])
        for i, text in enumerate(BOMBS):
            name = f"kq{i}"
            body = {"custom": {"target": "m_X", "expression": text.replace("kq", name),
                               "parameters": {name: {"lower": 1e-6, "upper": 1.0}}}}
            with _HealthPoller(url) as health:
                t0 = time.perf_counter()
                r = c.post("/model/effects", json=body, headers=auth)
                elapsed = time.perf_counter() - t0
            assert r.status_code == 422, r.text
            err = r.json()["error"]
            assert err["field"] == "custom.expression", err
            assert "Traceback" not in r.text and "/work" not in r.text
            # generous bounds for a shared 2-core machine; before: 31 s and 18 s
            assert elapsed < 3.0, f"{text}: {elapsed:.2f} s"
            assert max(health.latencies) < 1.0, (text, max(health.latencies))
            assert statistics.median(health.latencies) < 0.2, (text, statistics.median(health.latencies))
        after = (c.get("/model/versions", headers=auth).json(), c.get("/study", headers=auth).json()["revision"])
    assert after == before
