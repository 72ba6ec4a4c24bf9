"""Model improvement over HTTP (in-process, SQLite and PostgreSQL): ``POST /model/effects``,
``GET /model/versions`` (error history), ``POST /model/versions/{v}/activate`` and
``GET /diagnostics`` as a ``diagnose`` job of the queue. The compute is injected where the queue
mechanics are tested; the last test adds ``lag`` (a new state) with the real estimator."""

from __future__ import annotations

import math
import threading
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
from service_helpers import EXPERIMENT, Env, assert_error, make_env, make_settings
from sqlalchemy import select, update

from igbt_core.study.dataset import case_study_dataset
from service import Worker, create_app, create_key, create_study, jobs, store
from service.compute import DiagnoseInput, ReidentifyInput
from service.db import read_session, write_session
from service.models import Job, utcnow

CANDIDATES = [
    {"effect": "haldane", "target": "r_X", "rank": 1, "significant": True, "delta_objective": -37.7,
     "lr_p_value": 4.1e-10, "delta_aic": -35.7, "delta_bic": -33.2, "validation_nrmse_change": -0.3,
     "new_parameters": {"K_ISX": {"value": 3.26, "ci95": [0.104, 101.9]}}},
    {"effect": "crowding", "target": "r_X", "rank": 2, "significant": True, "delta_objective": -17.1,
     "lr_p_value": 1.8e-5, "delta_aic": -15.1, "delta_bic": -12.5, "validation_nrmse_change": -0.1,
     "new_parameters": {"K_XIX": {"value": 40.0, "ci95": [5.0, 1e5]}}},
]


