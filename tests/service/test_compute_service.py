"""With the real estimator (igbt_core.estimation.online): the in-process worker answers every revision and
``predict`` returns bands. Small budgets keep this light."""

from __future__ import annotations

from fastapi.testclient import TestClient
from service_helpers import experiment_body, make_env, real_compute_settings

from igbt_core.study.casestudy import experiments, load_data

CONFIG = {"model": "fedbatch", "n_sim": 40, "n_best": 5, "n_ref": 1, "max_nfev": 20, "seed": 1}


def test_real_reidentification_in_process(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from service import create_key, create_study

    settings = real_compute_settings(f"sqlite:///{tmp_path}/c.db")
    env = make_env(settings)
    study = create_study(settings, "C", CONFIG)
    h = {"Authorization": f"Bearer {create_key(settings, study, 'write')}"}
    data = load_data()
    with TestClient(env.app) as client:
        for exp in experiments():
            assert client.post("/experiments", json=experiment_body(exp), headers=h).status_code == 201
        pending = client.get("/estimate", headers=h).json()
        assert pending["status"] in ("pending", "insufficient_data")
        for name in ("AV1", "AV2"):
            ms = [{"t": float(t), "output": o, "value": float(data[name][o][i])}
                  for i, t in enumerate(data[name]["t"][:5]) for o in ("c_S", "c_X", "c_P")]
            rev = client.post(f"/experiments/{name}/measurements", json={"measurements": ms}, headers=h).json()
        body = client.get("/estimate", params={"min_revision": rev["revision"], "wait": 120}, headers=h).json()
        assert body["revision"] == rev["revision"], body.get("error")
        assert body["status"] == "ok", body
        assert set(body["parameters"]) == {"Y_SX", "mu_maxX", "K_SX", "K_PX", "Y_SP", "mu_maxP", "k_m", "k_i"}
        for p in body["parameters"].values():
            lo, hi = p["prior_bounds"]
            assert lo <= p["value"] <= hi
        assert set(body["trajectories"]) == {"AV1", "AV2", "CV"}  # CV (validate) is predicted, not fitted
        assert body["nrmse_total"] is not None and body["seed"] == 1
        pred = client.post("/experiments/AV2/predict", headers=h,
                           json={"inputs": {"u_S": [[18.0, 96.0, 0.001], [96.0, 120.0, 0.002]]}, "t_end": 120.0})
        assert pred.status_code == 200, pred.text
        traj = pred.json()["trajectories"]["AV2"]
        assert max(traj["t"]) == 120.0 and len(traj["c_X"]) == len(traj["t"]) == len(traj["c_X_hi"])
        versions = client.get("/model/versions", headers=h).json()["data"][0]["errors"]
        assert versions and versions[-1]["revision"] == rev["revision"]
    env.app.state.engine.dispose()
