"""The method end to end: residual Jacobian, eq 6, screening cache, budgets, determinism."""

import numpy as np
import pytest

from igbt_core.estimation.methods import identify, preset
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Measurement, Problem, measurements_from_tables
from igbt_core.estimation.sampling import latin_hypercube_log10
from igbt_core.estimation.screening import ScreeningCache
from igbt_core.models import fedbatch
from igbt_core.simulate import SimOptions, compile_model
from igbt_core.study import casestudy as cs

THETA = cs.case_study().pseudo_true_paper


def _problem(exps=("AV1", "AV2"), options=None, data=None):
    data = data or cs.load_data("noisy")
    meas = measurements_from_tables({k: v for k, v in data.items() if k in exps})
    return Problem(fedbatch(), cs.experiments(), meas, NoiseModel.case_study(), options=options or SimOptions())


def test_residual_jacobian_matches_finite_differences():
    prob = _problem(options=SimOptions(rtol=1e-10, atol=1e-12))
    x = np.log10(THETA)
    r, J = prob.residuals_and_jacobian(x)
    assert r.shape == (prob.n_measurements,) and J.shape == (prob.n_measurements, 8)
    for j in range(8):
        h = 1e-5
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        rp = prob.residuals_from(prob.simulate(10**xp).y)[0]
        rm = prob.residuals_from(prob.simulate(10**xm).y)[0]
        np.testing.assert_allclose(J[:, j], (rp - rm) / (2 * h), rtol=1e-4, atol=1e-5)


def test_gradient_sign_eq6():
    """∇Φ = −2 Σ (y^M − y)ᵀ C⁻¹ ∂y/∂θ: compare with a central difference of Φ itself."""
    prob = _problem(options=SimOptions(rtol=1e-10, atol=1e-12))
    x = np.log10(THETA)
    phi, g = prob.gradient(x)
    assert phi == pytest.approx(prob.objective(x), rel=1e-10)
    for j in range(8):
        h = 1e-5
        e = np.zeros(8)
        e[j] = h
        fd = (prob.objective(x + e) - prob.objective(x - e)) / (2 * h)
        assert g[j] == pytest.approx(fd, rel=1e-4, abs=1e-4)


def test_missing_and_multirate_measurements():
    data = cs.load_data("noisy")
    meas = [Measurement("AV1", float(t), "c_X", float(v)) for t, v in zip(data["AV1"]["t"], data["AV1"]["c_X"])]
    meas += [Measurement("AV1", 4.5, "c_S", 20.0, sigma=0.5)]  # an extra time, another output, own σ
    prob = Problem(fedbatch(), cs.experiments(), meas, NoiseModel.case_study())
    assert prob.n_measurements == 17
    assert 4.5 in prob.fit_experiments[0].t_out
    assert prob.sigma[-1] == 0.5 or 0.5 in prob.sigma
    phi, phi_out = prob.objectives_from(prob.simulate(THETA).y)
    assert phi_out[0, 2] == 0.0  # no c_P data
    assert phi[0] == pytest.approx(phi_out[0].sum())
    with pytest.raises(ValueError, match=r"measurements\[0\].output"):
        Problem(fedbatch(), cs.experiments(), [Measurement("AV1", 1.0, "c_Q", 1.0)], NoiseModel.case_study())
    with pytest.raises(ValueError, match=r"measurements\[0\].experiment_id"):
        Problem(fedbatch(), cs.experiments(), [Measurement("XX", 1.0, "c_S", 1.0)], NoiseModel.case_study())


