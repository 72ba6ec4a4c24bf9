"""Residual diagnostics: is the model consistent with the noise, and where does it fail?

At an estimate ``x = log10 θ̂`` the standardized residuals ``r = (y^M − y(θ̂))/σ``
(:mod:`~igbt_core.discovery.residuals`) are tested:

* goodness of fit: ``χ² = Φ = Σ r²`` against χ²(m − p) (m measurements, p parameters);
* runs test, lag-1 autocorrelation and Durbin–Watson per experiment × output and pooled per
  output (:mod:`~igbt_core.discovery.residual_tests`);
* where it fails: scan statistics over time windows and state-space regions
  (:mod:`~igbt_core.discovery.failures`).

``adequate`` means: on the fit data the χ² p-value is ≥ α, no failure is found and no runs test
is significant at α/k (k series); on validation data (when given) the same χ² test and scans
hold for the innovations (:mod:`~igbt_core.discovery.innovations`: residuals whitened for the
parameter uncertainty, ``eᵀe ~ χ²(m_val)`` under a correct model).

The parameter uncertainty of the validation test is linear (delta method) unless the
linearisation is not to be trusted: when the fit data pass, the linear validation test rejects
and some parameter is practically non-identifiable (RSE ≥ 50 %), the verdict uses the profile
test instead — the likelihood ratio of the validation data given the fit data, by one joint
refit (:func:`~igbt_core.discovery.innovations.profile_validation`) — and the scans test the
validation residuals at that joint fit. ``uncertainty="ensemble"`` whitens with a bootstrap
ensemble's covariance instead (:mod:`~igbt_core.discovery.ensemble`). Measured false-alarm rates
on data simulated from the model itself, linear against the default, on four designs:
``igbt bench calibration`` (:mod:`igbt_core.benchmarks.calibration`, ``docs/calibration.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import stats

from igbt_core.discovery.ensemble import EnsembleSettings
from igbt_core.discovery.failures import Failure, locate
from igbt_core.discovery.innovations import (
    PROFILE_BUDGET,
    ValidationCovariance,
    ensemble_covariance,
    linear_covariance,
    profile_validation,
    validation_problem,
    whiten,
)
from igbt_core.discovery.refit import RefitBudget
from igbt_core.discovery.residual_tests import SeriesTest, series_tests
from igbt_core.discovery.residuals import Evaluated, evaluate, output_units, tables
from igbt_core.estimation.problem import Problem
from igbt_core.identifiability.practical import RSE_THRESHOLD

__all__ = [
    "ALPHA",
    "MIN_EFFECT",
    "UNCERTAINTY",
    "Diagnosis",
    "EnsembleRecord",
    "ProfileRecord",
    "ValidationDiagnosis",
    "ValidationUncertainty",
    "diagnose",
]

ALPHA = 0.01
MIN_EFFECT = 1.0  # σ
UNCERTAINTY = ("auto", "linear", "ensemble", "profile")  # how parameter uncertainty enters the validation test

Residuals = dict[str, dict[str, list[float]]]  # {experiment: {"t_<o>": times, o: r}} in time order
NrmseTable = dict[str, dict[str, float]]  # {experiment: {output: NRMSE (eq 23)}}


def _finite_sum(table: NrmseTable) -> float:
    return sum(v for row in table.values() for v in row.values() if math.isfinite(v))


@dataclass(frozen=True)
class EnsembleRecord:
    """The bootstrap ensemble behind an "ensemble" validation test: members used, failed refits,
    evaluations (sensitivity simulations) and wall seconds."""

    members: int
    failed: int
    n_eval: int
    seconds: float


@dataclass(frozen=True)
class ProfileRecord:
    """The joint fit behind a "profile" validation test: its parameters (linear units), how much
    the fit data's Φ rose to agree with the validation data, the validation Φ there, evaluations
    and wall seconds."""

    parameters: dict[str, float]
    fit_increase: float
    validation_objective: float
    n_eval: int
    seconds: float


@dataclass(frozen=True)
class ValidationUncertainty:
    """How the parameter uncertainty entered the validation test.

    ``method``: "linear" (innovations whitened by the delta method), "ensemble" (by the Loewner
    maximum of the linear and a bootstrap ensemble's covariance), "profile" (the likelihood
    ratio of a joint refit, :func:`~igbt_core.discovery.innovations.profile_validation`) or
    "none" (no Jacobian: raw residuals); ``reason``: why; ``max_rse``: the fit parameters'
    largest first-order RSE; ``linear_*``: the linear test, always computed; ``seed``: of the
    Generator of the ensemble or the joint refit's LHS starts."""

    method: str
    reason: str
    max_rse: float
    linear_objective_adjusted: float
    linear_chi2_p_value: float
    linear_failures: int
    ensemble: EnsembleRecord | None = None
    profile: ProfileRecord | None = None
    seed: int | None = None


