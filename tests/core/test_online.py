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
    assert body.status == "ok"
    assert body.n_eval.screening_new_simulations == 2  # both fit experiments screened once
    state = OnlineState.from_bytes(state.to_bytes())
    body2, state = reidentify(cfg, exps, _stream(8), state)
    assert body2.n_eval.screening_new_simulations == 0  # re-ranked, not re-simulated
    assert set(body2.parameters) == set(cfg.model.parameter_names)
    p = body2.parameters["mu_maxX"]
    assert p.ci95[0] <= p.value <= p.ci95[1]
    assert list(p.prior_bounds) == [1e-3, 1.0]
    for eid in ("AV1", "AV2", "CV"):
        traj = body2.trajectories[eid]
        assert len(traj.t) == len(traj.outputs["c_X"].y) == len(traj.outputs["c_X"].lo)
        band = traj.outputs["c_X"]
        lo, y, hi = band.lo, band.y, band.hi
        assert np.all(lo <= y + 1e-12) and np.all(y <= hi + 1e-12)
    assert set(body2.nrmse) == {"AV1", "AV2"}
    assert body2.state_rebuilt is None


def test_predict_hypothetical_feed():
    cfg = StudyConfig(model=StudyConfig.default().model, noise=StudyConfig.default().noise, n_sim=100, n_ref=2)
    exps = cs.experiments()
    body, _ = reidentify(cfg, exps, _stream(6), None)
    from dataclasses import replace

    hypothetical = replace(exps[1], inputs={"u_S": [[18.0, 96.0, 0.004]]})
    values = {n: p.value for n, p in body.parameters.items()}
    low = predict(cfg, values, body.covariance_log10, exps[1])
    high = predict(cfg, values, body.covariance_log10, hypothetical)
    # more feed → more substrate late in the run
    assert high.outputs["c_S"].y[-1] > low.outputs["c_S"].y[-1]


def test_no_data_is_insufficient_not_an_error():
    cfg = StudyConfig.default()
    body, state = reidentify(cfg, cs.experiments(), [], None)
    assert body.status == "insufficient_data"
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
            phis.append(body.objective)
            runs += body.starts
            reasons.append(body.exploration.reason)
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


# ---------------------------------------------------------------------------------- stored state
def _small_config(**kw):
    base = StudyConfig.default()
    return StudyConfig(model=base.model, noise=base.noise, n_sim=60, n_ref=2, **kw)


def _v1_bytes(state):
    """A state as the format-version-1 code wrote it: a pickled dict, the cache nested as pickle bytes."""
    import pickle

    c = state.cache
    cache = pickle.dumps({"version": 1, "model_key": c.model_key, "samples": c.samples, "seed": c.seed,
                          "grids": c.grids, "y": c.y, "status": c.status, "signatures": c.signatures,
                          "simulations": c.simulations}, protocol=pickle.HIGHEST_PROTOCOL)
    return pickle.dumps({"version": 1, "model_key": state.model_key, "cache": cache, "m_id": state.m_id,
                         "m_id_assumption": state.m_id_assumption, "previous_x": state.previous_x,
                         "updates": state.updates, "meta": state.meta}, protocol=pickle.HIGHEST_PROTOCOL)


def _assert_same_state(a, b):
    assert (a.model_key, a.m_id_assumption, a.updates, a.meta) == (b.model_key, b.m_id_assumption, b.updates, b.meta)
    np.testing.assert_array_equal(a.m_id, b.m_id)
    assert a.m_id.dtype == b.m_id.dtype
    np.testing.assert_array_equal(a.previous_x, b.previous_x)
    ca, cb = a.cache, b.cache
    assert (ca.model_key, ca.seed, ca.simulations, ca.signatures) == (cb.model_key, cb.seed, cb.simulations,
                                                                      cb.signatures)
    np.testing.assert_array_equal(ca.samples, cb.samples)
    for key in ca.grids:
        for part in ("grids", "y", "status"):
            x, y = getattr(ca, part)[key], getattr(cb, part)[key]
            np.testing.assert_array_equal(x, y)
            assert x.dtype == y.dtype


def test_state_bytes_are_an_npz_without_pickles_and_round_trip_exactly():
    import io
    import json

    _, state = reidentify(_small_config(), cs.experiments(), _stream(3), None)
    data = state.to_bytes()
    with np.load(io.BytesIO(data), allow_pickle=False) as z:  # no member needs pickle
        header = json.loads(bytes(z["__header__"]).decode())
        assert all(z[k].dtype != object for k in z.files)
    assert (header["format"], header["format_version"]) == ("igbt-online-state", 2)
    _assert_same_state(OnlineState.from_bytes(data), state)
    from igbt_core.estimation.screening import ScreeningCache

    alone = ScreeningCache.from_bytes(state.cache.to_bytes())
    np.testing.assert_array_equal(alone.y["AV1"], state.cache.y["AV1"])


