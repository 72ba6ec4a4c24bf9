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


OLD_NO_DATA_BODY = {  # the no-data body stored before estimates were typed
    "status": "insufficient_data", "message": "no measurements on any fit experiment yet",
    "parameters": {"mu_maxX": {"value": None, "ci95": None, "prior_bounds": [0.001, 1.0], "tightened_bounds": None,
                               "identifiable_from": []}},
    "objective": None, "nrmse_total": None, "nrmse": {}, "trajectories": {},
    "n_eval": {"screening": 0, "refinement": 0}, "timings": {}, "seed": 0,
}


def test_an_estimate_stored_in_an_older_shape_is_served_with_the_declared_fields_only(env: Env) -> None:
    from service.schemas import EstimatePublic, ParameterEstimate

    env.post("/experiments", EXPERIMENT)
    _put(env, 1, "insufficient_data", **{k: v for k, v in OLD_NO_DATA_BODY.items() if k != "status"},
         undeclared_key="dropped")
    body = env.client.get("/estimate", headers=env.h("read")).json()
    assert set(body) == set(EstimatePublic.model_fields)  # every declared field, nothing else
    assert (body["status"], body["message"], body["revision"]) == ("insufficient_data", OLD_NO_DATA_BODY["message"], 1)
    p = body["parameters"]["mu_maxX"]
    assert set(p) == set(ParameterEstimate.model_fields)
    assert p["prior_bounds"] == [0.001, 1.0] and p["practically_identifiable"] is None and p["log10_sd"] is None
    assert body["n_eval"] == {"screening": 0, "refinement": 0}
    assert body["m_id"] is None and body["exploration"] is None and body["state_rebuilt"] is None


def _estimate() -> object:
    import numpy as np

    from igbt_core.estimation.estimate import (
        Estimate,
        EstimateStatus,
        EvaluationCounts,
        ExplorationDecision,
        MIdBlock,
        OutputBand,
        ParameterEstimate,
        StateRebuilt,
        Trajectory,
    )

    nan = float("nan")
    p = ParameterEstimate(name="mu_maxX", value=0.1, ci95=(0.05, 0.2), ci95_clipped_to_prior=False,
                          practically_identifiable=True, log10_sd=0.05, prior_bounds=(1e-3, 1.0),
                          tightened_bounds=(0.01, 0.5), identifiable_from=("c_X",))
    traj = Trajectory(t=np.array([0.0, 1.0]), outputs={"c_X": OutputBand(y=np.array([1.0, 2.0]),
                                                                          lo=np.array([nan, 1.5]),
                                                                          hi=np.array([np.inf, 2.5]))})
    return Estimate(status=EstimateStatus.OK, parameters={"mu_maxX": p}, objective=3.5, n_measurements=3,
                    degrees_of_freedom=2, nrmse_total=0.5, nrmse={"AV1": {"c_X": 0.5, "c_S": nan}},
                    trajectories={"AV1": traj}, covariance_log10=np.array([[0.0025]]),
                    m_id=MIdBlock(np.array([[1]], dtype=np.int8), ("c_X",), ("mu_maxX",), "generic"),
                    n_eval=EvaluationCounts(screening_new_simulations=1, screening_cached_samples=60),
                    starts=2, exploration=ExplorationDecision(True, "cold start"), timings={"total_s": 0.1}, seed=7,
                    screening_interpolated=False, state_rebuilt=StateRebuilt("unreadable"))


def test_the_json_body_of_an_estimate_is_served_as_computed(env: Env) -> None:
    from service.estimates import estimate_body

    body = estimate_body(_estimate())  # type: ignore[arg-type]
    assert body["trajectories"]["AV1"] == {"t": [0.0, 1.0], "c_X": [1.0, 2.0], "c_X_lo": [None, 1.5],
                                           "c_X_hi": [None, 2.5]}
    assert body["nrmse"] == {"AV1": {"c_X": 0.5, "c_S": None}} and body["covariance_log10"] == [[0.0025]]
    assert body["m_id"] == {"matrix": [[1]], "outputs": ["c_X"], "parameters": ["mu_maxX"], "assumption": "generic"}
    assert body["state_rebuilt"] == {"reason": "unreadable"} and body["exploration"] == {"ran": True,
                                                                                          "reason": "cold start"}
    env.post("/experiments", EXPERIMENT)
    with write_session(env.app.state.write_sessions) as s:
        store.put_estimate(s, env.study, 1, 1, "ok", body, None, None)
    served = env.client.get("/estimate", headers=env.h("read")).json()
    assert {k: served[k] for k in body} == body  # every field of the body is declared and served unchanged


def test_an_unreadable_stored_state_is_rebuilt_and_the_estimate_says_why() -> None:
    from dataclasses import replace

    from igbt_core.estimation.config import StudyConfig
    from igbt_core.estimation.problem import Measurement
    from igbt_core.study import casestudy as cs
    from service.compute import ReidentifyInput, run_reidentify

    data = cs.load_data("noisy")
    meas = tuple(Measurement(e, float(data[e]["t"][k]), o, float(data[e][o][k]))
                 for e in ("AV1", "AV2") for k in range(3) for o in cs.OUTPUTS)
    base = StudyConfig.default()
    job = ReidentifyInput(StudyConfig(model=base.model, noise=base.noise, n_sim=60, n_ref=2),
                          tuple(cs.experiments()), meas, state=b"\x80\x04 a truncated pickle")
    body, state = run_reidentify(job)
    assert body["status"] == "ok" and "could not be read" in body["state_rebuilt"]["reason"]
    assert body["n_eval"]["screening_new_simulations"] == 2  # screened afresh
    again, _ = run_reidentify(replace(job, state=state))
    assert again["state_rebuilt"] is None and again["n_eval"]["screening_new_simulations"] == 0
