"""Validation data: the problem over the validation experiments, and innovations.

Validation residuals ``r_v`` are whitened for the parameter uncertainty of the fit:
``e = L⁻¹ r_v`` with ``LLᵀ = S``, the covariance of ``r_v`` under a correct model. Under a
correct model ``e ~ N(0, I)`` (so ``eᵀe ~ χ²(m_val)``), and a prediction band that covers the
data is not a failure; ``e_k`` is the innovation of point k given the earlier ones.

Two ways to get ``S`` (:class:`ValidationCovariance`):

* **linear** — ``S = I + J_v C J_vᵀ``, ``C`` the covariance of log10 θ̂ from the fit data
  (:func:`igbt_core.identifiability.practical.covariance` of ``F = JᵀJ``), ``J_v = ∂r_v/∂log10θ``;
* **ensemble** — ``S = max(I + J_v C J_vᵀ, I + E[d dᵀ])`` (Loewner maximum), ``d`` the validation
  residuals' deviations over a parametric-bootstrap ensemble of refits
  (:mod:`igbt_core.discovery.ensemble`), for when the linearisation is not to be trusted.

**The profile test** (:func:`profile_validation`) needs no ``S``: the likelihood ratio of the
validation data given the fit data,

    Δ = min_θ [Φ_fit(θ) + Φ_val(θ)] − Φ_fit(θ̂)   ~ χ²(m_val) under a correct model,

one refit of fit and validation data together (warm start θ̂, plus LHS starts). For a model
linear in θ, Δ equals the innovations' ``eᵀe`` with the linear ``S`` (recursive least squares),
so it is the same test; for a nonlinear model it follows the curved ridge of parameter sets the
fit data cannot tell apart (where the tangent ``J_v C J_vᵀ`` does not) and, when a parameter
direction is not identifiable, it lets the validation data choose along it — honest, and
conservative (``Δ`` is stochastically at most χ²(m_val) when the validation data identify
more than the fit data). What the scans then test are the validation residuals at that joint
fit: a systematic misfit no parameter set consistent with the fit data removes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import solve_triangular

from igbt_core.discovery.ensemble import (
    MIN_MEMBERS,
    Ensemble,
    EnsembleSettings,
    loewner_max,
    parametric_bootstrap,
    residual_deviations,
    second_moment,
)
from igbt_core.discovery.refit import RefitBudget, refit, start_box
from igbt_core.estimation.problem import Problem
from igbt_core.identifiability.practical import covariance, fisher_information, relative_standard_error

__all__ = [
    "PROFILE_BUDGET",
    "ValidationCovariance",
    "ValidationProfile",
    "ensemble_covariance",
    "innovations",
    "joint_problem",
    "linear_covariance",
    "profile_validation",
    "validation_problem",
    "whiten",
]

#: the joint refit of the profile test: warm start θ̂ plus one LHS start in θ̂ ± 1 decade
PROFILE_BUDGET = RefitBudget(n_starts=1, max_nfev=100)


@dataclass(frozen=True, eq=False)
class ValidationCovariance:
    """``S`` (m_val, m_val), how it was made (``method``: "linear", "ensemble", or "none" when no
    Jacobian was available: then ``S = I``), the fit parameters' largest first-order RSE (NaN
    when unknown) and the ensemble when one was used."""

    matrix: np.ndarray
    method: str
    max_rse: float
    ensemble: Ensemble | None = None


def linear_covariance(problem: Problem, validation: Problem, x: np.ndarray) -> ValidationCovariance:
    """``I + J_v C J_vᵀ`` at ``x`` (log10 θ̂); ``I`` (method "none") when a Jacobian is unavailable."""
    fit = problem.residuals_and_jacobian(x)
    val = validation.residuals_and_jacobian(x)
    eye = np.eye(validation.n_measurements)
    if fit is None or val is None or not (np.all(np.isfinite(fit[1])) and np.all(np.isfinite(val[1]))):
        return ValidationCovariance(eye, "none", float("nan"))
    cov = covariance(fisher_information(fit[1]))
    rse = relative_standard_error(np.sqrt(np.maximum(np.diag(cov), 0.0)))
    Jv = val[1]
    return ValidationCovariance(eye + Jv @ cov @ Jv.T, "linear", float(np.max(rse, initial=0.0)))


def ensemble_covariance(
    problem: Problem,
    validation: Problem,
    x: np.ndarray,
    linear: ValidationCovariance,
    rng: np.random.Generator,
    settings: EnsembleSettings,
    *,
    seed: int | None = None,
) -> ValidationCovariance:
    """The Loewner maximum of ``linear`` and ``I + E[d dᵀ]`` over a bootstrap ensemble; ``linear``
    unchanged when fewer than :data:`~igbt_core.discovery.ensemble.MIN_MEMBERS` members succeed."""
    ens = parametric_bootstrap(problem, x, rng, settings, seed=seed)
    if ens.size < MIN_MEMBERS:
        return replace(linear, ensemble=ens)
    d = residual_deviations(validation, ens)
    if d.shape[0] < MIN_MEMBERS:
        return replace(linear, ensemble=ens)
    S_ens = np.eye(d.shape[1]) + second_moment(d)
    S = S_ens if linear.method == "none" else loewner_max(linear.matrix, S_ens)
    return ValidationCovariance(S, "ensemble", linear.max_rse, ens)


def whiten(r: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``e = L⁻¹ r`` with ``LLᵀ = S``; ``r`` unchanged when ``S`` is not positive definite."""
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return np.asarray(r)
    return np.asarray(solve_triangular(L, r, lower=True))


