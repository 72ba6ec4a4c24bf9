"""The worker around the queue: results stored, crashes retried, stale claims recovered, and no
job of a study runs twice at once. The compute is injected (the transport-style seam), so these
tests exercise the machinery; the real estimator runs in test_compute_service.py."""

from __future__ import annotations

import threading
import time
from datetime import timedelta
from typing import Any

from service_helpers import EXPERIMENT, Env, make_settings
from sqlalchemy import select, update

from service import Worker, jobs, store
from service.db import read_session, write_session
from service.models import Job, OnlineStateRow, utcnow


def _ingest(env: Env, t: float) -> int:
    r = env.post("/experiments/AV1/measurements", {"measurements": [{"t": t, "output": "c_S", "value": 20.0 + t}]})
    assert r.status_code == 202
    return int(r.json()["revision"])


def _compute_ok(config: Any, spec: Any, exps: Any, meas: Any, state: bytes | None) -> tuple[dict[str, Any], bytes]:
    n = int(state or b"0") + 1
    return {"status": "ok", "parameters": {}, "objective": float(len(meas)), "seed": 0}, str(n).encode()


def test_worker_runs_job_and_stores_estimate_and_state(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    rev = _ingest(env, 1.0)
    worker = Worker(env.settings, engine=env.app.state.engine, compute=_compute_ok, worker_id="w")
    assert worker.run_once() is True
    assert worker.run_once() is False
    body = env.client.get("/estimate", params={"min_revision": rev}, headers=env.h("read")).json()
    assert body["status"] == "ok" and body["revision"] == rev and body["objective"] == 1.0
    assert body["job"]["status"] == "done" and body["job"]["started_revision"] == rev
    rev2 = _ingest(env, 2.0)
    assert worker.run_once() is True
    with read_session(env.app.state.read_sessions) as s:
        state = s.get(OnlineStateRow, (env.study, 1))
        assert state is not None and state.data == b"2" and state.revision == rev2  # the state is carried over


def test_crashing_compute_is_retried_then_reported_failed(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    rev = _ingest(env, 1.0)
    calls: list[int] = []

    def boom(*args: Any) -> Any:
        calls.append(1)
        raise RuntimeError("solver exploded")

    worker = Worker(env.settings, engine=env.app.state.engine, compute=boom)
    for _ in range(5):
        worker.run_once()
    assert len(calls) == env.settings.job_max_attempts == 3
    body = env.client.get("/estimate", headers=env.h("read")).json()
    assert body["status"] == "failed" and body["revision"] == rev and "solver exploded" in body["error"]
    assert body["job"]["status"] == "failed" and body["job"]["attempts"] == 3


def test_stale_claim_of_a_dead_worker_is_recovered(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    rev = _ingest(env, 1.0)
    with write_session(env.app.state.write_sessions) as s:  # a worker claims, then dies
        assert jobs.claim(s, "dead-worker") is not None
        s.execute(update(Job).values(heartbeat_at=utcnow() - timedelta(seconds=60)))
    worker = Worker(env.settings, engine=env.app.state.engine, compute=_compute_ok)
    assert worker.run_once() is True
    body = env.client.get("/estimate", headers=env.h("read")).json()
    assert body["status"] == "ok" and body["revision"] == rev and body["job"]["attempts"] == 2


def test_two_worker_threads_never_run_a_study_twice_at_once(database_url: str) -> None:
    from service_helpers import make_env

    env = make_env(make_settings(database_url))
    env.post("/experiments", EXPERIMENT)
    lock = threading.Lock()
    active: dict[str, int] = {}
    overlaps: list[str] = []
    runs: list[int] = []

    def slow(config: Any, spec: Any, exps: Any, meas: Any, state: bytes | None) -> tuple[dict[str, Any], bytes]:
        key = "A"
        with lock:
            active[key] = active.get(key, 0) + 1
            if active[key] > 1:
                overlaps.append(key)
        time.sleep(0.15)
        with lock:
            active[key] -= 1
            runs.append(len(meas))
        return {"status": "ok"}, b""

    workers = [Worker(env.settings, engine=env.app.state.engine, compute=slow, worker_id=f"w{i}") for i in range(2)]
    for w in workers:
        w.start()
    try:
        for i in range(12):
            _ingest(env, float(i))
            time.sleep(0.03)
        final = 13
        body = env.client.get("/estimate", params={"min_revision": final, "wait": 5}, headers=env.h("read")).json()
    finally:
        for w in workers:
            w.stop()
    assert body["revision"] == final and body["status"] == "ok"
    assert not overlaps
    assert 1 <= len(runs) < 12  # coalesced
    with read_session(env.app.state.read_sessions) as s:
        statuses = {j.status for j in s.scalars(select(Job))}
        assert statuses <= {"done", "superseded"}
        assert store.queued_jobs(s) == 0
    env.app.state.engine.dispose()


def test_the_workers_compute_child_runs_at_lower_priority() -> None:
    """Re-identification in the worker's child process yields the CPU to the request path
    (``compute_nice``); the predictor's executor (request path) keeps the normal priority."""
    import os

    from service.compute import ComputeExecutor

    here = os.nice(0)
    background, foreground = ComputeExecutor("process", nice=10), ComputeExecutor("process")
    try:
        assert background.submit(os.nice, 0).result(timeout=60) == min(here + 10, 19)
        assert foreground.submit(os.nice, 0).result(timeout=60) == here
    finally:
        background.shutdown()
        foreground.shutdown()
    worker = Worker(make_settings("sqlite:///:memory:", compute_isolation="process"), worker_id="w")
    assert worker.executor.nice == 10
