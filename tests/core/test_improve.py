"""Finding the missing effect: the case study's hidden Haldane term and scenarios with other hidden effects.

Every scenario simulates a plant (the candidate model plus one effect from the library, or no
effect for the control), adds Table II noise with an explicit seed, fits the candidate model with
igbt's M5 and ranks all applicable effects. Real numerics throughout.
"""

import json

import numba
import numpy as np
import pytest

from igbt_core.discovery import (
    EFFECTS,
    RefitBudget,
    analyse_improvements,
    custom_effect,
    error_summary,
    fit_and_report,
    improvement_report,
    problem_for,
)
from igbt_core.estimation.methods import identify, preset
from igbt_core.estimation.metrics import nrmse_table, nrmse_total
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Measurement, Problem, measurements_from_tables
from igbt_core.identifiability import structural_identifiability
from igbt_core.models import fedbatch, fedbatch_haldane
from igbt_core.simulate import Experiment, simulate
from igbt_core.simulate.initial_states import extend_experiments
from igbt_core.study.casestudy import case_study, experiments, load_data
from service.diagnoses import improvement_json

PLANT = dict(Y_SX=5.0, mu_maxX=0.2, K_SX=6.0, K_PX=0.1, Y_SP=1.0, mu_maxP=0.01, k_m=1.0, k_i=0.5)
#: scenarios refit baseline and candidates alike with one LHS start fewer than the default (test time)
LIGHT = RefitBudget(n_starts=2, max_nfev=60)


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(old)


def _exp(id, c_S, c_X, t_end, dt, feed=None, role="fit"):
    return Experiment(
        id,
        {"c_S": c_S, "c_X": c_X, "c_P": 0.0, "V": 1.0},
        t_end,
        tuple(np.arange(dt, t_end + 1e-9, dt)),
        inputs={"u_S": feed} if feed else {},
        role=role,
    )


def _scenario(plant, values, exps, seed):
    """Noisy data of ``plant`` at ``values`` (Table II noise, seeded) and the candidate model's M5 fit."""
    theta = np.array([values[n] for n in plant.parameter_names])
    res = simulate(plant, theta, extend_experiments(plant, exps))
    assert res.feasible.all()
    rng = np.random.default_rng(seed)
    meas = []
    for e, exp in enumerate(exps):
        tr = res.trajectory(0, e)
        noisy = NoiseModel.case_study().sample({o: tr[o] for o in ("c_S", "c_X", "c_P")}, rng)
        meas += [Measurement(exp.id, float(t), o, float(v)) for o, vals in noisy.items() for t, v in zip(tr["t"], vals)]
    problem = Problem(fedbatch(), exps, meas, NoiseModel.case_study())
    m_id = structural_identifiability(problem.model.to_symbolic()).m_id
    fit = identify(problem, preset("M5", n_sim=300, n_ref=5), np.random.default_rng(seed), m_id=m_id)
    return problem, fit.x


def _top(result, k=3):
    return [(c.effect, c.target) for c in result.ranking.candidates[:k]]


# --------------------------------------------------------------------------------------------- case study


@pytest.fixture(scope="module")
def case():
    data = load_data("noisy")
    problem = Problem(fedbatch(), experiments(), measurements_from_tables(data), NoiseModel.case_study())
    m_id = structural_identifiability(problem.model.to_symbolic()).m_id
    fit = identify(problem, preset("M5", n_sim=300, n_ref=5), np.random.default_rng(1), m_id=m_id)
    return problem, fit.x, analyse_improvements(problem, fit.x, rng=np.random.default_rng(2))


def test_case_study_haldane_on_growth_ranks_first(case):
    problem, _, result = case
    assert not result.diagnosis.adequate
    best = result.ranking.candidates[0]
    assert (best.effect, best.target) == ("haldane", "r_X") and best.significant and best.nested
    assert best.evidence.delta_bic < -20 and best.evidence.lr_p_value < 1e-6
    assert best.evidence.validation == "confirmed" and best.evidence.validation_delta_objective < -100  # CV confirms it
    assert best.removes  # the c_S bias of AV1 disappears
    assert result.ranking.runner_up is not None and result.ranking.runner_up.margin_bic > 10  # not a close call
    assert result.ranking.verdict == "effect_found" and result.ranking.best is best
    k_i = best.new_parameters["K_ISX"]
    assert 0.1 < k_i.value < 1e5 and not k_i.at_bound and k_i.identifiable_from
    assert {c.effect for c in result.ranking.candidates if not c.nested} == {"contois"}
    assert all(c.evidence.lr_p_value is None for c in result.ranking.candidates if not c.nested)
    assert len(result.ranking.candidates) == sum(len(e.targets(problem.model)) for e in EFFECTS.values())


