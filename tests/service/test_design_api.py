"""``/design`` over HTTP (in-process, SQLite and PostgreSQL): propose → the worker designs it (real
numerics, a small budget) → wait → apply creates the experiment; applying twice is a 409; bad
input is a 4xx naming the field with nothing stored; a redesign of a running experiment replaces
only its future inputs, and a measurement posted meanwhile is kept."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from service_helpers import EXPERIMENT, Env, assert_error
from sqlalchemy import update

from igbt_core.models import fedbatch
from igbt_core.study.casestudy import case_study
from service import Worker, store
from service.db import write_session
from service.models import Job
from service.routes.design import future_inputs
from service.runner_up import link_runner_up_design

SMALL = {"pieces": 2, "samples": 4, "budget": 30, "seed": 3}


def _study_with_estimate(env: Env, *, t_meas: tuple[float, ...] = (2.0, 6.0, 10.0, 14.0)) -> None:
    """AV1 with a few measurements and an ok estimate at the case study's pseudo-true values."""
    assert env.post("/experiments", EXPERIMENT).status_code == 201
    rows = [{"t": t, "output": o, "value": v}
            for t in t_meas for o, v in (("c_S", 20.0 - t), ("c_X", 3.0 + 0.5 * t))]
    assert env.post("/experiments/AV1/measurements", {"measurements": rows}).status_code in (200, 201, 202)
    values = dict(zip(fedbatch().parameter_names, (float(v) for v in case_study().pseudo_true_paper), strict=True))
    body = {"status": "ok", "parameters": {n: {"value": v} for n, v in values.items()}}
    with write_session(env.app.state.write_sessions) as s:
        study = store.lock_study(s, env.study)
        store.put_estimate(s, env.study, study.model_version, study.revision, "ok", body, None, None)
        _reidentified(s)


def _reidentified(session: Any) -> None:
    """The queued re-identification is taken as done (the estimate was stored by hand; a design
    job waits while a re-identification of its study is queued)."""
    session.execute(update(Job).where(Job.kind == "reidentify", Job.status == "queued").values(status="done"))


def _worker(env: Env) -> Worker:
    return Worker(env.settings, engine=env.app.state.engine, worker_id="w", kinds=("design",))


def _run(env: Env) -> None:
    w = _worker(env)
    try:
        assert w.run_once()
    finally:
        w.executor.shutdown()


def test_propose_wait_apply_creates_the_experiment_once(env: Env) -> None:
    _study_with_estimate(env)
    r = env.post("/design", {"objective": "precision", "criterion": "D", **SMALL})
    assert r.status_code == 202, r.text
    pk, status = r.json()["id"], r.json()["status"]
    assert status == "queued"
    _run(env)
    got = env.client.get(f"/design/{pk}?wait=2", headers=env.h("read")).json()
    assert got["status"] == "done", got
    res = got["result"]
    for key in ("design", "criterion", "criterion_value", "baseline_value", "gain", "ci_before", "ci_after", "text",
                "seed", "seconds"):
        assert key in res
    assert set(res["design"]) >= {"id", "role", "initial_state", "inputs", "constants", "t_end", "t_samples"}
    assert got["seed"] == 3 and res["seed"] == 3
    listed = env.client.get("/design", headers=env.h("read")).json()
    assert listed["count"] == 1 and listed["data"][0]["id"] == pk
    a = env.post(f"/design/{pk}/apply", {})
    assert a.status_code == 200, a.text
    exp_id = a.json()["applied_to"]
    exp = env.client.get(f"/experiments/{exp_id}", headers=env.h("read")).json()
    assert exp["t_end"] == res["design"]["t_end"] and exp["initial_state"] == res["design"]["initial_state"]
    before = env.snapshot()
    assert_error(env.post(f"/design/{pk}/apply", {}), 409, "already_exists", "design_id")
    assert env.snapshot() == before


@pytest.mark.parametrize(("body", "status", "field"), [
    ({"inputs": {"u_X": [0, 1]}}, 422, "inputs.u_X"),
    ({"inputs": {"u_S": [0.2, 0.1]}}, 422, "inputs.u_S"),
    ({"parameters": ["nope"], "criterion": "Ds"}, 422, "parameters"),
    ({"constraints": {"bounds": {"c_S": [0, 1]}}, "initial_state": {"c_S": [10, 20]}}, 422, "constraints.bounds.c_S"),
    ({"constraints": {"max_volume": 0.5}}, 422, "constraints.max_volume"),
    ({"experiment_id": "AV1", "t_end": 10.0}, 422, "t_end"),
    ({"experiment_id": "nope"}, 404, "experiment_id"),
    ({"objective": "discrimination", "rivals": ["nonsense:r_X"]}, 422, "rivals[0]"),
    ({"objective": "discrimination", "rivals": ["haldane:r_X"]}, 422, "rivals[0]"),
    ({"unknown": 1}, 422, "unknown"),
])
def test_bad_input_is_a_4xx_naming_the_field_and_nothing_is_stored(env: Env, body: dict[str, Any], status: int,
                                                                   field: str) -> None:
    _study_with_estimate(env)
    before = env.snapshot()
    r = env.post("/design", {**SMALL, **body})
    err = r.json()["error"]
    assert r.status_code == status, r.text
    assert err["field"] == field or any(d["field"] == field for d in err.get("details") or []), err
    assert env.snapshot() == before