@dataclass(frozen=True)
class ValidationDiagnosis:
    """The validation experiments at the estimate: raw Φ_val, the test statistic with the parameter
    uncertainty included (``objective_adjusted``: the innovations' ``eᵀe``, or Δ of the profile
    test) and its χ² p; residuals and NRMSE at the estimate; how the uncertainty entered."""

    objective: float  # Φ_val = Σ r_v²
    objective_adjusted: float  # eᵀe, parameter uncertainty included
    n_measurements: int
    chi2_p_value: float  # of eᵀe against χ²(m_val)
    nrmse: NrmseTable
    residuals: Residuals
    uncertainty: ValidationUncertainty | None = None

    @property
    def nrmse_total(self) -> float:
        """Σ NRMSE over the validation experiments (finite entries)."""
        return _finite_sum(self.nrmse)


@dataclass(frozen=True)
class Diagnosis:
    """Outcome of :func:`diagnose`: fit data, and the validation experiments when given."""

    adequate: bool
    summary: str
    objective: float
    n_measurements: int
    n_parameters: int
    dof: int
    chi2_p_value: float
    failures: tuple[Failure, ...]
    series: tuple[SeriesTest, ...]
    by_output: dict[str, SeriesTest]
    residuals: Residuals
    nrmse: NrmseTable
    parameters: dict[str, float]
    alpha: float
    validation: ValidationDiagnosis | None = None
    validation_failures: tuple[Failure, ...] = ()

    @property
    def all_failures(self) -> tuple[Failure, ...]:
        return self.failures + self.validation_failures

    @property
    def reduced_chi2(self) -> float:
        """Φ/(m − p), NaN without degrees of freedom."""
        return self.objective / self.dof if self.dof > 0 else math.nan

    @property
    def nrmse_fit_total(self) -> float:
        """Σ NRMSE over the fit experiments (finite entries)."""
        return _finite_sum(self.nrmse)

    @property
    def nrmse_total(self) -> float:
        """Σ NRMSE over fit and validation experiments (eq 24 over all experiments with data)."""
        return self.nrmse_fit_total + (self.validation.nrmse_total if self.validation is not None else 0.0)


# --------------------------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Test:
    """One validation test: Σ e², its χ² p, the located failures."""

    adjusted: float
    p: float
    failures: list[Failure]


def _nonlinear_rule(mode: str, lin: ValidationCovariance, linear_rejects: bool, fit_ok: bool) -> tuple[str, str]:
    """Which test to use and why; ``auto``: the profile test when the fit data pass, the linear
    validation test rejects and some parameter's RSE ≥ 50 % (the practical rule), else linear."""
    if mode != "auto":
        return mode, f"{mode} requested"
    if not linear_rejects:
        return "linear", "the linear validation test accepts"
    if not fit_ok:
        return "linear", "the fit data already reject the model"
    if math.isfinite(lin.max_rse) and lin.max_rse < RSE_THRESHOLD:
        return "linear", f"every parameter practically identifiable (largest RSE {100 * lin.max_rse:.0f} %)"
    return "profile", (
        f"the linear validation test rejects while a parameter is practically non-identifiable "
        f"(largest RSE {100 * lin.max_rse:.0f} % ≥ {100 * RSE_THRESHOLD:.0f} %): linearisation not trusted"
    )


def _whitened_test(ev: Evaluated, S: np.ndarray, alpha: float, min_effect: float, units: dict[str, str]) -> _Test:
    e = replace(ev, r_test=whiten(ev.r, S))
    adjusted = float(e.scanned @ e.scanned)
    p = float(stats.chi2.sf(adjusted, ev.r.size))
    return _Test(adjusted, p, locate(e, alpha, min_effect, "validation", units))