def test_case_study_error_falls_toward_the_plant_noise_floor(case):
    """NRMSE_total over AV1, AV2, CV (eq 24): candidate fit → with Haldane → the plant with true parameters."""
    problem, _, result = case
    data = load_data("noisy")
    exps = experiments()
    meas = {e.id: {o: data[e.id][o] for o in ("c_S", "c_X", "c_P")} for e in exps}

    def total(spec, theta):
        res = simulate(spec, theta, extend_experiments(spec, exps))
        pred = {e.id: {o: res.trajectory(0, e.id)[o] for o in ("c_S", "c_X", "c_P")} for e in exps}
        return nrmse_total(nrmse_table(pred, meas))

    floor = total(fedbatch_haldane(), case_study().plant_params)
    before = total(problem.model, 10.0**result.baseline.x)
    best = result.ranking.candidates[0]
    after = total(best.spec, 10.0**best.fit.x)
    assert before == pytest.approx(result.diagnosis.nrmse_total) and after == pytest.approx(best.evidence.nrmse_total)
    assert after < before
    assert after - floor < 0.25 * (before - floor), (before, after, floor)  # ≥ 75 % of the gap closed


def test_report_is_the_json_contract(case):
    problem, x, _ = case
    report = improvement_json(
        improvement_report(
            problem, x, rng=np.random.default_rng(2), effects=["haldane", "death"], budget=RefitBudget(n_starts=1)
        )
    )
    json.dumps(report)
    assert {"adequate", "summary", "failures", "candidates", "verdict", "recommendation", "baseline"} <= set(report)
    first = report["candidates"][0]
    assert {
        "effect",
        "target",
        "delta_objective",
        "lr_p_value",
        "delta_aic",
        "delta_bic",
        "validation_nrmse_change",
        "new_parameters",
        "nested",
        "removes",
    } <= set(first)
    assert first["effect"] == "haldane" and set(first["new_parameters"]["K_ISX"]) >= {"value", "ci95"}
    assert report["verdict"] == "effect_found" and report["recommendation"].startswith("Add Haldane")


def test_error_history_and_the_cli_entry_point(case):
    problem, x, result = case
    best = result.ranking.candidates[0]
    before = error_summary(problem, result.baseline.x)
    after = error_summary(problem_for(best.spec, problem), best.fit.x)
    assert list(before.effects) == [] and list(after.effects) == ["haldane(r_X)"]
    assert after.objective < before.objective - 30 and after.bic < before.bic
    assert after.nrmse_total < before.nrmse_total and after.adequate and not before.adequate
    data = load_data("noisy")
    fitted = fit_and_report(
        fedbatch(),
        experiments(),
        measurements_from_tables(data),
        NoiseModel.case_study(),
        rng=np.random.default_rng(4),
        x_log10=x,
        effects=["lag"],
        budget=RefitBudget(n_starts=1),
    )
    report = improvement_json(fitted)
    assert report["estimate"] == {"method": "given"} and report["candidates"][0]["effect"] == "lag"
    json.dumps(report)


# --------------------------------------------------------------------------------------------- hidden effects


def test_hidden_death_is_found_and_a_custom_term_equals_it():
    plant = EFFECTS["death"].apply(fedbatch(), "m_X")
    exps = [
        _exp("B1", 20, 1, 48, 3),
        _exp("F1", 5, 1, 60, 4, [[6, 60, 0.004]]),
        _exp("V1", 15, 2, 50, 5, [[10, 30, 0.01]], "validate"),
    ]
    problem, x = _scenario(plant, {**PLANT, "k_d": 0.01}, exps, seed=1)
    result = analyse_improvements(problem, x, rng=np.random.default_rng(101), budget=LIGHT)
    assert _top(result, 1) == [("death", "m_X")] and result.ranking.candidates[0].significant
    assert result.ranking.candidates[0].new_parameters["k_d"].value == pytest.approx(0.01, rel=0.3)
    assert result.ranking.candidates[1].evidence.delta_bic - result.ranking.candidates[0].evidence.delta_bic > 10
    mine = custom_effect("m_X", "-k_x*m_X", {"k_x": {"lower": 1e-6, "upper": 1.0, "nominal": 1e-6}})
    custom = analyse_improvements(
        problem, x, rng=np.random.default_rng(101), effects=[mine, "haldane"], budget=RefitBudget(n_starts=1)
    )
    top = custom.ranking.candidates[0]
    assert top.effect == "custom" and top.nested and top.significant
    assert top.evidence.delta_objective == pytest.approx(result.ranking.candidates[0].evidence.delta_objective, abs=0.5)


