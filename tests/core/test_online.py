"""Online re-identification: cached re-ranking, warm updates, state persistence."""

import numpy as np

from igbt_core.estimation.online import OnlineState, StudyConfig, predict, reidentify
from igbt_core.estimation.problem import Measurement
from igbt_core.study import casestudy as cs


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


def _time_ordered_points():
    data = cs.load_data("noisy")
    pts = sorted((float(t), e, i) for e in ("AV1", "AV2") for i, t in enumerate(data[e]["t"]))
    return [[Measurement(e, t, o, float(data[e][o][i])) for o in cs.OUTPUTS] for t, e, i in pts]


def test_scheduled_exploration_gives_the_same_estimates_for_less_work():
    """Streaming the case study point by point: exploring only when it may matter (first updates,
    χ² rise, every 4th update) follows the same objective as exploring at every update."""
    base = StudyConfig(model=StudyConfig.default().model, noise=StudyConfig.default().noise, n_sim=300, n_ref=3)
    exps = cs.experiments()
    out = {}
    for every in (1, 4):
        cfg = StudyConfig(**{**base.__dict__, "explore_every": every})
        state, meas, phis, runs, reasons = None, [], [], 0, []
        for group in _time_ordered_points()[:24]:
            meas += group
            body, state = reidentify(cfg, exps, meas, state)
            phis.append(body["objective"])
            runs += body["starts"]
            reasons.append(body["exploration"]["reason"])
        out[every] = (np.array(phis), runs, reasons)
    (phi1, runs1, _), (phi4, runs4, reasons4) = out[1], out[4]
    np.testing.assert_allclose(phi4, phi1, rtol=1e-5)
    assert runs4 < 0.75 * runs1
    assert any("consistent with the estimate" in r for r in reasons4)
    assert all(r.startswith("one of the first") or r.startswith("cold") for r in reasons4[:5])


class _Run:
    def __init__(self, phi, status="`ftol` termination condition is satisfied."):
        self.phi, self.status = phi, status


def test_exploration_decision_rules():
    from igbt_core.estimation.online import WARMUP_UPDATES, _explore

    cfg = StudyConfig(model=StudyConfig.default().model, noise=StudyConfig.default().noise, explore_every=4)
    st = OnlineState(model_key="k", updates=WARMUP_UPDATES + 1, meta={"last_fit": {"objective": 50.0,
                                                                                 "n_measurements": 30}})
    limit = 3 + 3 * np.sqrt(6)  # m = 3 new residuals
    assert _explore(cfg, st, _Run(50.0 + limit - 0.01), 33, 0)[0] is False
    ran, why = _explore(cfg, st, _Run(50.0 + limit + 0.01), 33, 0)
    assert ran and "disagree" in why
    ran, why = _explore(cfg, st, _Run(51.0), 33, 2)
    assert ran and why.startswith("new simulations")
    assert _explore(cfg, st, _Run(51.0, "The maximum number of function evaluations is exceeded."), 33, 0)[0]
    assert _explore(cfg, st, _Run(float("inf")), 33, 0)[0]
    periodic = OnlineState(model_key="k", updates=8, meta=st.meta)
    assert _explore(cfg, periodic, _Run(51.0), 33, 0) == (True, "every 4th update")
    early = OnlineState(model_key="k", updates=1, meta=st.meta)
    assert _explore(cfg, early, _Run(51.0), 33, 0)[0]
    assert _explore(StudyConfig(**{**cfg.__dict__, "explore_every": 1}), st, _Run(51.0), 33, 0)[0]
    assert _explore(cfg, OnlineState(model_key="k", updates=9), _Run(51.0), 33, 0)[0]  # nothing to compare with