def innovations(problem: Problem, validation: Problem, x: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Linear innovations ``e = L⁻¹ r_v`` (m_val,) at ``x`` (log10 θ̂); ``r`` unchanged when a
    Jacobian or L is unavailable."""
    return whiten(r, linear_covariance(problem, validation, x).matrix)


def validation_problem(problem: Problem) -> Problem | None:
    """A problem whose fit experiments are ``problem``'s validation experiments with data (or None)."""
    val = [e for e in problem.experiments if e.role == "validate" and problem.by_experiment.get(e.id)]
    if not val:
        return None
    ids = {e.id for e in val}
    meas = [m for m in problem.measurements if m.experiment_id in ids]
    return Problem(problem.model, [replace(e, role="fit") for e in val], meas, problem.noise, options=problem.options)


def joint_problem(problem: Problem, validation: Problem) -> Problem:
    """One problem whose fit experiments are ``problem``'s and ``validation``'s (a validation
    experiment whose id is taken gets the suffix ``#validation``)."""
    fit_ids = {e.id for e in problem.fit_experiments}
    rename = {e.id: (f"{e.id}#validation" if e.id in fit_ids else e.id) for e in validation.fit_experiments}
    exps = list(problem.fit_experiments) + [replace(e, id=rename[e.id], role="fit") for e in validation.fit_experiments]
    meas = [m for m in problem.measurements if m.experiment_id in fit_ids]
    meas += [
        replace(m, experiment_id=rename[m.experiment_id]) for m in validation.measurements if m.experiment_id in rename
    ]
    return Problem(problem.model, exps, meas, problem.noise, options=problem.options)


@dataclass(frozen=True, eq=False)
class ValidationProfile:
    """The profile test: the joint fit ``x`` (log10 θ̃), ``statistic`` Δ (≥ 0), how much the fit
    data's Φ rose to agree with the validation data (``fit_increase`` = Φ_fit(θ̃) − Φ_fit(θ̂)),
    the validation Φ there, evaluations, wall seconds."""

    x: np.ndarray
    statistic: float
    fit_increase: float
    validation_objective: float
    n_eval: int
    seconds: float


def profile_validation(
    problem: Problem,
    validation: Problem,
    x: np.ndarray,
    rng: np.random.Generator,
    budget: RefitBudget = PROFILE_BUDGET,
) -> ValidationProfile:
    """Δ = min_θ [Φ_fit + Φ_val] − Φ_fit(θ̂) by a refit of both from θ̂ (and ``budget.n_starts``
    LHS starts in θ̂ ± ``budget.box_log10``, within the prior box); ``ValueError`` if Φ_fit(θ̂)
    cannot be evaluated."""
    t0 = time.perf_counter()
    x = np.asarray(x, float)
    phi_fit = problem.objective(x)
    if not np.isfinite(phi_fit):
        raise ValueError("the simulation at the estimate failed; no profile test")
    joint = joint_problem(problem, validation)
    lo, hi = start_box(joint, x, budget.box_log10, None)
    fit = refit(joint, [x], lo, hi, budget, rng)
    fit_at = problem.objective(fit.x)
    return ValidationProfile(
        x=np.asarray(fit.x, float),
        statistic=max(float(fit.phi) - phi_fit, 0.0),
        fit_increase=float(fit_at - phi_fit),
        validation_objective=float(validation.objective(fit.x)),
        n_eval=int(fit.n_eval),
        seconds=time.perf_counter() - t0,
    )
