"""Every bad request gets the right 4xx, names the field, and changes nothing stored."""

from __future__ import annotations

import json
from typing import Any

import pytest
from service_helpers import EXPERIMENT, Env, assert_error

M = {"t": 3.0, "output": "c_S", "value": 25.0}


def _seed(env: Env) -> None:
    assert env.post("/experiments", EXPERIMENT).status_code == 201
    r = env.post("/experiments/AV1/measurements", {"measurements": [M, {"t": 1.0, "output": "c_X", "value": 3.1}]})
    assert r.status_code == 202
    r = env.post("/experiments/AV1/measurements", {"measurements": [{"t": 6.0, "output": "c_P", "value": 0.2}]},
                 **{"Idempotency-Key": "k1"})
    assert r.status_code == 202


def _raw(env: Env, path: str, raw: bytes, method: str = "POST") -> Any:
    return env.client.request(method, path, content=raw, headers=env.h(**{"Content-Type": "application/json"}))


def _meas(*items: dict[str, Any]) -> bytes:
    return json.dumps({"measurements": list(items)}).encode()


BAD_MEASUREMENTS = [
    # (id, raw body, status, type, field)
    ("nan-literal", b'{"measurements": [{"t": NaN, "output": "c_S", "value": 1}]}', 422, "validation_error",
     "measurements[0].t"),
    ("infinity-literal", b'{"measurements": [{"t": 1, "output": "c_S", "value": Infinity}]}', 422,
     "validation_error", "measurements[0].value"),
    ("neg-infinity", b'{"measurements": [{"t": 1, "output": "c_S", "value": -Infinity}]}', 422,
     "validation_error", "measurements[0].value"),
    ("overflow", b'{"measurements": [{"t": 1, "output": "c_S", "value": 1e999}]}', 422, "validation_error",
     "measurements[0].value"),
    ("nan-sigma", b'{"measurements": [{"t": 1, "output": "c_S", "value": 1, "sigma": NaN}]}', 422,
     "validation_error", "measurements[0].sigma"),
    ("zero-sigma", _meas(M, {"t": 2, "output": "c_S", "value": 1, "sigma": 0}), 422, "validation_error",
     "measurements[1].sigma"),
    ("negative-sigma", _meas(M, M, M, {"t": 2, "output": "c_S", "value": 1, "sigma": -0.5}), 422,
     "validation_error", "measurements[3].sigma"),
    ("unknown-output", _meas({"t": 9, "output": "c_S", "value": 1}, {"t": 9, "output": "c_Q", "value": 1}), 422,
     "validation_error", "measurements[1].output"),
    ("before-t0", _meas({"t": -1, "output": "c_S", "value": 1}), 422, "validation_error", "measurements[0].t"),
    ("missing-value", _meas({"t": 1, "output": "c_S"}), 422, "validation_error", "measurements[0].value"),
    ("string-value", _meas({"t": 1, "output": "c_S", "value": "high"}), 422, "validation_error",
     "measurements[0].value"),
    ("extra-field", _meas({"t": 1, "output": "c_S", "value": 1, "unit": "g/L"}), 422, "validation_error",
     "measurements[0].unit"),
    ("empty-list", b'{"measurements": []}', 422, "validation_error", "measurements"),
    ("not-a-list", b'{"measurements": {"t": 1}}', 422, "validation_error", "measurements"),
    ("malformed-json", b'{"measurements": [{"t": 1,', 400, "invalid_json", None),
    ("not-json", b"t=1&value=2", 400, "invalid_json", None),
    ("too-many", _meas(*[{"t": float(i), "output": "c_S", "value": 1.0} for i in range(51)]), 413,
     "payload_too_large", "measurements"),
    ("oversized-body", b'{"measurements": [' + b" " * 100_001 + b"]}", 413, "payload_too_large", None),
]


@pytest.mark.parametrize("raw,status,type_,field", [c[1:] for c in BAD_MEASUREMENTS],
                         ids=[c[0] for c in BAD_MEASUREMENTS])
def test_bad_measurements_rejected_and_nothing_changes(env: Env, raw: bytes, status: int, type_: str,
                                                       field: str | None) -> None:
    _seed(env)
    before = env.snapshot()
    assert_error(_raw(env, "/experiments/AV1/measurements", raw), status, type_, field)
    assert env.snapshot() == before


