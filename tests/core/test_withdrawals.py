"""Sample withdrawals: an analytic case, tight scipy with the integration split at the withdrawals,
sensitivities across the jumps against central differences, and bad input named by field."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from igbt_core.errors import ExperimentError, SpecError
from igbt_core.models import ModelSpec
from igbt_core.simulate import Experiment, SimOptions, prepare, simulate
from igbt_core.simulate.reference import numpy_functions
from igbt_core.simulate.status import STATUS_OK, STATUS_WITHDRAWAL, Status
from igbt_core.study.dataset import experiment_from_body

TIGHT = SimOptions(rtol=1e-10, atol=1e-12)

#: exponential growth in mass form, volume constant between withdrawals: X(t) known in closed form
GROWTH = ModelSpec.from_json({
    "name": "growth_withdrawn",
    "volume": "V",
    "states": [{"name": "X", "unit": "g"}, {"name": "V", "unit": "L"}],
    "parameters": [{"name": "mu", "lower": 0.01, "upper": 2.0}],
    "derivatives": {"X": "mu*X", "V": "0"},
    "outputs": {"c_X": "X/V", "vol": "V", "m_X": "X"},
})

#: Monod fed-batch in mass form with evaporation (V depends on k_ev, so S_V ≠ 0) and a dissolved
#: oxygen % (intensive: a withdrawal leaves it unchanged)
FEDBATCH = ModelSpec.from_json({
    "name": "fedbatch_withdrawn",
    "volume": "V",
    "states": [{"name": "S", "unit": "g"}, {"name": "X", "unit": "g"}, {"name": "V", "unit": "L"},
               {"name": "O", "unit": "%", "intensive": True}],
    "inputs": ["F"],
    "constants": {"S_in": 100.0},
    "parameters": [
        {"name": "mu_max", "lower": 0.05, "upper": 1.0}, {"name": "K_S", "lower": 0.01, "upper": 5.0},
        {"name": "Y_XS", "lower": 0.1, "upper": 1.0}, {"name": "k_ev", "lower": 1e-4, "upper": 0.1},
        {"name": "kLa", "lower": 1.0, "upper": 100.0}, {"name": "q_O", "lower": 0.1, "upper": 50.0},
    ],
    "rates": {"c_S": "S/V", "mu": "mu_max*c_S/(K_S + c_S)"},
    "derivatives": {"S": "-mu*X/Y_XS + F*S_in", "X": "mu*X", "V": "F - k_ev*V",
                    "O": "kLa*(100 - O) - q_O*mu*X/V"},
    "outputs": {"c_S": "S/V", "c_X": "X/V", "vol": "V", "DO": "O", "m_X": "X"},
})
THETA_FB = np.array([0.4, 0.5, 0.5, 0.02, 20.0, 5.0])
W_FB = ((3.0, 0.1), (6.5, 0.15), (9.0, 0.05))


def _fedbatch_experiment(withdrawals=W_FB, t_out=None):
    return Experiment(
        id="fb", initial_state={"S": 10.0, "X": 0.2, "V": 1.0, "O": 100.0}, t_end=12.0,
        t_out=tuple(np.linspace(0.0, 12.0, 49)) if t_out is None else t_out,
        inputs={"F": [[4.0, 12.0, 0.05]]}, withdrawals=withdrawals,
    )


def test_exponential_growth_with_withdrawals_matches_the_closed_form():
    mu, x0, v0 = 0.3, 0.5, 2.0
    w = ((2.0, 0.5), (5.0, 0.3))
    exp = Experiment(id="g", initial_state={"X": x0, "V": v0}, t_end=8.0, t_out=tuple(np.linspace(0, 8, 33)),
                     withdrawals=w)
    res = simulate(GROWTH, np.array([mu]), [exp], sensitivities=True, options=TIGHT)
    assert res.status[0, 0] == STATUS_OK
    t = res.t_out[0]
    keep = np.ones_like(t)  # the fraction of the mass left by the withdrawals before t (at t: before it)
    vol = np.full_like(t, v0)
    v_now = v0
    for tw, vw in w:
        after = t > tw
        keep[after] *= 1.0 - vw / v_now
        vol[after] -= vw
        v_now -= vw
    m_x = x0 * np.exp(mu * t) * keep
    y = res.y[0, 0]
    names = res.output_names
    np.testing.assert_allclose(y[:, names.index("m_X")], m_x, rtol=1e-9)
    np.testing.assert_allclose(y[:, names.index("vol")], vol, rtol=1e-14)
    # the concentration does not see the withdrawals at all
    np.testing.assert_allclose(y[:, names.index("c_X")], x0 / v0 * np.exp(mu * t), rtol=1e-9)
    # ∂X/∂mu = t·X (the factors do not depend on mu)
    np.testing.assert_allclose(res.dy[0, 0, :, names.index("m_X"), 0], t * m_x, rtol=1e-8, atol=1e-12)


#: the same with evaporation V' = −k·V, so V(t⁻) of a withdrawal depends on k and the jump's m·v/V²·S_V term counts
EVAPORATING = ModelSpec.from_json({
    "name": "growth_evaporating",
    "volume": "V",
    "states": [{"name": "X", "unit": "g"}, {"name": "V", "unit": "L"}],
    "parameters": [{"name": "mu", "lower": 0.01, "upper": 2.0}, {"name": "k", "lower": 0.001, "upper": 1.0}],
    "derivatives": {"X": "mu*X", "V": "-k*V"},
    "outputs": {"m_X": "X", "vol": "V"},
})


def _evaporating_closed_form(mu, k, t, x0, v0, withdrawals):
    """(X(t), V(t)) of EVAPORATING in closed form: between withdrawals X grows as e^{mu t}, V decays as e^{−k t}."""
    x, v, t_last = x0, v0, 0.0
    for tw, vw in withdrawals:
        if tw >= t:
            break
        x, v = x * math.exp(mu * (tw - t_last)), v * math.exp(-k * (tw - t_last))
        x, v, t_last = x * (1.0 - vw / v), v - vw, tw
    return x * math.exp(mu * (t - t_last)), v * math.exp(-k * (t - t_last))


def test_sensitivities_across_withdrawals_match_the_closed_form_when_the_volume_depends_on_a_parameter():
    mu, k, x0, v0 = 0.3, 0.1, 0.5, 2.0
    w = ((2.0, 0.5), (5.0, 0.4))
    t = np.linspace(0.0, 8.0, 17)
    exp = Experiment(id="e", initial_state={"X": x0, "V": v0}, t_end=8.0, t_out=tuple(t), withdrawals=w)
    res = simulate(EVAPORATING, np.array([mu, k]), [exp], sensitivities=True, options=TIGHT)
    assert res.status[0, 0] == STATUS_OK
    closed = np.array([_evaporating_closed_form(mu, k, ti, x0, v0, w) for ti in t])
    np.testing.assert_allclose(res.y[0, 0], closed, rtol=1e-9)
    # ∂/∂k of the closed form by central differences (of the formula, not of the integrator)
    h = 1e-6
    up = np.array([_evaporating_closed_form(mu, k + h, ti, x0, v0, w) for ti in t])
    down = np.array([_evaporating_closed_form(mu, k - h, ti, x0, v0, w) for ti in t])
    d_k = (up - down) / (2 * h)
    np.testing.assert_allclose(res.dy[0, 0, :, :, 1], d_k, rtol=1e-6, atol=1e-9)
    # ∂X/∂k ≠ 0 only through the withdrawals (X' = mu·X does not contain k): the jump term at work
    assert np.all(d_k[t <= 2.0, 0] == 0.0) and d_k[-1, 0] < -0.05


def _scipy_split(theta, exp, t_out):
    """States at ``t_out`` by solve_ivp Radau (rtol 1e-10), restarted at every switch and withdrawal,
    the jump applied by hand: V − v, extensive m·(1 − v/V), the intensive O unchanged."""
    system = FEDBATCH.to_symbolic()
    f = numpy_functions(system, theta)
    state = np.array([exp.initial_state[n] for n in system.state_names])
    iv = system.state_names.index("V")
    ext = [i for i, n in enumerate(system.state_names) if n in ("S", "X")]
    cuts = sorted({0.0, 4.0, 12.0, *(t for t, _ in exp.withdrawals)})
    withdrawn = dict(exp.withdrawals)
    out = {}
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        if a in withdrawn:
            frac = withdrawn[a] / state[iv]
            state[ext] *= 1.0 - frac
            state[iv] -= withdrawn[a]
        w = np.array([0.05 if a >= 4.0 else 0.0, 100.0])
        inside = [t for t in t_out if a < t <= b]
        sol = solve_ivp(lambda _t, x, w=w: f["f"](x, w).ravel(), (a, b), state, method="Radau", rtol=1e-10,
                        atol=1e-12, jac=lambda _t, x, w=w: f["fx"](x, w), t_eval=np.unique(inside + [b]))
        assert sol.status == 0
        for k, t in enumerate(sol.t):
            out[float(t)] = sol.y[:, k].copy()
        state = sol.y[:, -1].copy()
    out[0.0] = np.array([exp.initial_state[n] for n in system.state_names])
    return np.array([out[float(t)] for t in t_out])


def test_fedbatch_with_withdrawals_matches_scipy_radau_split_at_the_withdrawals():
    exp = _fedbatch_experiment()
    res = simulate(FEDBATCH, THETA_FB, [exp], options=TIGHT)
    assert res.status[0, 0] == STATUS_OK
    ref = _scipy_split(THETA_FB, exp, list(exp.t_out))
    np.testing.assert_allclose(res.x[0, 0], ref, rtol=1e-7, atol=1e-9)
    # the withdrawals did something: the volume fell by their sum on top of feed and evaporation
    no_w = simulate(FEDBATCH, THETA_FB, [_fedbatch_experiment(withdrawals=())], options=TIGHT)
    iv = res.state_names.index("V")
    assert no_w.x[0, 0, -1, iv] - res.x[0, 0, -1, iv] > 0.25


def test_concentrations_and_intensive_states_are_unchanged_across_a_withdrawal():
    tw = 6.5
    eps = 1e-9
    exp = _fedbatch_experiment(t_out=(tw - eps, tw, tw + eps))
    res = simulate(FEDBATCH, THETA_FB, [exp], options=TIGHT)
    y, x, names, states = res.y[0, 0], res.x[0, 0], res.output_names, res.state_names
    before, at, after = x[0], x[1], x[2]
    np.testing.assert_allclose(at, before, rtol=1e-7)  # an output at the withdrawal time is before it
    iv = states.index("V")
    np.testing.assert_allclose(after[iv], at[iv] - 0.15, rtol=1e-7)
    keep = 1.0 - 0.15 / at[iv]
    for m in ("S", "X"):
        np.testing.assert_allclose(after[states.index(m)], keep * at[states.index(m)], rtol=1e-7)
    np.testing.assert_allclose(after[states.index("O")], at[states.index("O")], rtol=1e-7)
    for c in ("c_S", "c_X", "DO"):
        np.testing.assert_allclose(y[2, names.index(c)], y[1, names.index(c)], rtol=1e-6)


def test_sensitivities_across_withdrawals_match_central_differences():
    exp = _fedbatch_experiment()
    prepared = prepare(FEDBATCH, [exp])
    res = simulate(FEDBATCH, THETA_FB, prepared, sensitivities=True, options=TIGHT)
    assert res.status[0, 0] == STATUS_OK
    for j in range(THETA_FB.size):
        h = 1e-5 * THETA_FB[j]
        up, down = THETA_FB.copy(), THETA_FB.copy()
        up[j] += h
        down[j] -= h
        fd_res = simulate(FEDBATCH, np.stack([up, down]), prepared, options=TIGHT)
        fd = (fd_res.y[0, 0] - fd_res.y[1, 0]) / (2 * h)
        # per output: relative to the largest sensitivity, or to the output's size over θ_j when it is ~0
        scale = np.maximum(np.abs(fd).max(axis=0), 1e-3 * np.abs(res.y[0, 0]).max(axis=0) / THETA_FB[j])
        err = np.abs(res.dy[0, 0, :, :, j] - fd) / scale
        assert err.max() < 1e-5, (FEDBATCH.parameter_names[j], err.max())
    # S_V ≠ 0 here (evaporation), so the jump's m·v/V²·S_V term is exercised: drop it and differences disagree
    k_ev = FEDBATCH.parameter_names.index("k_ev")
    assert abs(res.dy[0, 0, -1, res.output_names.index("vol"), k_ev]) > 1.0


def test_a_withdrawal_of_the_whole_volume_is_a_status_not_a_crash():
    # 0.95 L is drawn at t = 9; with fast evaporation less than that is left, with slow evaporation more
    exp = _fedbatch_experiment(withdrawals=((9.0, 0.95),))
    slow, fast = THETA_FB.copy(), THETA_FB.copy()
    fast[3] = 0.1  # k_ev: V(9) ≈ 0.70 + feed
    slow[3] = 1e-4  # V(9) ≈ 1.25
    res = simulate(FEDBATCH, np.stack([slow, fast]), [exp, _fedbatch_experiment()], sensitivities=True)
    assert res.status[0, 0] == STATUS_OK
    assert res.status[1, 0] == STATUS_WITHDRAWAL
    assert Status(STATUS_WITHDRAWAL).message.startswith("a sample withdrawal takes")
    assert np.all(res.status[:, 1] == STATUS_OK)
    assert np.all(np.isnan(res.y[1, 0])) and np.all(np.isfinite(res.y[0, 0]))
    assert res.status_reasons()[Status.WITHDRAWAL.message] == 1


def test_withdrawals_need_a_volume_state():
    no_volume = ModelSpec.from_json({**FEDBATCH.to_json(), "name": "no_volume"} | {"volume": None})
    assert no_volume.volume is None and "volume" not in no_volume.to_json()
    with pytest.raises(ExperimentError) as err:
        prepare(no_volume, [_fedbatch_experiment()])
    assert err.value.field == "withdrawals"
    prepare(no_volume, [_fedbatch_experiment(withdrawals=())])  # without withdrawals it is fine


@pytest.mark.parametrize(
    ("withdrawals", "field"),
    [
        ([[3.0, 0.0]], "withdrawals[0]"),
        ([[3.0, -0.1]], "withdrawals[0]"),
        ([[1.0, 0.1], [13.0, 0.1]], "withdrawals[1]"),
        ([[-1.0, 0.1]], "withdrawals[0]"),
        ([[math.nan, 0.1]], "withdrawals[0]"),
        ([[3.0, math.inf]], "withdrawals[0]"),
        ([[3.0]], "withdrawals[0]"),
        ([[3.0, "a"]], "withdrawals[0]"),
        ("3.0", "withdrawals"),
        ([[0.1 * i, 0.001] for i in range(101)], "withdrawals"),
    ],
)
def test_bad_withdrawals_name_the_field(withdrawals, field):
    with pytest.raises(ExperimentError) as err:
        _fedbatch_experiment(withdrawals=withdrawals)
    assert err.value.field == field
    body = _fedbatch_experiment(withdrawals=()).to_json() | {"withdrawals": withdrawals}
    with pytest.raises(ExperimentError) as err:
        experiment_from_body(body, "experiments[2]")
    assert err.value.field == f"experiments[2].{field}"


def test_withdrawals_are_sorted_summed_at_one_time_and_round_trip():
    exp = _fedbatch_experiment(withdrawals=[[6.0, 0.1], [3.0, 0.2], [6.0, 0.05]])
    assert exp.withdrawals == ((3.0, 0.2), (6.0, 0.15000000000000002))
    again = experiment_from_body(exp.to_json())
    assert again.withdrawals == exp.withdrawals
    assert "withdrawals" not in _fedbatch_experiment(withdrawals=()).to_json()


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"volume": "W"}, "volume"),
        ({"volume": 3}, "volume"),
        ({"states": [{"name": "S"}, {"name": "X"}, {"name": "V", "intensive": True}, {"name": "O"}]},
         "states.V.intensive"),
        ({"states": [{"name": "S", "intensive": "yes"}, "X", "V", "O"]}, "states.S.intensive"),
    ],
)
def test_bad_volume_fields_name_the_field(change, field):
    with pytest.raises(SpecError) as err:
        ModelSpec.from_json(FEDBATCH.to_json() | change)
    assert err.value.field == field


def test_the_volume_and_intensive_flags_round_trip_and_reach_the_kernels_layout():
    again = ModelSpec.from_json(FEDBATCH.to_json())
    assert again.volume == "V" and [s.intensive for s in again.states] == [False, False, False, True]
    assert again.kernel_hash() == FEDBATCH.kernel_hash()
    plain = ModelSpec.from_json({k: v for k, v in FEDBATCH.to_json().items() if k != "volume"})
    assert plain.kernel_hash() != FEDBATCH.kernel_hash()
    from igbt_core.simulate.batch import compile_model, withdrawal_layout

    ivol, extensive = withdrawal_layout(compile_model(FEDBATCH))
    assert ivol == 2 and extensive.tolist() == [True, True, False, False]
    assert withdrawal_layout(compile_model(plain))[0] == -1


def test_the_lag_effect_adds_an_intensive_state_to_a_model_with_a_volume():
    from igbt_core.discovery import EFFECTS
    from igbt_core.models import fedbatch

    with_volume = ModelSpec.from_json(fedbatch().to_json() | {"volume": "V"})
    lagged = EFFECTS["lag"].apply(with_volume, "r_X")
    assert lagged.volume == "V"
    assert {s.name: s.intensive for s in lagged.states} == {"m_S": False, "m_X": False, "m_P": False, "V": False,
                                                          "a_X": True}
    plain = EFFECTS["lag"].apply(fedbatch(), "r_X")  # without a volume nothing changes in the model's JSON
    assert not any(s.intensive for s in plain.states) and "intensive" not in str(plain.to_json())
