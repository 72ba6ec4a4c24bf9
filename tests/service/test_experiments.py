"""Experiments: create/read/replace, and future-only input changes."""

from __future__ import annotations

from service_helpers import EXPERIMENT, Env, assert_error


def _measure(env: Env, t: float) -> None:
    r = env.post("/experiments/AV1/measurements", {"measurements": [{"t": t, "output": "c_S", "value": 20.0}]})
    assert r.status_code == 202


def test_create_list_read(env: Env) -> None:
    r = env.post("/experiments", EXPERIMENT)
    assert r.status_code == 201 and r.headers["Location"] == "/experiments/AV1"
    body = r.json()
    assert body["id"] == "AV1" and body["n_measurements"] == 0 and body["t_latest"] is None
    assert body["inputs"] == EXPERIMENT["inputs"] and body["created_at"].endswith("Z")
    env.post("/experiments", {**EXPERIMENT, "id": "CV", "role": "validate"})
    listed = env.client.get("/experiments", headers=env.h("read")).json()
    assert listed["count"] == 2 and [e["id"] for e in listed["data"]] == ["AV1", "CV"]
    got = env.client.get("/experiments/CV", headers=env.h("read")).json()
    assert got["role"] == "validate"


def test_future_inputs_change_but_past_is_immutable(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)  # u_S = 0.001 on [18, 48]
    _measure(env, 20.0)
    # change the future: fine, even by splitting the running piece at the latest measurement time
    new = {"u_S": [[18.0, 20.0, 0.001], [20.0, 48.0, 0.004]]}
    r = env.client.put("/experiments/AV1/inputs", json={"inputs": new}, headers=env.h())
    assert r.status_code == 200, r.text
    assert r.json()["inputs"] == new and r.json()["inputs_version"] == 2
    # change the past: refused, naming the piece, nothing changes
    before = env.snapshot()
    past = {"u_S": [[10.0, 20.0, 0.002], [20.0, 48.0, 0.004]]}
    r = env.client.put("/experiments/AV1/inputs", json={"inputs": past}, headers=env.h())
    err = assert_error(r, 409, "immutable_past", "inputs.u_S[0]")
    assert "t=20" in err["message"]
    removed = {"u_S": [[30.0, 48.0, 0.004]]}
    assert_error(env.client.put("/experiments/AV1/inputs", json={"inputs": removed}, headers=env.h()),
                 409, "immutable_past", "inputs.u_S")
    assert env.snapshot() == before
    history = env.client.get("/experiments/AV1/inputs", headers=env.h("read")).json()
    assert [v["seq"] for v in history["history"]] == [1, 2]
    assert history["history"][1]["t_locked"] == 20.0


def test_inputs_before_any_measurement_are_free(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    r = env.client.put("/experiments/AV1/inputs", json={"inputs": {"u_S": [[0.0, 5.0, 0.01]]}, "t_end": 60.0},
                       headers=env.h())
    assert r.status_code == 200 and r.json()["t_end"] == 60.0


def test_put_inputs_validates_against_model(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    before = env.snapshot()
    r = env.client.put("/experiments/AV1/inputs", json={"inputs": {"u_X": [[0.0, 5.0, 0.01]]}}, headers=env.h())
    assert_error(r, 422, "validation_error", "inputs.u_X")
    assert env.snapshot() == before


def test_replace_experiment_rules(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    changed = {**EXPERIMENT, "initial_state": {**EXPERIMENT["initial_state"], "c_S": 30.0}}
    r = env.client.put("/experiments/AV1", json=changed, headers=env.h())
    assert r.status_code == 200 and r.json()["initial_state"]["c_S"] == 30.0  # no data yet: anything goes
    _measure(env, 5.0)
    before = env.snapshot()
    again = {**changed, "initial_state": {**changed["initial_state"], "c_S": 27.0}}
    assert_error(env.client.put("/experiments/AV1", json=again, headers=env.h()), 409, "immutable_past",
                 "initial_state")
    assert env.snapshot() == before
    r = env.client.put("/experiments/AV1", json={**changed, "t_end": 72.0, "role": "validate"}, headers=env.h())
    assert r.status_code == 200 and r.json()["t_end"] == 72.0 and r.json()["role"] == "validate"
    missing = {k: v for k, v in changed.items() if k != "id"}
    assert_error(env.client.put("/experiments/NOPE", json=missing, headers=env.h()), 404, "not_found")