def test_unknown_experiment_is_404(env: Env) -> None:
    _seed(env)
    before = env.snapshot()
    assert_error(env.post("/experiments/AV9/measurements", {"measurements": [M]}), 404, "not_found", "experiment_id")
    assert_error(env.client.get("/experiments/AV9", headers=env.h()), 404, "not_found", "experiment_id")
    assert env.snapshot() == before


def test_idempotency_key_reused_with_other_body_is_409(env: Env) -> None:
    _seed(env)
    before = env.snapshot()
    r = env.post("/experiments/AV1/measurements", {"measurements": [{"t": 7.0, "output": "c_P", "value": 0.3}]},
                 **{"Idempotency-Key": "k1"})
    assert_error(r, 409, "idempotency_conflict", "Idempotency-Key")
    assert env.snapshot() == before


def test_bad_idempotency_key_header(env: Env) -> None:
    _seed(env)
    before = env.snapshot()
    r = env.post("/experiments/AV1/measurements", {"measurements": [M]}, **{"Idempotency-Key": "x" * 201})
    assert_error(r, 422, "validation_error", "Idempotency-Key")
    assert env.snapshot() == before


def _exp(**changes: Any) -> dict[str, Any]:
    return {**EXPERIMENT, "id": "N1", **changes}


BAD_EXPERIMENTS = [
    ("missing-volume", _exp(initial_state={"c_S": 1.0, "c_X": 1.0, "c_P": 0.0}), "initial_state.c_S"),
    ("unknown-state", _exp(initial_state={**EXPERIMENT["initial_state"], "m_Q": 1.0}), "initial_state.m_Q"),
    ("nan-state", _exp(initial_state={**EXPERIMENT["initial_state"], "c_S": float("nan")}), "initial_state.c_S"),
    ("unknown-input", _exp(inputs={"u_Q": [[0.0, 1.0, 1.0]]}), "inputs.u_Q"),
    ("reversed-piece", _exp(inputs={"u_S": [[0.0, 1.0, 1.0], [5.0, 2.0, 1.0]]}), "inputs.u_S[1]"),
    ("short-piece", _exp(inputs={"u_S": [[0.0, 1.0]]}), "inputs.u_S[0]"),
    ("unknown-constant", _exp(constants={"c_Q": 1.0}), "constants.c_Q"),
    ("t-end-before-t0", _exp(t_end=-1.0), "t_end"),
    ("bad-id", _exp(id="../etc"), "id"),
    ("bad-role", _exp(role="train"), "role"),
    ("missing-t-end", {k: v for k, v in _exp().items() if k != "t_end"}, "t_end"),
]


@pytest.mark.parametrize("body,field", [c[1:] for c in BAD_EXPERIMENTS], ids=[c[0] for c in BAD_EXPERIMENTS])
def test_bad_experiments_rejected_and_nothing_changes(env: Env, body: dict[str, Any], field: str) -> None:
    _seed(env)
    before = env.snapshot()
    raw = json.dumps(body, allow_nan=True).encode()
    assert_error(_raw(env, "/experiments", raw), 422, "validation_error", field)
    assert env.snapshot() == before


def test_duplicate_experiment_is_409(env: Env) -> None:
    _seed(env)
    before = env.snapshot()
    assert_error(env.post("/experiments", EXPERIMENT), 409, "already_exists", "id")
    assert env.snapshot() == before


def test_put_experiment_id_mismatch(env: Env) -> None:
    _seed(env)
    before = env.snapshot()
    r = env.client.put("/experiments/AV1", json={**EXPERIMENT, "id": "AV2"}, headers=env.h())
    assert_error(r, 422, "validation_error", "id")
    assert env.snapshot() == before


def test_a_missing_initial_value_is_named_as_the_experiment_gives_its_state(env: Env) -> None:
    """Concentrations given with V but one missing: the field is that concentration (c_P), not the
    mass state behind it; with masses given, the mass."""
    before = env.snapshot()
    conc = _exp(initial_state={"c_S": 20.0, "c_X": 2.0, "V": 1.0})
    assert_error(env.post("/experiments", conc), 422, "validation_error", "initial_state.c_P")
    masses = _exp(initial_state={"m_S": 20.0, "m_X": 2.0, "V": 1.0})
    assert_error(env.post("/experiments", masses), 422, "validation_error", "initial_state.m_P")
    assert env.snapshot() == before
