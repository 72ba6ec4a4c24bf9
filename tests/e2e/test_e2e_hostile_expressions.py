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
    "sqrt(-1)*kq*m_X",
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


CONFIG = {"model": "fedbatch", "n_sim": 40, "n_best": 5, "n_ref": 1, "max_nfev": 20, "seed": 3}


def _estimate(c: httpx.Client, revision: int) -> dict[str, Any]:
    est: dict[str, Any] = c.get("/estimate", params={"min_revision": revision, "wait": 60}).json()
    deadline = time.monotonic() + 600
    while (est.get("revision") != revision or est.get("status") == "pending") and time.monotonic() < deadline:
        est = c.get("/estimate", params={"min_revision": revision, "wait": 60}).json()
    assert est.get("revision") == revision, est
    return est


def test_documented_functions_are_fitted_and_a_model_that_cannot_be_fitted_is_failed_not_ok(tmp_path: Path) -> None:
    """Issue 14, item 3 over HTTP: a ``tanh`` term answers 201 and its re-identification is ``ok``
    (before: every job failed, "unsupported term"); ``kq*exp(1000*m_S)`` answers 201 but its estimate
    is ``failed`` with no objective and no NRMSE, in ``/estimate`` and in ``/model/versions`` (before:
    ``ok`` with ``objective: null`` and ``nrmse_total: 0.0``)."""
    from igbt_core.study.casestudy import experiments, load_data

    database_url = f"sqlite:///{tmp_path}/igbt.db"
    settings = Settings(database_url=database_url)
    study = create_study(settings, "functions", CONFIG)
    auth = {"Authorization": f"Bearer {create_key(settings, study, 'write')}"}
    env = service_env(database_url, IGBT_COMPUTE_ISOLATION="thread", IGBT_WORKER_POLL_SECONDS="0.1",
                      IGBT_LONG_POLL_MAX_SECONDS="60")
    server = Server(env, tmp_path / "server.log").start()
    try:
        with httpx.Client(base_url=server.url, headers=auth, timeout=120.0) as c:
            data = load_data()
            for exp in experiments():
                if exp.role == "fit":
                    body = exp.to_json()
                    body.pop("t_out")
                    assert c.post("/experiments", json=body).status_code == 201
                    ms = [{"t": float(data[exp.id]["t"][i]), "output": o, "value": float(data[exp.id][o][i])}
                          for i in range(4) for o in ("c_S", "c_X", "c_P")]
                    r = c.post(f"/experiments/{exp.id}/measurements", json={"measurements": ms})
                    assert r.status_code == 202, r.text
            tanh = {"custom": {"target": "m_X", "expression": "-k_t*tanh(m_X)",
                               "parameters": {"k_t": {"lower": 1e-6, "upper": 0.1, "nominal": 1e-6}}}}
            r = c.post("/model/effects", json=tanh)
            assert r.status_code == 201, r.text
            est = _estimate(c, r.json()["data_revision"])
            assert est["status"] == "ok", est.get("error")
            assert est["objective"] is not None and est["m_id"]["parameters"][-1] == "k_t"

            # exp(1000*m_S), not the probe's exp(1000*m_X): that one is "algebraically dependent" on the
            # tanh(m_X) added above (exp(2*m_X)) for the rank test; tests/core/test_fit_failure_status.py has it
            bad = {"custom": {"target": "m_X", "expression": "kq*exp(1000*m_S)",
                              "parameters": {"kq": {"lower": 1e-6, "upper": 1.0}}}}
            r = c.post("/model/effects", json=bad)
            assert r.status_code == 201, r.text
            version, revision = r.json()["version"], r.json()["data_revision"]
            est = _estimate(c, revision)
            assert est["status"] == "failed", est
            assert est.get("objective") is None and est.get("nrmse_total") is None
            assert "finite objective" in str(est.get("error")), est.get("error")
            row = next(v for v in c.get("/model/versions").json()["data"] if v["version"] == version)
            assert row["errors"], row
            for e in row["errors"]:
                assert e["status"] == "failed" and e["nrmse_total"] is None and e["objective"] is None, e
    finally:
        server.stop()
