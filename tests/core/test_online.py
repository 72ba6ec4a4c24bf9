"""Online re-identification: cached re-ranking, warm updates, state persistence."""

import numpy as np

from igbt_core import casestudy as cs
from igbt_core.online import OnlineState, StudyConfig, predict, reidentify
from igbt_core.problem import Measurement


def _stream(n_times):
    data = cs.load_data("noisy")
    out = []
    for eid in ("AV1", "AV2"):
        d = data[eid]
        for k in range(n_times):
            out += [Measurement(eid, float(d["t"][k]), o, float(d[o][k])) for o in cs.OUTPUTS]
    return out


def test_updates_reuse_the_cache_and_keep_improving():
    cfg = StudyConfig(model=StudyConfig.default().model, noise=StudyConfig.default().noise, n_sim=200, n_ref=3)
    exps = cs.experiments()
    body, state = reidentify(cfg, exps, _stream(4), None)
    assert body["status"] == "ok"
    assert body["n_eval"]["screening_new_simulations"] == 2  # both fit experiments screened once
    state = OnlineState.from_bytes(state.to_bytes())
    body2, state = reidentify(cfg, exps, _stream(8), state)
    assert body2["n_eval"]["screening_new_simulations"] == 0  # re-ranked, not re-simulated
    assert set(body2["parameters"]) == set(cfg.model.parameter_names)
    p = body2["parameters"]["mu_maxX"]
    assert p["ci95"][0] <= p["value"] <= p["ci95"][1]
    assert p["prior_bounds"] == [1e-3, 1.0]
    for eid in ("AV1", "AV2", "CV"):
        traj = body2["trajectories"][eid]
        assert len(traj["t"]) == len(traj["c_X"]) == len(traj["c_X_lo"])
        lo, y, hi = (np.array(traj[k], dtype=float) for k in ("c_X_lo", "c_X", "c_X_hi"))
        assert np.all(lo <= y + 1e-12) and np.all(y <= hi + 1e-12)
    assert set(body2["nrmse"]) == {"AV1", "AV2"}


def test_predict_hypothetical_feed():
    cfg = StudyConfig(model=StudyConfig.default().model, noise=StudyConfig.default().noise, n_sim=100, n_ref=2)
    exps = cs.experiments()
    body, _ = reidentify(cfg, exps, _stream(6), None)
    from dataclasses import replace

    hypothetical = replace(exps[1], inputs={"u_S": [[18.0, 96.0, 0.004]]})
    low = predict(cfg, body, exps[1])
    high = predict(cfg, body, hypothetical)
    # more feed → more substrate late in the run
    assert high["c_S"][-1] > low["c_S"][-1]


def test_no_data_is_insufficient_not_an_error():
    cfg = StudyConfig.default()
    body, state = reidentify(cfg, cs.experiments(), [], None)
    assert body["status"] == "insufficient_data"
    assert state.cache is None