def test_screening_cache_rerank_equals_fresh_screening():
    """Ranking cached trajectories on grown data equals simulating the grown problem afresh."""
    data = cs.load_data("noisy")
    half = {k: {c: v[: len(v) // 2] for c, v in data[k].items()} for k in ("AV1", "AV2")}
    full = {k: data[k] for k in ("AV1", "AV2")}
    model = compile_model(fedbatch())
    samples = latin_hypercube_log10(64, cs.case_study().lower, cs.case_study().upper, np.random.default_rng(4))
    exps = [e for e in cs.experiments() if e.role == "fit"]
    cache = ScreeningCache.build(model, exps, samples, constants={"c_S_in": 200.0})
    sims = cache.simulations
    p_half = Problem(fedbatch(), cs.experiments(), measurements_from_tables(half), NoiseModel.case_study())
    p_full = Problem(fedbatch(), cs.experiments(), measurements_from_tables(full), NoiseModel.case_study())
    cache.rank(p_half)
    ranked = cache.rank(p_full)
    assert cache.simulations == sims  # no new simulation
    fresh_phi, fresh_out = p_full.objectives_from(p_full.simulate(samples).y)
    ok = np.isfinite(fresh_phi)
    np.testing.assert_allclose(ranked.phi[ok], fresh_phi[ok], rtol=1e-9)
    np.testing.assert_allclose(ranked.phi_out[ok], fresh_out[ok], rtol=1e-9)
    assert not ranked.interpolated


def test_changed_input_resimulates_only_that_experiment():
    from dataclasses import replace

    model = compile_model(fedbatch())
    samples = latin_hypercube_log10(16, cs.case_study().lower, cs.case_study().upper, np.random.default_rng(1))
    av1, av2 = [e for e in cs.experiments() if e.role == "fit"]
    cache = ScreeningCache.build(model, [av1, av2], samples, constants={"c_S_in": 200.0})
    y_av1 = cache.y["AV1"].copy()
    assert not cache.update_experiment(model, av1, constants={"c_S_in": 200.0})
    changed = replace(av2, inputs={"u_S": [[18.0, 60.0, 0.001], [60.0, 96.0, 0.002]]})
    assert cache.update_experiment(model, changed, constants={"c_S_in": 200.0})
    assert cache.simulations == 3 * 16
    np.testing.assert_array_equal(cache.y["AV1"], y_av1)
    restored = ScreeningCache.from_bytes(cache.to_bytes())
    np.testing.assert_array_equal(restored.y["AV2"], cache.y["AV2"])


@pytest.mark.parametrize("name", ["M2", "M4", "M6"])
def test_ga_presets_reproduce_their_budgets(name):
    prob = _problem()
    cfg = preset(name, n_sim=100, n_pop=12, n_gen=5, max_nfev=20)
    res = identify(prob, cfg, np.random.default_rng(0), m_id=cs.case_study().m_id_table3)
    assert res.n_eval_screening == (0 if name == "M2" else 100)
    # N_GA = N_pop · N_gen (eq 22), then at most max_nfev local evaluations
    assert 12 * 5 <= res.n_eval_refinement <= 12 * 5 + 20
    assert res.n_eval == res.n_eval_screening + res.n_eval_refinement


@pytest.mark.parametrize("name", ["M1", "M3", "M5"])
def test_multistart_presets_and_matched_budget(name):
    prob = _problem()
    cfg = preset(name, n_sim=100, n_ref=3, max_nfev=15)
    res = identify(prob, cfg, np.random.default_rng(0), m_id=cs.case_study().m_id_table3)
    assert len(res.refinement.runs) == 3
    assert res.n_eval_refinement == sum(r.n_eval for r in res.refinement.runs) <= 45
    capped = identify(
        prob, preset(name, n_sim=100, n_ref=10, budget=160), np.random.default_rng(0), m_id=cs.case_study().m_id_table3
    )
    assert capped.n_eval <= 160
    if name != "M1":
        assert capped.box is not None and np.all(capped.box.lower >= prob.prior_lower)


def test_same_seed_same_result_and_history_monotone():
    prob = _problem()
    cfg = preset("M5", n_sim=150, n_ref=3, max_nfev=30)
    a = identify(prob, cfg, np.random.default_rng(11), m_id=cs.case_study().m_id_table3)
    b = identify(prob, cfg, np.random.default_rng(11), m_id=cs.case_study().m_id_table3)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.objective == b.objective and a.n_eval == b.n_eval
    best = [phi for _, phi in a.history]
    assert all(x >= y for x, y in zip(best, best[1:]))
    c = identify(prob, cfg, np.random.default_rng(12), m_id=cs.case_study().m_id_table3)
    assert not np.array_equal(a.box.lower, c.box.lower)


def test_gradient_solver_reaches_least_squares_optimum():
    prob = _problem()
    from igbt_core.estimation.refinement import Tracker, local_refine

    lo, hi = prob.log10_bounds()
    x0 = np.log10(THETA)
    ls = local_refine(prob, x0, lo, hi, Tracker(), solver="least_squares", max_nfev=200)
    gr = local_refine(prob, x0, lo, hi, Tracker(), solver="gradient", max_nfev=400)
    assert gr.phi == pytest.approx(ls.phi, rel=2e-3)
