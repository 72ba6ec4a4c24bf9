"""Calibrated uncertainty: ensemble and profile validation tests against analytic references, wider
bands where linearisation fails, and the false alarms of the adequacy verdict on the model's own data."""

import numba
import numpy as np
import pytest

from igbt_core.benchmarks.calibration import _noisy, binomial_ci, designs, fit_as_diagnosed
from igbt_core.discovery import diagnose, validation_problem
from igbt_core.discovery.ensemble import (
    EnsembleSettings,
    ensemble_bands,
    loewner_max,
    parametric_bootstrap,
    residual_deviations,
    second_moment,
)
from igbt_core.discovery.innovations import (
    ensemble_covariance,
    linear_covariance,
    profile_validation,
    whiten,
)
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Measurement, Problem, measurements_from_tables
from igbt_core.estimation.refinement import Tracker, local_refine
from igbt_core.estimation.summary import bands, uncertainty
from igbt_core.identifiability.practical import fim_analysis
from igbt_core.models import fedbatch
from igbt_core.models.spec import ModelSpec, Parameter, State
from igbt_core.simulate import Experiment
from igbt_core.study.casestudy import case_study, experiments, load_data


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(old)


def _fit(problem, x0):
    lo, hi = problem.log10_bounds()
    return np.asarray(local_refine(problem, np.asarray(x0, float), lo, hi, Tracker(), max_nfev=200, tol=1e-10).x)


# ------------------------------------------------------------------------------------------ matrices


def test_loewner_max_bounds_both_matrices():
    a, b = np.diag([1.0, 5.0, 2.0]), np.diag([3.0, 1.0, 2.5])
    np.testing.assert_allclose(loewner_max(a, b), np.diag([3.0, 5.0, 2.5]), atol=1e-12)  # commuting: elementwise
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, y = rng.standard_normal((6, 6)), rng.standard_normal((6, 3))
        a, b = np.eye(6) + x @ x.T, np.eye(6) + 4 * y @ y.T
        m = loewner_max(a, b)
        assert np.linalg.eigvalsh(m - a).min() > -1e-9 and np.linalg.eigvalsh(m - b).min() > -1e-9
    np.testing.assert_allclose(loewner_max(a, 0.5 * a), a, rtol=1e-10)  # the smaller one changes nothing


# ------------------------------------------------------------------------------------------ linear in θ


@pytest.fixture(scope="module")
def linear_case():
    """y(t) = k1·t + k2·t²/2 (x' = k1 + k2·s, s' = 1), constant σ = 0.5: linear in θ, so the
    estimator, its covariance σ²(AᵀA)⁻¹ and the prediction covariance are known in closed form."""
    spec = ModelSpec(
        name="linear_in_theta",
        states=(State("x", "g", nonnegative=False), State("s", "h")),
        parameters=(Parameter("k1", 1e-2, 1e2), Parameter("k2", 1e-2, 1e2)),
        derivatives={"x": "k1 + k2*s", "s": "1"},
        outputs={"y": "x"},
    )
    t_fit, t_val = np.arange(1.0, 10.5, 1.0), np.arange(12.0, 20.5, 2.0)
    exps = [
        Experiment("E1", {"x": 0.0, "s": 0.0}, 10.0, tuple(t_fit)),
        Experiment("V1", {"x": 0.0, "s": 0.0}, 20.0, tuple(t_val), role="validate"),
    ]
    sigma, theta = 0.5, np.array([1.0, 0.5])
    rng = np.random.default_rng(3)
    meas = [
        Measurement(e.id, float(t), "y", float(theta[0] * t + theta[1] * t * t / 2 + sigma * rng.standard_normal()))
        for e, ts in ((exps[0], t_fit), (exps[1], t_val))
        for t in ts
    ]
    problem = Problem(spec, exps, meas, NoiseModel(a={"y": 0.0}, b={"y": sigma}))
    x = _fit(problem, np.log10(theta))
    A = np.column_stack([t_fit, t_fit**2 / 2])
    Av = np.column_stack([t_val, t_val**2 / 2])
    return problem, validation_problem(problem), x, A, Av, sigma


