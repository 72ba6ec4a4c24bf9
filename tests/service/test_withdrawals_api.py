"""Sample withdrawals and feed profiles through the service: stored and served (profiles as pieces),
refused naming the field with nothing stored, past withdrawals immutable, and handed to the core."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient
from service_helpers import assert_error, make_settings

from igbt_core.simulate import simulate

SPEC: dict[str, Any] = {
    "name": "fedbatch_withdrawn",
    "volume": "V",
    "states": [{"name": "S", "unit": "g"}, {"name": "X", "unit": "g"}, {"name": "V", "unit": "L"},
               {"name": "O", "unit": "%", "intensive": True}],
    "inputs": ["F"],
    "constants": {"S_in": 100.0},
    "parameters": [
        {"name": "mu_max", "lower": 0.05, "upper": 1.0}, {"name": "K_S", "lower": 0.01, "upper": 5.0},
        {"name": "Y_XS", "lower": 0.1, "upper": 1.0}, {"name": "kLa", "lower": 1.0, "upper": 100.0},
        {"name": "q_O", "lower": 0.1, "upper": 50.0},
    ],
    "rates": {"c_S": "S/V", "mu": "mu_max*c_S/(K_S + c_S)"},
    "derivatives": {"S": "-mu*X/Y_XS + F*S_in", "X": "mu*X", "V": "F", "O": "kLa*(100 - O) - q_O*mu*X/V"},
    "outputs": {"c_S": "S/V", "c_X": "X/V", "DO": "O"},
}
NOISE = {"a": {o: 0.05 for o in SPEC["outputs"]}, "b": {o: 0.01 for o in SPEC["outputs"]}}
BODY: dict[str, Any] = {
    "id": "well1", "initial_state": {"c_S": 10.0, "c_X": 0.2, "V": 1.0, "O": 100.0}, "t_end": 12.0,
    "inputs": {"F": {"accumulated": [[0.0, 0.0], [4.0, 0.0], [6.0, 0.1], [12.0, 0.5]]}},
    "withdrawals": [[9.0, 0.05], [3.0, 0.1]],
}
PIECES = [[4.0, 6.0, 0.05], [6.0, 12.0, (0.5 - 0.1) / 6.0]]


def _app(settings: Any, spec: dict[str, Any]) -> tuple[Any, dict[str, str], str]:
    from service import create_app, create_key, create_study

    study = create_study(settings, "W", {"model": spec, "noise": NOISE, "n_sim": 40})
    return create_app(settings), {"Authorization": f"Bearer {create_key(settings, study, 'write')}"}, study


def test_withdrawals_and_an_accumulated_feed_are_stored_served_and_simulated(database_url: str) -> None:
    from service import store
    from service.db import read_session
    from service.worker import core_experiment

    app, h, study = _app(make_settings(database_url), SPEC)
    with TestClient(app) as client:
        created = client.post("/experiments", json=BODY, headers=h)
        assert created.status_code == 201, created.text
        out = created.json()
        assert out["withdrawals"] == [[3.0, 0.1], [9.0, 0.05]]  # sorted
        assert out["inputs"]["F"] == PIECES  # the profile is stored as pieces
        assert client.get("/experiments/well1", headers=h).json()["withdrawals"] == out["withdrawals"]
        exp = client.post("/experiments", json=BODY | {"id": "exp2", "inputs": {"F": {"exponential": {
            "t_start": 4.0, "t_end": 12.0, "rate": 0.01, "mu": 0.1, "pieces": 8}}}}, headers=h)
        assert exp.status_code == 201, exp.text
        assert len(exp.json()["inputs"]["F"]) == 8
        with read_session(app.state.read_sessions) as s:
            rows = {e.exp_id: e for e in store.list_experiments(s, study)}
            core = core_experiment(rows["well1"])
    assert core.withdrawals == ((3.0, 0.1), (9.0, 0.05)) and core.inputs["F"] == PIECES
    from igbt_core.models import ModelSpec

    spec = ModelSpec.from_json(SPEC)
    res = simulate(spec, [0.4, 0.5, 0.5, 20.0, 5.0], [core.with_t_out([2.9, 3.1, 11.0])])
    assert res.status[0, 0] == 0
    v = res.x[0, 0, :, spec.state_names.index("V")]
    assert abs((v[0] - v[1]) - 0.1) < 1e-6  # the withdrawal at t = 3 (no feed yet)
    app.state.engine.dispose()


def test_bad_withdrawals_and_profiles_are_refused_naming_the_field_and_nothing_is_stored(database_url: str) -> None:
    app, h, _ = _app(make_settings(database_url), SPEC)
    cases = [
        ({"withdrawals": [[3.0, 0.0]]}, "withdrawals[0]"),
        ({"withdrawals": [[13.0, 0.1]]}, "withdrawals[0]"),
        ({"withdrawals": [[3.0, 0.1, 2.0]]}, "withdrawals[0]"),
        ({"withdrawals": [[3.0, "a"]]}, "withdrawals[0][1]"),
        ({"withdrawals": [[0.01 * i, 0.001] for i in range(101)]}, "withdrawals"),
        ({"inputs": {"F": {"accumulated": [[0.0, 0.0], [1.0, 2.0], [2.0, 1.0]]}}}, "inputs.F.accumulated[2]"),
        ({"inputs": {"F": {"exponential": {"t_start": 0.0, "t_end": 40.0, "rate": 1.0, "mu": 2.0}}}},
         "inputs.F.exponential.mu"),
    ]
    with TestClient(app) as client:
        before = client.get("/experiments", headers=h).json()
        for change, field in cases:
            err = assert_error(client.post("/experiments", json=BODY | change, headers=h), 422, "validation_error")
            assert err["field"] == field, (change, err)
        assert client.get("/experiments", headers=h).json() == before
    app.state.engine.dispose()


def test_withdrawals_need_a_model_with_a_volume(database_url: str) -> None:
    app, h, _ = _app(make_settings(database_url), {k: v for k, v in SPEC.items() if k != "volume"})
    with TestClient(app) as client:
        assert_error(client.post("/experiments", json=BODY, headers=h), 422, "validation_error", "withdrawals")
        assert client.post("/experiments", json=BODY | {"withdrawals": []}, headers=h).status_code == 201
    app.state.engine.dispose()


def test_past_withdrawals_are_immutable_and_future_ones_can_change(database_url: str) -> None:
    app, h, _ = _app(make_settings(database_url), SPEC)
    with TestClient(app) as client:
        assert client.post("/experiments", json=BODY, headers=h).status_code == 201
        meas = {"measurements": [{"t": 5.0, "output": "c_X", "value": 0.5}]}
        assert client.post("/experiments/well1/measurements", json=meas, headers=h).status_code == 202
        assert_error(client.put("/experiments/well1/inputs", json={"withdrawals": [[9.0, 0.05]]}, headers=h),
                     409, "immutable_past", "withdrawals")
        assert_error(client.put("/experiments/well1", json=BODY | {"withdrawals": [[3.0, 0.2], [9.0, 0.05]]},
                                headers=h), 409, "immutable_past", "withdrawals")
        later = client.put("/experiments/well1/inputs", json={"withdrawals": [[3.0, 0.1], [10.0, 0.2]]}, headers=h)
        assert later.status_code == 200, later.text
        assert later.json()["withdrawals"] == [[3.0, 0.1], [10.0, 0.2]]
        assert later.json()["inputs"]["F"] == PIECES  # inputs not named stay as they are
        fed = client.put("/experiments/well1/inputs", json={"inputs": {"F": {"accumulated": [
            [4.0, 0.0], [6.0, 0.1], [12.0, 0.7]]}}}, headers=h)
        assert fed.status_code == 200, fed.text
        assert fed.json()["inputs"]["F"][1] == pytest.approx([6.0, 12.0, 0.1])
        assert fed.json()["withdrawals"] == [[3.0, 0.1], [10.0, 0.2]]
    app.state.engine.dispose()



def test_igbt_model_check_shows_the_volume_and_names_a_bad_one(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    import json

    from service.cli import main

    good, bad = tmp_path / "good.json", tmp_path / "bad.json"
    good.write_text(json.dumps(SPEC))
    bad.write_text(json.dumps(SPEC | {"volume": "W"}))
    assert main(["model", "check", str(good)]) == 0
    assert "volume V: a withdrawal scales S, X by 1 - v/V and leaves O (intensive)" in capsys.readouterr().out
    assert main(["model", "check", "--json", str(good)]) == 0
    as_json = json.loads(capsys.readouterr().out)
    assert as_json["volume"] == "V" and as_json["states"][3]["intensive"] is True
    assert main(["model", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "volume" in err and "Traceback" not in err