def _ensemble_test(
    ctx: _Context, lin: ValidationCovariance, ev: Evaluated, record: ValidationUncertainty
) -> tuple[_Test | None, ValidationUncertainty]:
    cov = ensemble_covariance(
        ctx.problem, ctx.validation, ctx.x, lin, np.random.default_rng(ctx.seed), ctx.ensemble, seed=ctx.seed
    )
    ens = cov.ensemble
    assert ens is not None
    rec = replace(record, seed=ctx.seed, ensemble=EnsembleRecord(ens.size, ens.failed, ens.n_eval, ens.seconds))
    if cov.method != "ensemble":
        return None, replace(rec, reason=rec.reason + f"; ensemble unusable ({ens.size} refits), linear kept")
    return _whitened_test(ev, cov.matrix, ctx.alpha, ctx.min_effect, ctx.units), replace(rec, method="ensemble")


def _profile_test(ctx: _Context, record: ValidationUncertainty) -> tuple[_Test | None, ValidationUncertainty]:
    rng = np.random.default_rng(ctx.seed)
    prof = profile_validation(ctx.problem, ctx.validation, ctx.x, rng, ctx.profile)
    if not np.isfinite(prof.statistic):
        return None, replace(record, reason=record.reason + "; the joint refit failed, linear kept", seed=ctx.seed)
    p = float(stats.chi2.sf(prof.statistic, ctx.validation.n_measurements))
    at_joint = evaluate(ctx.validation, prof.x)
    failures = locate(at_joint, ctx.alpha, ctx.min_effect, "validation", ctx.units)
    names = ctx.problem.parameter_names
    rec = ProfileRecord(
        {n: float(10.0**v) for n, v in zip(names, prof.x, strict=True)},
        prof.fit_increase,
        prof.validation_objective,
        prof.n_eval,
        prof.seconds,
    )
    return _Test(prof.statistic, p, failures), replace(record, method="profile", profile=rec, seed=ctx.seed)


@dataclass(frozen=True)
class _Context:
    problem: Problem
    validation: Problem
    x: np.ndarray
    alpha: float
    min_effect: float
    units: dict[str, str]
    mode: str
    fit_ok: bool
    seed: int
    ensemble: EnsembleSettings
    profile: RefitBudget


def _validate(ctx: _Context) -> tuple[ValidationDiagnosis, list[Failure]]:
    """The validation test: linear first; the ensemble or profile test when asked or when the rule
    (:func:`_nonlinear_rule`) says the linearisation is not to be trusted."""
    ev = evaluate(ctx.validation, ctx.x)
    lin = linear_covariance(ctx.problem, ctx.validation, ctx.x)
    test = _whitened_test(ev, lin.matrix, ctx.alpha, ctx.min_effect, ctx.units)
    rejects = test.p < ctx.alpha or bool(test.failures)
    method, reason = _nonlinear_rule(ctx.mode, lin, rejects, ctx.fit_ok)
    record = ValidationUncertainty(lin.method, reason, lin.max_rse, test.adjusted, test.p, len(test.failures))
    other: _Test | None = None
    if method == "ensemble":
        other, record = _ensemble_test(ctx, lin, ev, record)
    elif method == "profile":
        other, record = _profile_test(ctx, record)
    test = other if other is not None else test
    residuals, table = tables(ev)
    out = ValidationDiagnosis(
        objective=float(ev.r @ ev.r),
        objective_adjusted=test.adjusted,
        n_measurements=ctx.validation.n_measurements,
        chi2_p_value=test.p,
        nrmse=table,
        residuals=residuals,
        uncertainty=record,
    )
    return out, test.failures