def test_linear_covariance_is_the_analytic_prediction_covariance(linear_case):
    problem, val, x, A, Av, _ = linear_case
    P = Av @ np.linalg.solve(A.T @ A, Av.T)  # σ cancels: (Av/σ)(AᵀA/σ²)⁻¹(Av/σ)ᵀ
    lin = linear_covariance(problem, val, x)
    assert lin.method == "linear" and lin.max_rse < 0.5
    np.testing.assert_allclose(lin.matrix - np.eye(len(P)), P, rtol=1e-4)


def test_ensemble_covariance_agrees_with_the_linear_one_for_a_model_linear_in_theta(linear_case):
    problem, val, x, A, Av, sigma = linear_case
    P = Av @ np.linalg.solve(A.T @ A, Av.T)
    settings = EnsembleSettings(members=400, max_seconds=None)
    lin = linear_covariance(problem, val, x)
    combined = ensemble_covariance(problem, val, x, lin, np.random.default_rng(7), settings)
    ens = combined.ensemble
    assert combined.method == "ensemble" and ens.size == 400 and ens.failed == 0 and ens.n_eval <= 400 * 40
    # the refitted θ*: covariance σ²(AᵀA)⁻¹ (linear units), whitened eigenvalues within sampling error
    C = sigma**2 * np.linalg.inv(A.T @ A)
    dev = 10.0**ens.members - 10.0 ** x[None, :]
    L = np.linalg.cholesky(C)
    k = np.linalg.eigvalsh(np.linalg.solve(L, np.linalg.solve(L, second_moment(dev).T).T))
    assert k.min() > 0.8 and k.max() < 1.25, k
    S = second_moment(residual_deviations(val, ens))
    assert np.linalg.norm(S - P) < 0.15 * np.linalg.norm(P)
    # the Loewner maximum of two nearly equal matrices is nearly either
    assert np.linalg.norm(combined.matrix - np.eye(len(P)) - P) < 0.15 * np.linalg.norm(P)


def test_profile_statistic_equals_the_innovations_chi2_for_a_model_linear_in_theta(linear_case):
    """Recursive least squares: min Φ_fit+val − min Φ_fit = r_vᵀ(I + J_v C J_vᵀ)⁻¹r_v exactly."""
    problem, val, x, _, _, _ = linear_case
    r = val.residuals_and_jacobian(x)[0]
    e = whiten(r, linear_covariance(problem, val, x).matrix)
    prof = profile_validation(problem, val, x, np.random.default_rng(0))
    assert prof.statistic == pytest.approx(float(e @ e), rel=1e-3)
    assert prof.fit_increase >= 0 and prof.validation_objective <= float(r @ r)


# ------------------------------------------------------------------------------------------ non-identifiable


@pytest.fixture(scope="module")
def non_identifiable():
    """The case-study design (AV1 + AV2 fit, CV) on data from the candidate model (seed 0): the
    product kinetics are practically non-identifiable."""
    design = designs()[0]
    meas, truth = _noisy(design, np.random.default_rng(0))
    problem = Problem(design.model, list(design.experiments), meas, design.noise)
    x = _fit(problem, np.log10(design.theta))
    return design, problem, x, truth


def test_ensemble_band_is_wider_than_the_delta_method_band_and_covers(non_identifiable):
    design, problem, x, truth = non_identifiable
    cov, J = uncertainty(problem, x)
    assert fim_analysis(J).rse.max() >= 0.5  # practically non-identifiable (the rule of practical.py)
    exps = list(design.experiments)
    grids = [np.asarray(e.t_out, float) for e in exps]
    lin = bands(problem.compiled, x, cov, exps, design.model.constants, grids)
    ens = parametric_bootstrap(problem, x, np.random.default_rng(1), EnsembleSettings(max_seconds=None))
    band = ensemble_bands(problem.compiled, ens, exps, design.model.constants, grids, linear_cov=cov)
    hits = {"linear": 0, "ensemble": 0}
    n = 0
    wider = []
    for e in exps:
        for o in ("c_S", "c_X", "c_P"):
            y = np.asarray(truth[e.id][o])
            n += y.size
            for name, b in (("linear", lin[e.id].outputs[o]), ("ensemble", band[e.id].outputs[o])):
                hits[name] += int(np.sum((b.lo <= y) & (y <= b.hi)))
            w_lin = lin[e.id].outputs[o].hi - lin[e.id].outputs[o].lo
            w_ens = band[e.id].outputs[o].hi - band[e.id].outputs[o].lo
            assert np.all(w_ens >= w_lin - 1e-12)  # the maximum of ensemble and delta-method sd
            wider.append(float(np.sum(w_ens) / np.sum(w_lin)))
    assert max(wider) > 1.2  # somewhere the ensemble is clearly wider than the tangent (c_X: 1.3×)
    assert hits["ensemble"] / n >= 0.95 > hits["linear"] / n, hits