def test_future_inputs_keep_the_past() -> None:
    old = {"u_S": [[0.0, 10.0, 1.0], [10.0, 48.0, 2.0]]}
    new = {"u_S": [[0.0, 24.0, 5.0], [24.0, 48.0, 7.0]]}
    assert future_inputs(old, new, 14.0) == {"u_S": [[0.0, 10.0, 1.0], [10.0, 14.0, 2.0], [14.0, 24.0, 5.0],
                                                     [24.0, 48.0, 7.0]]}


def _level(inputs: dict[str, Any], t: float) -> float:
    return sum(v for a_, b_, v in inputs.get("u_S", []) if a_ < t < b_)


def test_redesign_replaces_only_the_future_and_keeps_a_concurrent_measurement(env: Env) -> None:
    _study_with_estimate(env)
    r = env.post("/design", {"experiment_id": "AV1", "inputs": {"u_S": [0.0, 0.003]}, **SMALL})
    assert r.status_code == 202, r.text
    pk = r.json()["id"]
    _run(env)
    got = env.client.get(f"/design/{pk}?wait=2", headers=env.h("read")).json()
    assert got["status"] == "done", got
    planned = env.client.get("/experiments/AV1", headers=env.h("read")).json()["inputs"]
    res = got["result"]
    # what is designed and valued is the future only: the past as run, every sample after t = 14
    for t in np.linspace(0.1, 13.9, 30):
        assert _level(res["design"]["inputs"], t) == pytest.approx(_level(planned, t))
    assert min(min(ts) for ts in res["design"]["t_samples"].values()) > 14.0
    assert res["baseline"].startswith("continuing AV1 as planned")
    # a measurement arrives while the design was being computed
    late = {"t": 16.0, "output": "c_S", "value": 4.0}
    assert env.post("/experiments/AV1/measurements", {"measurements": [late]}).status_code in (200, 201, 202)
    with write_session(env.app.state.write_sessions) as s:
        _reidentified(s)
    old_inputs = env.client.get("/experiments/AV1", headers=env.h("read")).json()["inputs"]
    a = env.post(f"/design/{pk}/apply", {})
    assert a.status_code == 200, a.text
    exp = env.client.get("/experiments/AV1", headers=env.h("read")).json()
    assert exp["n_measurements"] == 9
    for t in np.linspace(0.1, 15.9, 40):  # the past up to the latest measurement (t = 16) is unchanged
        assert _level(exp["inputs"], t) == pytest.approx(_level(old_inputs, t))
    designed = got["result"]["design"]["inputs"]
    for t in (20.0, 30.0, 40.0):
        assert _level(exp["inputs"], t) == pytest.approx(_level(designed, t))
    hist = env.client.get("/experiments/AV1/inputs", headers=env.h("read")).json()
    assert len(hist["history"]) >= 1


@pytest.mark.slow
def test_discrimination_between_the_model_and_a_diagnosed_candidate(env: Env) -> None:
    """Rivals from the stored diagnosis (``haldane:r_X`` at its fitted values) against ``current``:
    the answer has the separation, each rival's predictions with bands and where they part most."""
    _study_with_estimate(env)
    values = dict(zip(fedbatch().parameter_names, (float(v) for v in case_study().pseudo_true_paper), strict=True))
    cand = {"effect": "haldane", "target": "r_X", "parameters": values | {"K_ISX": 5.0}}
    with write_session(env.app.state.write_sessions) as s:
        study = store.lock_study(s, env.study)
        store.put_diagnostics(s, env.study, study.model_version, study.revision, "ok", {"candidates": [cand]}, None,
                              None)
    r = env.post("/design", {"objective": "discrimination", "rivals": ["current", "haldane:r_X"],
                             "inputs": {"u_S": [0.0, 0.003]}, **SMALL})
    assert r.status_code == 202, r.text
    _run(env)
    got = env.client.get(f"/design/{r.json()['id']}?wait=2", headers=env.h("read")).json()
    assert got["status"] == "done", got
    res = got["result"]
    assert res["objective"] == "discrimination" and len(res["rivals"]) == 2
    assert res["separation_sigma"] is not None and res["part_most"] and len(res["predictions"]) == 2
    assert {"mean", "lower", "upper"} <= set(next(iter(res["predictions"][0]["outputs"].values())))


