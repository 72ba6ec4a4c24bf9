"""Per-group parameters through the service: the study setting ``per_group``, the experiment field
``group`` (stored, served, refused naming the field) and an estimate that shows ``mu_maxX__s1`` …."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_helpers import assert_error, experiment_body, make_env, make_settings, real_compute_settings

from igbt_core.estimation.config import StudyConfig
from igbt_core.simulate.batch import compile_model, simulate
from igbt_core.study.casestudy import experiments

CONFIG = {"model": "fedbatch", "per_group": {"mu_maxX": ["s1", "s2"]}, "n_sim": 60, "n_best": 5, "n_ref": 2,
          "max_nfev": 40, "seed": 1}
THETA = {"Y_SX": 0.5, "K_SX": 1.0, "K_PX": 50.0, "Y_SP": 1.0, "mu_maxP": 0.02, "k_m": 1.0, "k_i": 50.0,
         "mu_maxX__s1": 0.1, "mu_maxX__s2": 0.2}


def _grouped() -> list[Any]:
    av1 = experiments()[0]
    return [replace(av1, id=f"AV1_{g}", group=g) for g in ("s1", "s2")]


def _measurements(exps: list[Any]) -> dict[str, list[dict[str, float | str]]]:
    """Noise-free outputs of the expanded model at THETA (each group its own μ_max)."""
    cfg = StudyConfig.from_json(CONFIG)
    theta = np.array([[THETA[n] for n in cfg.model.parameter_names]])
    res = simulate(compile_model(cfg.model), theta, cfg.assign_groups(exps))
    return {e.id: [{"t": float(t), "output": o, "value": float(res.y[0, k, i, j])}
                   for i, t in enumerate(e.t_out[:8]) for j, o in enumerate(cfg.model.output_names)]
            for k, e in enumerate(exps)}


def test_the_estimate_shows_the_per_group_parameters(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from service import create_key, create_study

    settings = real_compute_settings(f"sqlite:///{tmp_path}/g.db")
    env = make_env(settings)
    study = create_study(settings, "G", CONFIG)
    h = {"Authorization": f"Bearer {create_key(settings, study, 'write')}"}
    exps = _grouped()
    data = _measurements(exps)
    with TestClient(env.app) as client:
        assert client.get("/study", headers=h).json()["config"]["per_group"] == {"mu_maxX": ["s1", "s2"]}
        for e in exps:
            created = client.post("/experiments", json=experiment_body(e), headers=h)
            assert created.status_code == 201, created.text
            assert created.json()["group"] == e.group
        assert [x["group"] for x in client.get("/experiments", headers=h).json()["data"]] == ["s1", "s2"]
        rev = 0
        for e in exps:
            rev = client.post(f"/experiments/{e.id}/measurements", json={"measurements": data[e.id]},
                              headers=h).json()["revision"]
        body = client.get("/estimate", params={"min_revision": rev, "wait": 120}, headers=h).json()
        assert body["status"] == "ok", body.get("error")
        params = body["parameters"]
        assert {"mu_maxX__s1", "mu_maxX__s2"} <= set(params) and "mu_maxX" not in params
        for name in ("mu_maxX__s1", "mu_maxX__s2"):
            assert params[name]["value"] == pytest.approx(THETA[name], rel=0.1), params[name]
        assert body["m_id"]["parameters"] == list(StudyConfig.from_json(CONFIG).model.parameter_names)
        assert "group indicators known constants" in body["m_id"]["assumption"]
        # a prediction uses the experiment's own group: the same protocol, the faster strain grows more
        c_x = {}
        for e in exps:
            pred = client.post(f"/experiments/{e.id}/predict", json={}, headers=h)
            assert pred.status_code == 200, pred.text
            c_x[e.group] = sum(pred.json()["trajectories"][e.id]["c_X"])  # the area: earlier growth, larger
        assert c_x["s2"] > c_x["s1"]
        # a design would need a group for the designed experiment: refused, naming the setting
        r = client.post("/design", json={"inputs": {"u_S": [0.0, 0.003]}, "pieces": 2, "samples": 4, "budget": 30,
                                         "seed": 3}, headers=h)
        assert r.status_code == 202, r.text
        got = client.get(f"/design/{r.json()['id']}", params={"wait": 60}, headers=h).json()
        assert got["status"] == "failed" and got["error"]["field"] == "per_group", got
    env.app.state.engine.dispose()


def test_bad_groups_are_refused_naming_the_field_and_nothing_changes(database_url: str) -> None:
    from service import create_key, create_study

    settings = make_settings(database_url)
    env = make_env(settings)
    study = create_study(settings, "G", CONFIG)
    h = {"Authorization": f"Bearer {create_key(settings, study, 'write')}"}
    body = experiment_body(_grouped()[0])
    with TestClient(env.app) as client:
        before = client.get("/experiments", headers=h).json()
        no_group = {k: v for k, v in body.items() if k != "group"}
        assert_error(client.post("/experiments", json=no_group, headers=h), 422, "validation_error", "group")
        assert_error(client.post("/experiments", json=body | {"group": "s3"}, headers=h), 422, "validation_error",
                     "group")
        assert_error(client.post("/experiments", json=body | {"group": "not a name"}, headers=h), 422,
                     "validation_error", "group")
        flag = body | {"constants": {"c_S_in": 200.0, "in_group__s2": 1.0}}
        assert_error(client.post("/experiments", json=flag, headers=h), 422, "validation_error",
                     "constants.in_group__s2")
        assert client.get("/experiments", headers=h).json() == before
        assert client.post("/experiments", json=body, headers=h).status_code == 201
        moved = client.put(f"/experiments/{body['id']}", json=body | {"group": "s2"}, headers=h)
        assert moved.status_code == 200 and moved.json()["group"] == "s2"
        assert_error(client.put(f"/experiments/{body['id']}", json=body | {"group": "s9"}, headers=h), 422,
                     "validation_error", "group")
    env.app.state.engine.dispose()


@pytest.mark.parametrize(("per_group", "field"), [
    ({"mu_max": ["s1"]}, "per_group.mu_max"),
    ({"mu_maxX": ["s1", "s1"]}, "per_group.mu_maxX"),
    ({"mu_maxX": ["1st"]}, "per_group.mu_maxX[0]"),
    ({"mu_maxX": []}, "per_group.mu_maxX"),
])
def test_a_bad_per_group_setting_is_refused_naming_the_field(tmp_path, per_group: Any, field: str) -> None:  # type: ignore[no-untyped-def]
    from service import create_study
    from service.errors import InputValidationError

    settings = make_settings(f"sqlite:///{tmp_path}/c.db")
    with pytest.raises(InputValidationError) as info:
        create_study(settings, "bad", {"model": "fedbatch", "per_group": per_group})
    assert info.value.field == field, info.value


@pytest.mark.slow
def test_the_diagnosis_runs_each_experiment_with_its_own_group() -> None:
    """The diagnosis job of a per-group study: its baseline Φ at the true values is the data's
    (noise-free here: ≈ 0), not that of a model whose μ_max is 0 in every experiment."""
    from igbt_core.estimation.problem import Measurement
    from service.compute import DiagnoseInput, run_diagnose

    cfg = StudyConfig.from_json(CONFIG | {"n_sim": 20, "n_ref": 1})
    exps = _grouped()
    meas = tuple(Measurement(e, float(m["t"]), str(m["output"]), float(m["value"]))
                 for e, rows in _measurements(exps).items() for m in rows)
    report = run_diagnose(DiagnoseInput(cfg, tuple(exps), meas, dict(THETA), (1, 1)))
    assert report["baseline"]["objective"] < 1e-3, report["baseline"]