def test_hidden_maintenance_under_substrate_limitation_is_the_pair_maintenance_or_death():
    """Substrate-limited fed-batches: maintenance and death are nearly interchangeable (k_d ≈ m_s/Y_SX)."""
    plant = EFFECTS["maintenance"].apply(fedbatch(), "m_S")
    exps = [
        _exp("F1", 2, 2, 100, 5, [[0, 100, 0.003]]),
        _exp("F2", 2, 1, 100, 5, [[0, 100, 0.002]]),
        _exp("V1", 2, 3, 80, 5, [[0, 80, 0.004]], "validate"),
    ]
    problem, x = _scenario(plant, {**PLANT, "m_s": 0.05}, exps, seed=1)
    result = analyse_improvements(problem, x, rng=np.random.default_rng(101), budget=LIGHT)
    assert set(_top(result, 2)) == {("maintenance", "m_S"), ("death", "m_X")}
    assert result.ranking.candidates[0].effect == "maintenance" and result.ranking.candidates[0].significant
    k_d = result.ranking.candidates[1].new_parameters["k_d"].value
    m_s = result.ranking.candidates[0].new_parameters["m_s"].value
    assert k_d == pytest.approx(m_s / 5.0, rel=0.5)  # k_d ≈ m_s/Y_SX
    runner = result.ranking.runner_up
    assert runner.near_equivalent and runner.margin_bic < 10
    disc = runner.discrimination
    assert disc.current.max_difference_sigma < 2
    assert "maintenance:m_S vs death:m_X" in disc.text  # points to the discrimination design of the pair
    assert "starvation" in disc.hint and "near-equivalent" in result.ranking.candidates[0].notes[-1]


def test_hidden_contois_kinetics_is_found_by_information_criteria():
    plant = EFFECTS["contois"].apply(fedbatch(), "r_X")
    exps = [
        _exp("B1", 25, 0.5, 48, 3),
        _exp("B2", 25, 6, 48, 3),
        _exp("F1", 5, 2, 60, 4, [[5, 60, 0.004]]),
        _exp("V1", 15, 3, 48, 4, [[10, 40, 0.005]], "validate"),
    ]
    problem, x = _scenario(plant, {**PLANT, "K_CX": 1.0}, exps, seed=1)
    result = analyse_improvements(problem, x, rng=np.random.default_rng(101), budget=LIGHT)
    best = result.ranking.candidates[0]
    assert (best.effect, best.target) == ("contois", "r_X") and best.significant
    assert not best.nested and best.evidence.lr_p_value is None and best.evidence.delta_parameters == 0
    assert best.evidence.delta_aic == best.evidence.delta_bic == best.evidence.delta_objective < -20
    assert best.new_parameters["K_CX"].value == pytest.approx(1.0, rel=0.3)


def test_hidden_exponential_product_inhibition_of_growth_is_found():
    values = {**PLANT, "K_PX": 100.0, "mu_maxP": 0.05, "k_i": 20.0, "K_PEX": 2.0}
    plant = EFFECTS["product_inhibition_exp"].apply(fedbatch(), "r_X")
    exps = [
        _exp("B1", 30, 1, 48, 3),
        _exp("F1", 10, 1, 72, 4, [[8, 72, 0.006]]),
        _exp("V1", 20, 2, 60, 5, [[10, 50, 0.005]], "validate"),
    ]
    problem, x = _scenario(plant, values, exps, seed=1)
    result = analyse_improvements(problem, x, rng=np.random.default_rng(101), budget=LIGHT)
    assert _top(result, 1) == [("product_inhibition_exp", "r_X")] and result.ranking.candidates[0].significant
    assert result.ranking.candidates[0].new_parameters["K_PEX"].value == pytest.approx(2.0, rel=0.3)
    assert result.ranking.candidates[0].evidence.validation == "confirmed"


def test_control_without_a_hidden_effect_claims_nothing():
    values = {**PLANT, "mu_maxX": 0.3, "K_SX": 2.0}
    exps = [
        _exp("B1", 20, 1, 48, 3),
        _exp("F1", 5, 1, 60, 4, [[6, 60, 0.004]]),
        _exp("V1", 15, 2, 50, 5, [[10, 30, 0.01]], "validate"),
    ]
    problem, x = _scenario(fedbatch(), values, exps, seed=7)
    result = analyse_improvements(problem, x, rng=np.random.default_rng(107), budget=LIGHT)
    assert result.diagnosis.adequate, result.diagnosis.summary
    assert not any(c.significant for c in result.ranking.candidates)
    assert result.ranking.verdict == "adequate" and result.ranking.best is None and result.ranking.runner_up is None
    assert "Do not add an effect" in result.ranking.recommendation
