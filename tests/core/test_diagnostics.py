"""Residual diagnostics: adequate on the model's own data, located failures on the Haldane plant data."""

import json
import math

import numba
import numpy as np
import pytest

from igbt_core.discovery import diagnose, runs_test, scan_threshold, validation_problem
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Measurement, Problem, measurements_from_tables
from igbt_core.estimation.refinement import Tracker, local_refine
from igbt_core.models import fedbatch
from igbt_core.simulate import simulate
from igbt_core.study.casestudy import case_study, experiments, load_data
from service.diagnoses import diagnosis_json


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    """Single-sample simulations are faster on one numba thread; restored afterwards."""
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(old)


def _fit(problem, x0):
    lo, hi = problem.log10_bounds()
    return local_refine(problem, np.asarray(x0, float), lo, hi, Tracker(), max_nfev=200, tol=1e-8).x


def _self_data(seed):
    """The candidate model's own trajectories on the case-study experiments + Table II noise."""
    spec, exps = fedbatch(), experiments()
    theta = case_study().pseudo_true_paper
    res = simulate(spec, theta, exps)
    rng = np.random.default_rng(seed)
    meas = []
    for e, exp in enumerate(exps):
        tr = res.trajectory(0, e)
        noisy = NoiseModel.case_study().sample({o: tr[o] for o in spec.output_names}, rng)
        meas += [Measurement(exp.id, float(t), o, float(v)) for o, vals in noisy.items() for t, v in zip(tr["t"], vals)]
    return Problem(spec, exps, meas, NoiseModel.case_study()), np.log10(theta)


def test_runs_test_and_autocorrelation_against_hand_values():
    alternating = np.array([1.0, -1.0] * 8)
    runs, expected, z, p = runs_test(alternating)
    assert runs == 16 and expected == pytest.approx(9.0) and z > 3 and p > 0.99
    blocks = np.array([1.0] * 8 + [-1.0] * 8)
    runs, expected, z, p = runs_test(blocks)
    var = 2 * 64 * (128 - 16) / (256 * 15)
    assert runs == 2 and z == pytest.approx((2 - 9) / math.sqrt(var)) and p < 1e-3


def test_scan_threshold_controls_false_alarms_on_white_noise():
    thr = scan_threshold(16, 0.05)
    assert thr == scan_threshold(16, 0.05)  # deterministic (seeded, cached)
    assert scan_threshold(48, 0.05) > thr > scan_threshold(16, 0.2)
    rng = np.random.default_rng(3)
    z = rng.standard_normal((4000, 16))
    c = np.concatenate([np.zeros((4000, 1)), np.cumsum(z, axis=1)], axis=1)
    i, j = np.triu_indices(17, k=3)
    rate = np.mean(np.max(np.abs(c[:, j] - c[:, i]) / np.sqrt(j - i), axis=1) > thr)
    assert 0.03 < rate < 0.07


def test_data_from_the_model_itself_are_adequate():
    problem, x_true = _self_data(seed=11)
    x = _fit(problem, x_true)
    d = diagnose(problem, x)
    assert d.validation is not None and d.validation.n_measurements == 60  # CV, whitened for θ̂'s uncertainty
    assert d.adequate, d.summary
    assert d.chi2_p_value > 0.01 and d.dof == problem.n_measurements - 8
    assert not d.all_failures
    assert "consistent with the measurement noise" in d.summary
    body = diagnosis_json(d)
    assert body["adequate"] is True and body["failures"] == []
    json.dumps(body)


def test_case_study_candidate_fit_fails_in_substrate_and_biomass():
    """The plant has a hidden Haldane term; the candidate model fitted to AV1 + AV2 fails in c_S/c_X."""
    data = load_data("noisy")
    problem = Problem(fedbatch(), experiments(), measurements_from_tables(data), NoiseModel.case_study())
    x = _fit(problem, np.log10(case_study().pseudo_true_paper))
    d = diagnose(problem, x)
    assert d.objective == pytest.approx(122.29, abs=0.05)
    assert not d.adequate
    assert d.failures and d.validation_failures
    assert {f.output for f in d.all_failures} <= {"c_S", "c_X"}
    assert any(
        f.output == "c_S" and f.direction == "under-predicted" and f.experiments == ("AV1",) and f.kind == "time_window"
        for f in d.failures
    )
    cv = [f for f in d.validation_failures if f.experiments == ("CV",)]
    assert cv and all(abs(f.mean_residual) >= 1.0 for f in cv)
    assert d.validation.chi2_p_value < 1e-6
    body = diagnosis_json(d)
    assert body["adequate"] is False and body["summary"].startswith("The model is not consistent")
    first = body["failures"][0]
    assert set(first) >= {"output", "experiments", "direction", "mean_residual", "t_start", "t_end", "region", "text"}
    assert set(first["region"]) == {"c_S", "c_X", "c_P"}
    assert "σ on average while predicted" in first["text"]
    json.dumps(body)


def test_validation_problem_is_derived_from_the_validation_experiments():
    data = load_data("noisy")
    problem = Problem(fedbatch(), experiments(), measurements_from_tables(data), NoiseModel.case_study())
    val = validation_problem(problem)
    assert val is not None and [e.id for e in val.fit_experiments] == ["CV"]
    assert val.n_measurements == 60
    fit_only = Problem(
        fedbatch(), experiments(), measurements_from_tables({"AV1": data["AV1"]}), NoiseModel.case_study()
    )
    assert validation_problem(fit_only) is None
    with pytest.raises(ValueError, match="alpha"):
        diagnose(problem, np.zeros(8), alpha=2.0)