def diagnose(
    problem: Problem,
    x_log10: np.ndarray,
    *,
    validation: Problem | None = None,
    alpha: float = ALPHA,
    min_effect: float = MIN_EFFECT,
    uncertainty: str = "auto",
    ensemble: EnsembleSettings | None = None,
    profile: RefitBudget | None = None,
    seed: int = 0,
) -> Diagnosis:
    """Goodness of fit, residual tests and located failures at ``x_log10`` (log10 θ̂).

    ``validation``: a problem over validation experiments (see
    :func:`~igbt_core.discovery.innovations.validation_problem`); by default derived from
    ``problem``'s own validation experiments when they carry data. ``uncertainty``: how the
    parameter uncertainty enters the validation test (:data:`UNCERTAINTY`; ``auto`` — the
    linear test, and the profile test where the rule of :func:`_nonlinear_rule` distrusts it);
    ``ensemble``/``profile``: their budgets; ``seed``: of their Generator (recorded in
    ``validation.uncertainty``).
    """
    if not 0 < alpha < 1:
        raise ValueError("alpha must lie in (0, 1)")
    if uncertainty not in UNCERTAINTY:
        raise ValueError(f"uncertainty: must be one of {', '.join(UNCERTAINTY)}")
    x = np.asarray(x_log10, float)
    validation = validation if validation is not None else validation_problem(problem)
    units = output_units(problem)
    ev = evaluate(problem, x)
    m, npar = problem.n_measurements, problem.n_parameters
    phi = float(ev.r @ ev.r)
    dof = m - npar
    p_chi2 = float(stats.chi2.sf(phi, dof)) if dof > 0 else math.nan
    failures = locate(ev, alpha, min_effect, "fit", units)
    series, by_output = series_tests(ev)
    residuals, table = tables(ev)
    runs_alpha = alpha / max(len(series), 1)
    runs_bad = [s for s in series if math.isfinite(s.runs_p) and s.runs_p < runs_alpha]
    fit_ok = (not math.isfinite(p_chi2) or p_chi2 >= alpha) and not failures and not runs_bad
    val: ValidationDiagnosis | None = None
    val_failures: list[Failure] = []
    val_ok = True
    if validation is not None:
        ctx = _Context(
            problem,
            validation,
            x,
            alpha,
            min_effect,
            units,
            uncertainty,
            fit_ok,
            seed,
            ensemble if ensemble is not None else EnsembleSettings(),
            profile if profile is not None else PROFILE_BUDGET,
        )
        val, val_failures = _validate(ctx)
        val_ok = val.chi2_p_value >= alpha and not val_failures
    adequate = bool(fit_ok and val_ok)
    return Diagnosis(
        adequate=adequate,
        summary=_summary(adequate, phi, dof, p_chi2, failures + val_failures, runs_bad, val),
        objective=phi,
        n_measurements=m,
        n_parameters=npar,
        dof=dof,
        chi2_p_value=p_chi2,
        failures=tuple(failures),
        series=series,
        by_output=by_output,
        residuals=residuals,
        nrmse=table,
        parameters={n: float(10.0**v) for n, v in zip(problem.parameter_names, x, strict=True)},
        alpha=alpha,
        validation=val,
        validation_failures=tuple(val_failures),
    )


_HOW = {
    "ensemble": " by a bootstrap ensemble of refits",
    "profile": " by refitting fit and validation data together (profile likelihood ratio)",
}


def _summary(
    adequate: bool,
    phi: float,
    dof: int,
    p: float,
    failures: list[Failure],
    runs_bad: list[SeriesTest],
    val: ValidationDiagnosis | None,
) -> str:
    fit = f"χ² = {phi:.1f} on {dof} degrees of freedom (p = {p:.2g})"
    val_txt = ""
    if val is not None:
        how = _HOW.get(val.uncertainty.method if val.uncertainty is not None else "linear", "")
        val_txt = (
            f"; validation χ² = {val.objective_adjusted:.1f} on {val.n_measurements} points with the "
            f"parameter uncertainty included{how} (p = {val.chi2_p_value:.2g})"
        )
    if adequate:
        return f"The model is consistent with the measurement noise: {fit}{val_txt}; no systematic misfit found."
    parts = [f"The model is not consistent with the measurements: {fit}{val_txt}."]
    if failures:
        top = sorted(failures, key=lambda f: -abs(f.scan_statistic))[:4]
        parts.append("It fails systematically where: " + "; ".join(f.text for f in top) + ".")
    if runs_bad:
        parts.append(
            "Too few sign changes (runs test) in "
            + ", ".join(f"{s.output} of {s.experiment} (p = {s.runs_p:.2g})" for s in runs_bad[:4])
            + "."
        )
    if not failures and not runs_bad:
        parts.append("The misfit is spread out, not localised: check the noise model or look for a global bias.")
    return " ".join(parts)
