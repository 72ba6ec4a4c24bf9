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
from service.compute import ReidentifyInput
from service.db import read_session, write_session
from service.models import Job, OnlineStateRow, utcnow


def _ingest(env: Env, t: float) -> int:
    r = env.post("/experiments/AV1/measurements", {"measurements": [{"t": t, "output": "c_S", "value": 20.0 + t}]})
    assert r.status_code == 202
    return int(r.json()["revision"])


def _compute_ok(job: ReidentifyInput) -> tuple[dict[str, Any], bytes]:
    n = int(job.state or b"0") + 1
    return {"status": "ok", "parameters": {}, "objective": float(len(job.measurements)), "seed": 0}, str(n).encode()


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

    def slow(job: ReidentifyInput) -> tuple[dict[str, Any], bytes]:
        key = "A"
        with lock:
            active[key] = active.get(key, 0) + 1
            if active[key] > 1:
                overlaps.append(key)
        time.sleep(0.15)
        with lock:
            active[key] -= 1
            runs.append(len(job.measurements))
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

    from service.executor import ComputeExecutor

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


def test_a_worker_screens_on_the_dask_cluster_of_its_settings(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """``Settings.dask_scheduler`` → the compute context's client → ``reidentify(distributed=…)``:
    a new experiment's screening runs as chunks on the cluster (no environment variable read)."""
    from distributed import get_task_stream
    from fastapi.testclient import TestClient

    from igbt_core.study.casestudy import experiments, load_data
    from service import create_app, create_key, create_study

    settings = make_settings(f"sqlite:///{tmp_path}/d.db", dask_scheduler="local")
    study = create_study(settings, "D", {"n_sim": 40, "n_best": 5, "n_ref": 1, "max_nfev": 20, "seed": 1})
    h = {"Authorization": f"Bearer {create_key(settings, study, 'write')}"}
    app = create_app(settings)
    data = load_data()
    worker = Worker(settings, engine=app.state.engine, worker_id="w")
    try:
        with TestClient(app) as client:
            def post(name: str) -> int:
                body = next(e for e in experiments() if e.id == name).to_json()
                body.pop("t_out")
                assert client.post("/experiments", json=body, headers=h).status_code == 201
                ms = [{"t": float(t), "output": o, "value": float(data[name][o][i])}
                      for i, t in enumerate(data[name]["t"][:4]) for o in ("c_S", "c_X", "c_P")]
                r = client.post(f"/experiments/{name}/measurements", json={"measurements": ms}, headers=h)
                return int(r.json()["revision"])

            post("AV1")
            assert worker.run_once()
            dask = worker.executor.submit_with_context(lambda context: context.distributed).result(timeout=60)
            assert dask is not None
            with get_task_stream(dask) as stream:
                rev = post("AV2")
                assert worker.run_once()
            body = client.get("/estimate", headers=h).json()
            assert body["revision"] == rev and body["status"] == "ok", body.get("error")
            assert any("_simulate_chunk" in str(t["key"]) or "igbt-task" in str(t["key"]) for t in stream.data)
    finally:
        worker.stop()
        app.state.engine.dispose()


def test_the_dask_scheduler_setting_is_an_address_or_local_or_unset() -> None:
    import pytest
    from pydantic import ValidationError

    assert make_settings("sqlite:///:memory:", dask_scheduler="").dask_scheduler is None  # compose's empty default
    assert make_settings("sqlite:///:memory:", dask_scheduler="tcp://10.0.0.5:8786").dask_scheduler == "tcp://10.0.0.5:8786"
    with pytest.raises(ValidationError, match="dask_scheduler"):
        make_settings("sqlite:///:memory:", dask_scheduler="10.0.0.5:8786")


def test_a_job_input_holds_core_objects_and_crosses_a_process_boundary(env: Env) -> None:
    """ORM rows become core ``Experiment``/``Measurement`` objects once, in the typed input."""
    import pickle

    from igbt_core.estimation.problem import Measurement
    from igbt_core.simulate import Experiment
    from service.worker import JobPlan, job_input

    env.post("/experiments", EXPERIMENT)
    rev = _ingest(env, 1.0)
    with read_session(env.app.state.read_sessions) as s:
        job = job_input(s, JobPlan(env.study, rev, 1))
        spec = store.get_model_version(s, env.study, 1).spec  # type: ignore[union-attr]
    assert isinstance(job, ReidentifyInput) and job.state is None
    assert [type(e) for e in job.experiments] == [Experiment] and job.experiments[0].id == "AV1"
    assert job.measurements == (Measurement("AV1", 1.0, "c_S", 21.0, None),)
    assert job.config.model.to_json() == spec
    back = pickle.loads(pickle.dumps(job))
    assert back.config == job.config and back.experiments == job.experiments and back.measurements == job.measurements


def test_the_study_config_is_stored_without_its_model_and_shown_with_it(env: Env) -> None:
    from igbt_core.estimation.config import StudyConfig

    with read_session(env.app.state.read_sessions) as s:
        stored = store.get_study(s, env.study).config  # type: ignore[union-attr]
        spec = store.get_model_version(s, env.study, 1).spec  # type: ignore[union-attr]
    assert "model" not in stored
    shown = env.client.get("/study", headers=env.h("read")).json()["config"]
    assert shown == StudyConfig.default().to_json() and shown["model"] == spec