def test_what_only_the_numerics_find_is_the_failed_status_with_the_field(env: Env) -> None:
    _study_with_estimate(env)
    body = {"initial_state": {"c_X": [3.0, 3.0]}, "constraints": {"bounds": {"c_X": [0.0, 3.05]}},
            "inputs": {"u_S": [0.0, 0.003]}, **SMALL}
    r = env.post("/design", body)
    assert r.status_code == 202, r.text
    _run(env)
    got = env.client.get(f"/design/{r.json()['id']}?wait=2", headers=env.h("read")).json()
    assert got["status"] == "failed" and got["result"] is None, got
    assert got["error"]["field"] == "constraints" and got["error"]["message"]
    assert_error(env.post(f"/design/{got['id']}/apply", {}), 409, "conflict", "status")


# ------------------------------------------------------------------ the rivals nobody named
def test_default_rivals_are_the_two_best_by_bic_of_the_model_and_its_candidates() -> None:
    from service.designs import default_rivals

    found = [("maintenance", "m_S", -36.8), ("death", "m_X", -28.4), ("haldane", "r_X", -3.0)]
    assert default_rivals(found) == (("maintenance", "m_S"), ("death", "m_X"))
    challenged = [("haldane", "r_X", 1.5), ("death", "m_X", 4.0)]  # an adequate model: it and its challenger
    assert default_rivals(challenged) == (("current", ""), ("haldane", "r_X"))
    assert default_rivals([("lag", "r_X", float("nan")), ("death", "m_X", -2.0)]) == (("death", "m_X"),
                                                                                      ("current", ""))
    assert default_rivals([("death", "m_X", 0.0)]) == (("current", ""), ("death", "m_X"))  # a tie: the model first
    assert default_rivals([]) == (("current", ""),)


def _near_equivalent_diagnosis(job: Any) -> dict[str, Any]:
    """What the diagnose job returns for a pair 1 BIC apart (the numbers of a stored diagnosis; the
    real ranking is tested in tests/core/test_improve.py): Haldane vs death on the case-study fit."""
    values = dict(zip(fedbatch().parameter_names, (float(v) for v in case_study().pseudo_true_paper), strict=True))
    cands = [{"effect": "haldane", "target": "r_X", "delta_bic": -12.0, "parameters": values | {"K_ISX": 5.0}},
             {"effect": "death", "target": "m_X", "delta_bic": -11.0, "parameters": values | {"k_d": 0.002}}]
    runner = {"effect": "death", "target": "m_X", "delta_bic": -11.0, "margin_bic": 1.0, "near_equivalent": True,
              "discrimination": {"current": {"max_difference_sigma": 0.4}, "hint": "", "text": "close."}}
    return {"candidates": cands, "runner_up": runner, "verdict": "effect_found", "recommendation": "Add haldane."}


@pytest.mark.slow
def test_a_near_equivalent_runner_up_points_to_a_real_discrimination_design(env: Env) -> None:
    """The diagnosis queues the discrimination design of its best pair, the runner-up section links
    it, a second look at the same diagnosis reuses it, and the worker computes it for real."""
    _study_with_estimate(env)
    assert env.client.get("/diagnostics", headers=env.h("read")).status_code == 200  # queues the diagnose job
    w = Worker(env.settings, engine=env.app.state.engine, worker_id="d", kinds=("diagnose",),
               diagnose=_near_equivalent_diagnosis)
    try:
        assert w.run_once()
    finally:
        w.executor.shutdown()
    diag = env.client.get("/diagnostics", headers=env.h("read")).json()
    link = diag["runner_up"]["design"]
    assert link["rivals"] == ["haldane:r_X", "death:m_X"] and link["href"] == f"/design/{link['id']}"
    assert f"POST /design/{link['id']}/apply" in diag["runner_up"]["discrimination"]["text"]
    listed = env.client.get("/design", headers=env.h("read")).json()
    assert listed["count"] == 1 and listed["data"][0]["request"]["rivals"] == link["rivals"]
    with write_session(env.app.state.write_sessions) as s:  # the same diagnosis again: the queued design is reused
        study = store.lock_study(s, env.study)
        again = link_runner_up_design(s, env.study, study.model_version, study.revision,
                                              _near_equivalent_diagnosis(None), seed=1)
    assert again["runner_up"]["design"]["id"] == link["id"]
    assert env.client.get("/design", headers=env.h("read")).json()["count"] == 1
    _run(env)
    got = env.client.get(f"/design/{link['id']}?wait=2", headers=env.h("read")).json()
    assert got["status"] == "done", got
    res = got["result"]
    assert res["rivals"] == ["haldane(r_X)", "death(m_X)"]
    # the designed experiment separates the pair (Buzzi-Ferraris) more than repeating the last one does;
    # the refitted (robust) separation needs real fits of both rivals and is checked in tests/core/test_design.py
    assert res["separation_sigma"] > res["baseline_separation_sigma"] > 0
    assert res["part_most"][0]["rivals"] == res["rivals"] and len(res["predictions"]) == 2