class Fake:
    """Injected computes: a re-identification whose Φ falls by 30 per added effect, and a diagnosis
    that finds Haldane missing in the base model and nothing in an extended one."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, Any]] = []
        self.fail_diagnose = False

    def reidentify(self, job: ReidentifyInput) -> tuple[dict[str, Any], bytes]:
        self.calls.append(("reidentify", len(job.measurements)))
        names = job.config.model.parameter_names
        k = len(job.config.model.effects)
        params = {n: {"value": 1.0 + i, "ci95": [0.5 + i, 1.5 + i], "prior_bounds": [1e-3, 1e3]}
                  for i, n in enumerate(names)}
        return {"status": "ok", "parameters": params, "objective": 120.0 - 30.0 * k, "nrmse_total": 3.7 - 0.3 * k,
                "nrmse": {"AV1": {"c_S": 0.5, "c_X": 0.25}}, "n_measurements": 96, "seed": 0}, b"state"

    def diagnose(self, job: DiagnoseInput) -> dict[str, Any]:
        params = job.parameters
        self.calls.append(("diagnose", (dict(params), list(job.seed), len(job.measurements))))
        if self.fail_diagnose:
            raise RuntimeError("ranking exploded")
        names = job.config.model.parameter_names
        assert sorted(params) == sorted(names) and all(isinstance(v, float) for v in params.values())
        extended = bool(job.config.model.effects)
        return {"adequate": extended, "summary": "adequate" if extended else "not consistent",
                "verdict": "adequate" if extended else "effect_found",
                "failures": [] if extended else [{"output": "c_S", "experiments": ["AV1"], "t_start": 9.0,
                                                  "t_end": 21.0, "mean_residual": 2.0}],
                "candidates": [] if extended else CANDIDATES, "objective": 84.6 if extended else 122.3}


def _worker(env: Env, fake: Fake) -> Worker:
    return Worker(env.settings, engine=env.app.state.engine, compute=fake.reidentify, diagnose=fake.diagnose,
                  worker_id="w")


def _data(env: Env, n: int = 1) -> int:
    r = env.post("/experiments", EXPERIMENT)
    assert r.status_code == 201, r.text
    rev = 0
    for i in range(n):
        r = env.post("/experiments/AV1/measurements",
                     {"measurements": [{"t": 1.0 + i, "output": "c_S", "value": 26.0 - i}]})
        assert r.status_code == 202, r.text
        rev = int(r.json()["revision"])
    return rev


def _jobs(env: Env) -> list[tuple[str, str, int]]:
    with read_session(env.app.state.read_sessions) as s:
        return [(j.kind, j.status, j.requested_revision)
                for j in s.scalars(select(Job).where(Job.study_id == env.study).order_by(Job.pk))]


def _revision(env: Env) -> int:
    return int(env.client.get("/study", headers=env.h("read")).json()["revision"])


# ------------------------------------------------------------------------------ POST /model/effects
@pytest.mark.parametrize(("body", "field"), [
    ({"effect": "no_such_effect", "target": "r_X"}, "effect"),
    ({"effect": "haldane", "target": "r_Q"}, "target"),
    ({"effect": "death", "target": "r_X"}, "target"),
    ({"effect": "haldane", "target": "r_P"}, "rates.r_P"),
    ({"effect": "haldane"}, "target"),
    ({"target": "r_X"}, "effect"),
    ({"effect": "haldane", "target": "r_X", "options": {"bogus": 1.0}}, "options.bogus"),
    ({"effect": "haldane", "target": "r_X", "options": {"lower": -1.0}}, "options.lower"),
    ({"effect": "haldane", "target": "r_X", "colour": "red"}, "colour"),
    ({"effect": "haldane", "target": "r_X", "custom": {"target": "m_X", "expression": "1"}}, "effect"),
    ({"custom": {"target": "m_X", "expression": "__import__('os').system('id')"}}, "custom.expression"),
    ({"custom": {"target": "m_X", "expression": "k_x.__class__.__mro__",
                 "parameters": {"k_x": {"lower": 1e-6, "upper": 1.0}}}}, "custom.expression"),
    ({"custom": {"target": "m_X", "expression": "(lambda: 1)()"}}, "custom.expression"),
    ({"custom": {"target": "m_X", "expression": "9**9**9**9"}}, "custom.expression"),
    ({"custom": {"target": "m_X", "expression": "open('/etc/passwd')"}}, "custom.expression"),
    ({"custom": {"target": "m_X", "expression": "- k_x*m_X"}}, "custom.expression"),  # unknown symbol
    ({"custom": {"target": "m_X", "expression": "- k_x*m_X",
                 "parameters": {"k_x": {"lower": 1.0, "upper": 1e-6}}}}, "custom.parameters.k_x.upper"),
    ({"custom": {"target": "m_X", "expression": "- k_x*m_X",
                 "parameters": {"k_x": {"lower": 0.0, "upper": 1.0}}}}, "custom.parameters.k_x.lower"),
    ({"custom": {"target": "m_Q", "expression": "1"}}, "custom.target"),
    ({"custom": {"target": "m_X", "expression": "1", "mode": "replace"}}, "custom.mode"),
    ({"custom": {"target": "m_X", "expression": "x" * 3000}}, "custom.expression"),
    ({"custom": None}, "custom"),
])
def test_bad_effect_requests_are_422_naming_the_field_and_change_nothing(env: Env, body: Any, field: str) -> None:
    _data(env)
    before = env.snapshot()
    err = assert_error(env.post("/model/effects", body), 422, "validation_error", field)
    assert "Traceback" not in err["message"]
    assert env.snapshot() == before
    versions = env.client.get("/model/versions", headers=env.h("read")).json()
    assert versions["count"] == 1 and versions["data"][0]["current"]
    assert env.client.get("/model", headers=env.h("read")).json()["version"] == 1


def test_adding_an_effect_creates_version_2_bumps_revision_and_queues_a_refit(env: Env) -> None:
    rev = _data(env)
    fake = Fake()
    worker = _worker(env, fake)
    assert worker.run_once() and not worker.run_once()
    r = env.post("/model/effects", {"effect": "haldane", "target": "r_X"})
    assert r.status_code == 201, r.text
    out = r.json()
    assert out["version"] == 2 and out["parent_version"] == 1 and out["data_revision"] == rev + 1
    assert out["note"].startswith("haldane(r_X)") and "Haldane" in out["note"]
    assert out["spec"]["effects"] == ["haldane(r_X)"]
    assert "K_ISX" in [p["name"] for p in out["spec"]["parameters"]]
    assert r.headers["Location"] == "/model/versions/2"
    model = env.client.get("/model", headers=env.h("read")).json()
    assert {k: model[k] for k in ("version", "content_hash", "spec")} == {k: out[k] for k in
                                                                           ("version", "content_hash", "spec")}
    assert env.client.get("/model/versions/2", headers=env.h("read")).json()["spec"] == out["spec"]
    assert _revision(env) == rev + 1
    assert _jobs(env)[-1] == ("reidentify", "queued", rev + 1)
    est = env.client.get("/estimate", headers=env.h("read")).json()
    assert est["status"] == "pending" and est["model_version"] == 2  # the new version has no estimate yet
    # the same effect again is not applicable any more (the Monod factor is now a Haldane term)
    assert_error(env.post("/model/effects", {"effect": "haldane", "target": "r_X"}), 422, "validation_error",
                 "rates.r_X")
    assert worker.run_once()  # the refit of version 2
    est = env.client.get("/estimate", headers=env.h("read")).json()
    assert est["status"] == "ok" and est["model_version"] == 2 and est["revision"] == rev + 1
    assert "K_ISX" in est["parameters"]
    # a custom term on top: version 3
    r = env.post("/model/effects", {"custom": {"target": "m_X", "expression": "- k_x*m_X", "parameters": {
        "k_x": {"lower": 1e-6, "upper": 1.0, "nominal": 1e-6, "unit": "1/h"}}}})
    assert r.status_code == 201, r.text
    assert r.json()["version"] == 3 and r.json()["parent_version"] == 2
    assert r.json()["spec"]["effects"][-1].startswith("custom(derivatives.m_X")


def test_model_versions_show_the_error_history_and_latest_parameters(env: Env) -> None:
    rev = _data(env)
    fake = Fake()
    worker = _worker(env, fake)
    assert worker.run_once()
    assert env.post("/model/effects", {"effect": "haldane", "target": "r_X"}).status_code == 201
    assert worker.run_once()
    body = env.client.get("/model/versions", headers=env.h("read")).json()
    assert body["count"] == 2
    v1, v2 = body["data"]
    assert (v1["current"], v2["current"]) == (False, True)
    assert v1["effects"] == [] and v2["effects"] == ["haldane(r_X)"]
    assert (v1["n_parameters"], v2["n_parameters"]) == (8, 9)
    (e1,), (e2,) = v1["errors"], v2["errors"]
    assert (e1["revision"], e2["revision"]) == (rev, rev + 1)
    assert e1["status"] == e2["status"] == "ok"
    assert (e1["objective"], e2["objective"]) == (120.0, 90.0)
    assert e1["nrmse_total"] == pytest.approx(3.7) and e2["nrmse_total"] == pytest.approx(3.4)
    assert e1["nrmse"] == {"AV1": {"c_S": 0.5, "c_X": 0.25}}
    assert e1["aic"] == pytest.approx(120.0 + 2 * 8) and e2["aic"] == pytest.approx(90.0 + 2 * 9)
    assert e1["bic"] == pytest.approx(120.0 + 8 * math.log(96)) and e2["bic"] == pytest.approx(90.0 + 9 * math.log(96))
    assert (e1["n_parameters"], e1["n_measurements"]) == (8, 96)
    assert v2["estimate_revision"] == rev + 1
    assert v2["parameters"]["K_ISX"] == {"value": 9.0, "ci95": [8.5, 9.5]}
    assert set(v1["parameters"]) == {"Y_SX", "mu_maxX", "K_SX", "K_PX", "Y_SP", "mu_maxP", "k_m", "k_i"}


def test_activate_goes_back_to_an_earlier_version(env: Env) -> None:
    rev = _data(env)
    fake = Fake()
    worker = _worker(env, fake)
    assert worker.run_once()
    assert env.post("/model/effects", {"effect": "death", "target": "m_X"}).status_code == 201
    assert worker.run_once()
    r = env.post("/model/versions/1/activate", None)
    assert r.status_code == 200, r.text
    assert r.json()["version"] == 1 and r.json()["data_revision"] == rev + 2
    assert env.client.get("/model", headers=env.h("read")).json()["version"] == 1
    assert _jobs(env)[-1] == ("reidentify", "queued", rev + 2)
    before = env.snapshot()
    r = env.post("/model/versions/1/activate", None)  # already current: nothing changes
    assert r.status_code == 200 and r.json()["data_revision"] == rev + 2
    assert env.snapshot() == before
    assert_error(env.post("/model/versions/7/activate", None), 404, "not_found", "version")
    assert_error(env.post("/model/versions/0/activate", None), 422, "validation_error", "version")
    assert worker.run_once()
    versions = env.client.get("/model/versions", headers=env.h("read")).json()["data"]
    assert [v["current"] for v in versions] == [True, False]
    assert [e["revision"] for e in versions[0]["errors"]] == [rev, rev + 2]  # version 1 fitted again
    assert env.snapshot()["counts"]["model_versions"] == before["counts"]["model_versions"]


def test_read_key_cannot_change_the_model_and_other_studies_see_nothing(env: Env) -> None:
    _data(env)
    assert env.post("/model/effects", {"effect": "haldane", "target": "r_X"}).status_code == 201
    before = env.snapshot()
    assert_error(env.post("/model/effects", {"effect": "death", "target": "m_X"}, role="read"), 403, "forbidden")
    assert_error(env.post("/model/versions/1/activate", None, role="read"), 403, "forbidden")
    assert_error(env.client.post("/model/effects", json={"effect": "death", "target": "m_X"}), 401, "unauthorized")
    assert env.snapshot() == before
    other = {"Authorization": f"Bearer {env.other_key}"}
    versions = env.client.get("/model/versions", headers=other).json()
    assert versions["count"] == 1 and versions["data"][0]["effects"] == []
    assert_error(env.client.get("/model/versions/2", headers=other), 404, "not_found", "version")
    assert_error(env.client.post("/model/versions/2/activate", headers=other), 404, "not_found", "version")
    assert_error(env.client.get("/diagnostics", headers=other), 409, "no_estimate")
    assert env.snapshot() == before
    assert env.client.get("/model", headers=env.h("read")).json()["version"] == 2


# ----------------------------------------------------------------------------------- GET /diagnostics
def test_diagnostics_pending_then_ready_as_a_coalesced_job(env: Env) -> None:
    assert_error(env.client.get("/diagnostics", headers=env.h("read")), 409, "no_estimate")
    rev = _data(env, 2)
    fake = Fake()
    worker = _worker(env, fake)
    body = env.client.get("/diagnostics", headers=env.h("read")).json()  # the estimate is still being computed
    assert body["status"] == "pending" and body["revision"] is None and body["model_version"] == 1
    assert [k for k, *_ in _jobs(env)] == ["reidentify"]
    assert worker.run_once()
    body = env.client.get("/diagnostics", headers=env.h("read")).json()
    assert body["status"] == "pending" and body["revision"] == rev and body["candidates"] == []
    assert body["job"]["status"] == "queued" and body["job"]["requested_revision"] == rev
    for _ in range(3):  # coalesced: one queued diagnose job
        assert env.client.get("/diagnostics", params={"wait": 0.1}, headers=env.h("read")).json()["status"] == "pending"
    assert [k for k, *_ in _jobs(env)].count("diagnose") == 1
    assert worker.run_once()
    body = env.client.get("/diagnostics", headers=env.h("read")).json()
    assert body["status"] == "ok" and body["revision"] == rev and body["model_version"] == 1 and not body["stale"]
    assert body["adequate"] is False and body["verdict"] == "effect_found"
    assert [(c["effect"], c["target"]) for c in body["candidates"]] == [("haldane", "r_X"), ("crowding", "r_X")]
    assert body["candidates"][0]["new_parameters"]["K_ISX"]["ci95"] == [0.104, 101.9]
    assert body["job"]["status"] == "done" and body["job"]["started_revision"] == rev
    ((_, (params, seed, n_meas)),) = [c for c in fake.calls if c[0] == "diagnose"]
    assert params["Y_SX"] == 1.0 and seed == [0, rev] and n_meas == 2
    assert not worker.run_once()  # ready: no further job
    assert env.client.get("/diagnostics", headers=env.h("read")).json()["status"] == "ok"
    assert [k for k, *_ in _jobs(env)].count("diagnose") == 1
    # GET /estimate still reports the re-identification job
    assert env.client.get("/estimate", headers=env.h("read")).json()["job"]["requested_revision"] == rev


def test_reidentification_has_priority_and_diagnosis_reads_the_newest_estimate(env: Env) -> None:
    rev = _data(env)
    fake = Fake()
    worker = _worker(env, fake)
    assert worker.run_once()
    assert env.client.get("/diagnostics", headers=env.h("read")).json()["status"] == "pending"  # diagnose queued
    r = env.post("/experiments/AV1/measurements", {"measurements": [{"t": 5.0, "output": "c_S", "value": 20.0}]})
    rev2 = int(r.json()["revision"])
    with write_session(env.app.state.write_sessions) as s:  # the diagnose job is the older one
        s.execute(update(Job).where(Job.kind == "diagnose").values(available_at=utcnow() - timedelta(seconds=30)))
    assert worker.run_once()
    assert [c[0] for c in fake.calls] == ["reidentify", "reidentify"]
    assert worker.run_once()
    assert [c[0] for c in fake.calls] == ["reidentify", "reidentify", "diagnose"]
    assert fake.calls[-1][1][2] == 2  # both measurements: the estimate of rev2
    body = env.client.get("/diagnostics", headers=env.h("read")).json()
    assert body["status"] == "ok" and body["revision"] == rev2 > rev
    with read_session(env.app.state.read_sessions) as s:  # the claim rule itself
        assert store.queued_jobs(s) == 0
    with write_session(env.app.state.write_sessions) as s:
        jobs.enqueue(s, env.study, rev2 + 1, kind=jobs.DIAGNOSE)
        jobs.enqueue(s, env.study, rev2 + 1)
    with write_session(env.app.state.write_sessions) as s:
        first = jobs.claim(s, "x")
        assert first is not None and first.kind == "reidentify"
    with write_session(env.app.state.write_sessions) as s:
        assert jobs.claim(s, "y") is None  # diagnose waits while the re-identification runs


def test_diagnostics_follow_the_model_version_and_long_poll(env: Env) -> None:
    _data(env)
    fake = Fake()
    worker = _worker(env, fake)
    worker.start()
    try:
        body = env.client.get("/diagnostics", params={"wait": 5}, headers=env.h("read")).json()
        assert body["status"] == "ok" and body["adequate"] is False and body["model_version"] == 1
        r = env.post("/model/effects", {"effect": "haldane", "target": "r_X"})
        assert r.status_code == 201
        body = env.client.get("/diagnostics", params={"wait": 5}, headers=env.h("read")).json()
        assert body["status"] == "ok", body
        assert body["model_version"] == 2 and body["revision"] == r.json()["data_revision"]
        assert body["adequate"] is True and body["candidates"] == []
    finally:
        worker.stop()


def test_a_failing_diagnosis_is_retried_then_reported(env: Env) -> None:
    rev = _data(env)
    fake = Fake()
    fake.fail_diagnose = True
    worker = _worker(env, fake)
    assert worker.run_once()
    assert env.client.get("/diagnostics", headers=env.h("read")).json()["status"] == "pending"
    for _ in range(5):
        worker.run_once()
    assert [c[0] for c in fake.calls].count("diagnose") == env.settings.job_max_attempts
    body = env.client.get("/diagnostics", headers=env.h("read")).json()
    assert body["status"] == "failed" and body["revision"] == rev and "ranking exploded" in body["error"]
    assert body["job"]["status"] == "failed"
    est = env.client.get("/estimate", headers=env.h("read")).json()
    assert est["status"] == "ok"  # the estimate is untouched


def test_stale_diagnose_claim_is_recovered(env: Env) -> None:
    _data(env)
    fake = Fake()
    worker = _worker(env, fake)
    assert worker.run_once()
    env.client.get("/diagnostics", headers=env.h("read"))
    with write_session(env.app.state.write_sessions) as s:  # a worker claims it, then dies
        job = jobs.claim(s, "dead")
        assert job is not None and job.kind == "diagnose"
        s.execute(update(Job).values(heartbeat_at=utcnow() - timedelta(seconds=60)))
    assert worker.run_once()
    body = env.client.get("/diagnostics", headers=env.h("read")).json()
    assert body["status"] == "ok" and body["job"]["attempts"] == 2


# ---------------------------------------------------------------------- lag (a new state), real compute
def test_adding_lag_adds_a_state_and_refits_with_the_real_estimator(tmp_path: Path) -> None:
    settings = make_settings(f"sqlite:///{tmp_path}/igbt.db")
    study = create_study(settings, "lag", {"model": "fedbatch", "n_sim": 40, "n_best": 5, "n_ref": 1,
                                           "max_nfev": 20, "seed": 1})
    headers = {"Authorization": f"Bearer {create_key(settings, study, 'write')}"}
    app = create_app(settings)
    from fastapi.testclient import TestClient

    ds = case_study_dataset()
    with TestClient(app) as c:
        for body in ds.experiment_bodies():
            if body["role"] == "fit":
                assert c.post("/experiments", json=body, headers=headers).status_code == 201
        for exp_id in ("AV1", "AV2"):
            ms = [{"t": m.t, "output": m.output, "value": m.value}
                  for m in ds.measurements if m.experiment_id == exp_id]
            assert c.post(f"/experiments/{exp_id}/measurements", json={"measurements": ms},
                          headers=headers).status_code == 202
        worker = Worker(settings, engine=app.state.engine)
        errors: list[BaseException] = []

        def run() -> None:
            try:
                while worker.run_once():
                    pass
            except BaseException as exc:  # noqa: BLE001 - reported below
                errors.append(exc)

        thread = threading.Thread(target=run)
        thread.start()
        thread.join(300)
        assert not errors
        est1 = c.get("/estimate", headers=headers).json()
        assert est1["status"] == "ok" and est1["model_version"] == 1, est1.get("error")
        r = c.post("/model/effects", json={"effect": "lag", "target": "r_X"}, headers=headers)
        assert r.status_code == 201, r.text
        spec = r.json()["spec"]
        assert [s["name"] for s in spec["states"]][-1] == "a_X" and spec["constants"]["a_X_0"] == 0.0
        thread = threading.Thread(target=run)
        thread.start()
        thread.join(300)
        assert not errors
        est2 = c.get("/estimate", headers=headers).json()
        assert est2["status"] == "ok", est2.get("error")
        assert est2["model_version"] == 2 and est2["revision"] == r.json()["data_revision"]
        assert "tau_lagX" in est2["parameters"] and set(est2["trajectories"]) == {"AV1", "AV2"}
        assert math.isfinite(est2["objective"])
        # an experiment posted now needs no initial value for a_X (default from the spec), or may give one
        cv = next(b for b in ds.experiment_bodies() if b["role"] == "validate")
        assert c.post("/experiments", json=cv, headers=headers).status_code == 201, "CV"
        adapted = {**cv, "id": "CV2", "constants": {**cv.get("constants", {}), "a_X_0": 1.0}}
        assert c.post("/experiments", json=adapted, headers=headers).status_code == 201
        thread = threading.Thread(target=run)
        thread.start()
        thread.join(300)
        assert not errors
        est3 = c.get("/estimate", headers=headers).json()
        assert est3["status"] == "ok" and {"CV", "CV2"} <= set(est3["trajectories"]), est3.get("error")
        pred = c.post("/experiments/CV/predict", json={"t_end": 60.0}, headers=headers)
        assert pred.status_code == 200, pred.text
        versions = c.get("/model/versions", headers=headers).json()["data"]
        assert [len(v["errors"]) >= 1 for v in versions] == [True, True]
        worker.stop()
    app.state.engine.dispose()


def test_migrated_job_index_allows_one_queued_job_per_kind(database_url: str) -> None:
    env = make_env(make_settings(database_url))
    try:
        with write_session(env.app.state.write_sessions) as s:
            a = jobs.enqueue(s, env.study, 1)
            b = jobs.enqueue(s, env.study, 1, kind=jobs.DIAGNOSE)
            assert a != b and jobs.enqueue(s, env.study, 2, kind=jobs.DIAGNOSE) == b
            assert jobs.enqueue(s, env.study, 3) == a
        assert sorted(_jobs(env)) == [("diagnose", "queued", 2), ("reidentify", "queued", 3)]
        with pytest.raises(ValueError, match="kind"), write_session(env.app.state.write_sessions) as s:
            jobs.enqueue(s, env.study, 1, kind="nonsense")
    finally:
        env.client.close()
        env.app.state.engine.dispose()


def test_a_running_diagnosis_does_not_delay_reidentification_in_its_own_lane(env: Env) -> None:
    """Two lanes (as ``igbt serve`` runs them): while a slow diagnosis runs, newly posted data
    are re-identified by the other lane."""
    rev = _data(env)
    fake = Fake()
    release = threading.Event()
    slow_started = threading.Event()
    real_diagnose = fake.diagnose

    def slow_diagnose(*args: Any) -> dict[str, Any]:
        slow_started.set()
        assert release.wait(30), "never released"
        return real_diagnose(*args)

    reid = Worker(env.settings, engine=env.app.state.engine, compute=fake.reidentify, diagnose=slow_diagnose,
                  worker_id="reid", kinds=(jobs.REIDENTIFY,))
    diag = Worker(env.settings, engine=env.app.state.engine, compute=fake.reidentify, diagnose=slow_diagnose,
                  worker_id="diag", kinds=(jobs.DIAGNOSE,))
    assert not diag.run_once()  # the diagnosis lane takes no re-identification
    assert reid.run_once()
    assert env.client.get("/diagnostics", headers=env.h("read")).json()["status"] == "pending"  # queued
    assert not reid.run_once()  # nor the other way round
    diag.start()
    try:
        assert slow_started.wait(30)
        r = env.post("/experiments/AV1/measurements", {"measurements": [{"t": 7.0, "output": "c_S", "value": 19.0}]})
        rev2 = int(r.json()["revision"])
        assert reid.run_once()  # runs now, while the diagnosis is still running
        est = env.client.get("/estimate", headers=env.h("read")).json()
        assert est["status"] == "ok" and est["revision"] == rev2 > rev
        assert not release.is_set()
    finally:
        release.set()
        diag.stop()