def test_a_version_1_state_is_migrated_and_continues_with_the_same_numbers():
    cfg, exps = _small_config(), cs.experiments()
    _, state = reidentify(cfg, exps, _stream(3), None)
    migrated = OnlineState.from_bytes(_v1_bytes(state))
    _assert_same_state(migrated, state)
    current = OnlineState.from_bytes(state.to_bytes())
    a, _ = reidentify(cfg, exps, _stream(4), migrated)
    b, _ = reidentify(cfg, exps, _stream(4), current)
    assert a.state_rebuilt is None and a.n_eval.screening_new_simulations == 0  # the cache was kept
    assert a.objective == b.objective
    assert [p.value for p in a.parameters.values()] == [p.value for p in b.parameters.values()]


def _with_header(data, **changes):
    import io
    import json

    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        members = {k: z[k] for k in z.files}
    header = json.loads(bytes(members["__header__"]).decode()) | changes
    members["__header__"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **members)
    return buf.getvalue()


def test_an_unreadable_state_is_rebuilt_and_the_estimate_says_why():
    import pickle

    from igbt_core.estimation.state_format import StateFormatError

    cfg, exps = _small_config(), cs.experiments()
    _, good = reidentify(cfg, exps, _stream(2), None)
    newer = _with_header(good.to_bytes(), format_version=9)
    foreign = pickle.dumps({"version": 1, "model_key": good.model_key, "cache": None, "m_id": None,
                            "m_id_assumption": "", "previous_x": None, "updates": 1,
                            "meta": {"x": pickle.loads(pickle.dumps(Measurement("AV1", 0.0, "c_X", 1.0)))}})
    for data, words in ((b"\x00 not a state", "neither format version"), (newer, "format version 9"),
                        (good.to_bytes()[:200], "unreadable"), (foreign, "is not allowed")):
        try:
            OnlineState.from_bytes(data)
        except StateFormatError as exc:
            assert words in str(exc)
        else:
            raise AssertionError(f"{data[:20]!r} was read")
        placeholder = OnlineState.load(data)
        assert placeholder is not None and words in placeholder.rebuild_reason
    est, state = reidentify(cfg, exps, _stream(3), OnlineState.load(b"\x00 not a state"))
    assert est.state_rebuilt is not None and "could not be read" in est.state_rebuilt.reason
    assert est.n_eval.screening_new_simulations == 2 and state.updates == 1  # screened afresh
    assert OnlineState.load(None) is None and OnlineState.load(b"") is None
    est2, _ = reidentify(cfg, exps, _stream(3), OnlineState(model_key="another model"))
    assert "another model" in est2.state_rebuilt.reason


def test_parameters_follow_the_one_practical_identifiability_rule():
    from igbt_core.identifiability.practical import RSE_THRESHOLD

    est, _ = reidentify(_small_config(), cs.experiments(), _stream(6), None)
    sd = np.sqrt(np.diag(est.covariance_log10))
    for j, p in enumerate(est.parameters.values()):
        assert p.log10_sd == sd[j]
        assert p.practically_identifiable == bool(np.log(10.0) * sd[j] < RSE_THRESHOLD)
        assert p.prior_bounds[0] <= p.ci95[0] <= p.value <= p.ci95[1] <= p.prior_bounds[1]
    assert est.m_id is not None and est.m_id.matrix.shape == (3, 8)
    assert est.degrees_of_freedom == est.n_measurements - 8


def test_predict_names_the_unusable_input():
    from igbt_core.estimation.online import PredictionInputError

    cfg, exps = _small_config(), cs.experiments()
    values = {n: 0.1 for n in cfg.model.parameter_names}
    for bad, field in (({**values, "K_SX": None}, "parameters.K_SX"), ({**values, "mu_maxX": -1.0},
                                                                        "parameters.mu_maxX")):
        try:
            predict(cfg, bad, None, exps[0])
        except PredictionInputError as exc:
            assert exc.field == field
        else:
            raise AssertionError("accepted")
    try:
        predict(cfg, values, np.eye(3), exps[0])
    except PredictionInputError as exc:
        assert exc.field == "covariance_log10"
    traj = predict(cfg, values, None, exps[0], t_grid=[2.0, 1.0, 3.0])
    assert list(traj.t) == [1.0, 2.0, 3.0] and np.isnan(traj.outputs["c_X"].lo).all()
