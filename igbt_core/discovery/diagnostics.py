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
parameter uncertainty, ``eᵀe ~ χ²(m_val)`` under a correct model). Measured false-alarm rate on
data simulated from the model itself (100 noise seeds, case-study noise): 4 %.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import stats

from igbt_core.discovery.failures import Failure, locate
from igbt_core.discovery.innovations import innovations, validation_problem
from igbt_core.discovery.residual_tests import SeriesTest, series_tests
from igbt_core.discovery.residuals import evaluate, output_units, tables
from igbt_core.estimation.problem import Problem

__all__ = ["ALPHA", "MIN_EFFECT", "Diagnosis", "ValidationDiagnosis", "diagnose"]

ALPHA = 0.01
MIN_EFFECT = 1.0  # σ

Residuals = dict[str, dict[str, list[float]]]  # {experiment: {"t_<o>": times, o: r}} in time order
NrmseTable = dict[str, dict[str, float]]  # {experiment: {output: NRMSE (eq 23)}}


def _finite_sum(table: NrmseTable) -> float:
    return sum(v for row in table.values() for v in row.values() if math.isfinite(v))


@dataclass(frozen=True)
class ValidationDiagnosis:
    """The validation experiments at the estimate: raw Φ_val, the innovations' ``eᵀe`` and its χ² p."""

    objective: float  # Φ_val = Σ r_v²
    objective_adjusted: float  # eᵀe, parameter uncertainty included
    n_measurements: int
    chi2_p_value: float  # of eᵀe against χ²(m_val)
    nrmse: NrmseTable
    residuals: Residuals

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


def _validate(
    problem: Problem, validation: Problem, x: np.ndarray, alpha: float, min_effect: float, units: dict[str, str]
) -> tuple[ValidationDiagnosis, list[Failure]]:
    """χ² of the innovations and failure scans on them."""
    ev = evaluate(validation, x)
    phi = float(ev.r @ ev.r)
    ev = replace(ev, r_test=innovations(problem, validation, x, ev.r))
    adjusted = float(ev.scanned @ ev.scanned)
    failures = locate(ev, alpha, min_effect, "validation", units)
    residuals, table = tables(ev)
    out = ValidationDiagnosis(
        objective=phi,
        objective_adjusted=adjusted,
        n_measurements=validation.n_measurements,
        chi2_p_value=float(stats.chi2.sf(adjusted, validation.n_measurements)),
        nrmse=table,
        residuals=residuals,
    )
    return out, failures


def diagnose(
    problem: Problem,
    x_log10: np.ndarray,
    *,
    validation: Problem | None = None,
    alpha: float = ALPHA,
    min_effect: float = MIN_EFFECT,
) -> Diagnosis:
    """Goodness of fit, residual tests and located failures at ``x_log10`` (log10 θ̂).

    ``validation``: a problem over validation experiments (see
    :func:`~igbt_core.discovery.innovations.validation_problem`); by default derived from
    ``problem``'s own validation experiments when they carry data.
    """
    if not 0 < alpha < 1:
        raise ValueError("alpha must lie in (0, 1)")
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
    val: ValidationDiagnosis | None = None
    val_failures: list[Failure] = []
    val_ok = True
    if validation is not None:
        val, val_failures = _validate(problem, validation, x, alpha, min_effect, units)
        val_ok = val.chi2_p_value >= alpha and not val_failures
    adequate = bool((not math.isfinite(p_chi2) or p_chi2 >= alpha) and not failures and not runs_bad and val_ok)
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
        val_txt = (
            f"; validation χ² = {val.objective_adjusted:.1f} on {val.n_measurements} points with the "
            f"parameter uncertainty included (p = {val.chi2_p_value:.2g})"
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