def test_profile_test_accepts_where_the_linear_one_rejects_data_of_the_model_itself():
    """The reported symptom: data of the candidate model itself (case-study design, noise seed 6)
    fitted as the diagnosis fits them — linear validation χ² p = 0.003, 'not adequate' with no
    effect; the profile test (the default where linearisation is not trusted) accepts."""
    design = designs()[0]
    meas, _ = _noisy(design, np.random.default_rng(6))
    problem = Problem(design.model, list(design.experiments), meas, design.noise)
    x = fit_as_diagnosed(problem, 1006)
    before = diagnose(problem, x, uncertainty="linear")
    after = diagnose(problem, x, seed=1)
    assert not before.adequate and before.validation.chi2_p_value < 0.01
    u = after.validation.uncertainty
    assert u.method == "profile" and "non-identifiable" in u.reason and u.seed == 1
    assert u.linear_chi2_p_value == pytest.approx(before.validation.chi2_p_value)
    assert after.adequate, after.summary
    assert "refitting fit and validation data together" in after.summary
    assert u.profile.fit_increase > 0 and u.profile.validation_objective < before.validation.objective


def test_the_rule_keeps_the_linear_test_when_the_fit_data_already_fail():
    """The case study's real plant (hidden Haldane term): the fit data reject the model, so the
    validation test stays linear (and keeps its located CV failures)."""
    problem = Problem(fedbatch(), experiments(), measurements_from_tables(load_data("noisy")), NoiseModel.case_study())
    x = _fit(problem, np.log10(case_study().pseudo_true_paper))
    d = diagnose(problem, x)
    assert not d.adequate and d.failures
    assert d.validation.uncertainty.method == "linear"
    assert d.validation.uncertainty.reason == "the fit data already reject the model"
    assert d.validation_failures and d.validation.chi2_p_value < 1e-6


def test_bad_options_name_the_field(non_identifiable):
    _, problem, x, _ = non_identifiable
    with pytest.raises(ValueError, match="uncertainty"):
        diagnose(problem, x, uncertainty="bootstrap")
    with pytest.raises(ValueError, match="members"):
        EnsembleSettings(members=2)
    with pytest.raises(TypeError, match="Generator"):
        parametric_bootstrap(problem, x, 0)


# ------------------------------------------------------------------------------------------ false alarms


def test_binomial_interval_against_known_values():
    lo, hi = binomial_ci(0, 30)
    assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / 30), rel=1e-9)  # (α/2)^(1/n) rule for k = 0
    lo, hi = binomial_ci(5, 10)
    assert lo == pytest.approx(0.18708, abs=1e-4) and hi == pytest.approx(0.81292, abs=1e-4)


@pytest.mark.slow
def test_false_alarms_on_the_models_own_data_fall_with_the_profile_test():
    """A few seeds per design of the benchmark: the default verdict never raises more alarms than
    the linear one, and on these seeds none at all."""
    before = after = 0
    for k, seeds in ((0, (6, 7, 23)), (1, (20, 21)), (2, (0, 1))):
        design = designs()[k]
        for seed in seeds:
            meas, _ = _noisy(design, np.random.default_rng(seed))
            problem = Problem(design.model, list(design.experiments), meas, design.noise)
            x = fit_as_diagnosed(problem, seed + 1000)
            lin = diagnose(problem, x, uncertainty="linear")
            auto = diagnose(problem, x, seed=seed + 2000)
            before += not lin.adequate
            after += not auto.adequate
            assert auto.adequate or not lin.adequate
    assert after == 0 < before
