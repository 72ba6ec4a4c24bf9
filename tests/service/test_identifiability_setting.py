"""The study setting ``identifiability``: stored with the study, served in GET /study, used by the real
estimator for M_id (the estimate's ``m_id`` and its assumption text), refused naming the field."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_helpers import experiment_body, make_env, make_settings, real_compute_settings

from igbt_core.identifiability import structural_identifiability
from igbt_core.models.builtin import fedbatch
from igbt_core.study.casestudy import experiments, load_data

SETTING = {"initial_conditions": "known", "known_values": {"m_P": 0}}
CONFIG = {"model": "fedbatch", "n_sim": 40, "n_best": 5, "n_ref": 1, "max_nfev": 20, "seed": 1,
          "identifiability": SETTING}


def test_the_estimate_uses_and_states_the_studys_assumption(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from service import create_key, create_study

    settings = real_compute_settings(f"sqlite:///{tmp_path}/c.db")
    env = make_env(settings)
    study = create_study(settings, "I", CONFIG)
    h = {"Authorization": f"Bearer {create_key(settings, study, 'write')}"}
    data = load_data()
    reference = structural_identifiability(fedbatch().to_symbolic(), initial_conditions="known",
                                           known_values={"m_P": 0}, rng=np.random.default_rng(0))
    default = structural_identifiability(fedbatch().to_symbolic(), rng=np.random.default_rng(0))
    assert not np.array_equal(reference.m_id, default.m_id)  # the setting changes what is tightened
    with TestClient(env.app) as client:
        config = client.get("/study", headers=h).json()["config"]
        assert config["identifiability"] == {"initial_conditions": "known", "inputs": "constant",
                                             "known_values": {"m_P": 0.0}}
        exp = experiments()[0]
        name = exp.to_json()["id"]
        assert client.post("/experiments", json=experiment_body(exp), headers=h).status_code == 201
        ms = [{"t": float(t), "output": o, "value": float(data[name][o][i])}
              for i, t in enumerate(data[name]["t"][:5]) for o in ("c_S", "c_X", "c_P")]
        rev = client.post(f"/experiments/{name}/measurements", json={"measurements": ms}, headers=h).json()
        body = client.get("/estimate", params={"min_revision": rev["revision"], "wait": 120}, headers=h).json()
        assert body["status"] == "ok", body.get("error")
        m_id = body["m_id"]
        assert m_id["matrix"] == reference.m_id.tolist()
        assert m_id["assumption"] == reference.assumption
        assert m_id["assumption"].startswith("initial conditions known (m_P(0) = 0)")
    env.app.state.engine.dispose()


@pytest.mark.parametrize(("setting", "field"), [
    ({"initial_conditions": ["c_S"]}, "identifiability.initial_conditions"),
    ({"inputs": "sometimes"}, "identifiability.inputs"),
    ({"known_values": {"nope": 0}}, "identifiability.known_values.nope"),
    ({"known_values": {"m_P": float("nan")}}, "identifiability.known_values.m_P"),
    ({"wrong": 1}, "identifiability.wrong"),
])
def test_a_bad_setting_is_refused_naming_the_field(tmp_path, setting: Any, field: str) -> None:  # type: ignore[no-untyped-def]
    from service import create_study
    from service.errors import InputValidationError

    settings = make_settings(f"sqlite:///{tmp_path}/c.db")
    with pytest.raises(InputValidationError) as info:
        create_study(settings, "bad", {"model": "fedbatch", "identifiability": setting})
    assert info.value.field == field, info.value
