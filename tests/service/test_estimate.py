"""GET /estimate: pending before any estimate, long-poll with a cap, the stored body."""

from __future__ import annotations

import time

from service_helpers import EXPERIMENT, Env, assert_error

from service import store
from service.db import write_session


def _put(env: Env, revision: int, status: str = "ok", **body: object) -> None:
    with write_session(env.app.state.write_sessions) as s:
        store.put_estimate(s, env.study, 1, revision, status, {"status": status, **body}, None, None)


def test_pending_before_any_estimate(env: Env) -> None:
    body = env.client.get("/estimate", headers=env.h("read")).json()
    assert body["status"] == "pending" and body["revision"] is None and body["model_version"] == 1


def test_long_poll_waits_and_is_capped(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    t0 = time.monotonic()
    r = env.client.get("/estimate", params={"min_revision": 1, "wait": 3600}, headers=env.h("read"))
    elapsed = time.monotonic() - t0
    assert r.status_code == 200 and r.json()["status"] == "pending"
    assert 4.5 <= elapsed < 8.0  # long_poll_max_seconds = 5 in the test settings
    assert_error(env.client.get("/estimate", params={"wait": -1}, headers=env.h("read")), 422,
                 "validation_error", "wait")
    assert_error(env.client.get("/estimate", params={"min_revision": "x"}, headers=env.h("read")), 422,
                 "validation_error", "min_revision")


def test_stored_estimate_is_served_with_bookkeeping(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    env.post("/experiments/AV1/measurements", {"measurements": [{"t": 1.0, "output": "c_S", "value": 26.0}]})
    _put(env, 2, objective=3.5, nrmse_total=1.2, parameters={"mu_maxX": {"value": 0.1}})
    body = env.client.get("/estimate", params={"min_revision": 2, "wait": 5}, headers=env.h("read")).json()
    assert (body["revision"], body["data_revision"], body["status"], body["stale"]) == (2, 2, "ok", False)
    assert body["objective"] == 3.5 and body["job"]["status"] == "queued"
    env.post("/experiments/AV1/measurements", {"measurements": [{"t": 2.0, "output": "c_S", "value": 25.0}]})
    body = env.client.get("/estimate", headers=env.h("read")).json()
    assert body["revision"] == 2 and body["data_revision"] == 3 and body["stale"] is True
    versions = env.client.get("/model/versions", headers=env.h("read")).json()
    keys = ("revision", "status", "objective", "nrmse_total")
    errors = [{k: e[k] for k in keys} for e in versions["data"][0]["errors"]]
    assert errors == [{"revision": 2, "status": "ok", "objective": 3.5, "nrmse_total": 1.2}]


def test_predict_without_estimate_is_409(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    assert_error(env.post("/experiments/AV1/predict", {"t_end": 60.0}, role="read"), 409, "no_estimate")


def test_model_routes(env: Env) -> None:
    m = env.client.get("/model", headers=env.h("read")).json()
    assert m["version"] == 1 and m["spec"]["name"] == "fedbatch" and len(m["content_hash"]) == 16
    assert [p["name"] for p in m["spec"]["parameters"]][:2] == ["Y_SX", "mu_maxX"]
