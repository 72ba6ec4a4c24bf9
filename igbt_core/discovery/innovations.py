"""Validation data: the problem over the validation experiments, and innovations.

Validation residuals ``r_v`` are whitened for the parameter uncertainty of the fit:
``e = L⁻¹ r_v`` with ``LLᵀ = I + J_v C J_vᵀ``, where ``C`` is the covariance of log10 θ̂ from the
fit data (:func:`igbt_core.identifiability.practical.covariance` of ``F = JᵀJ``) and
``J_v = ∂r_v/∂log10θ``. Under a correct model ``e ~ N(0, I)`` (so ``eᵀe ~ χ²(m_val)``), and a
prediction band that covers the data is not a failure; ``e_k`` is the innovation of point k given
the earlier ones.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.linalg import solve_triangular

from igbt_core.estimation.problem import Problem
from igbt_core.identifiability.practical import covariance, fisher_information

__all__ = ["innovations", "validation_problem"]


def innovations(problem: Problem, validation: Problem, x: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``e = L⁻¹ r_v`` (m_val,) at ``x`` (log10 θ̂); ``r`` unchanged when a Jacobian or L is unavailable."""
    fit = problem.residuals_and_jacobian(x)
    val = validation.residuals_and_jacobian(x)
    if fit is None or val is None:
        return r
    cov = covariance(fisher_information(fit[1]))
    Jv = val[1]
    S = np.eye(r.size) + Jv @ cov @ Jv.T
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return r
    return np.asarray(solve_triangular(L, r, lower=True))


def validation_problem(problem: Problem) -> Problem | None:
    """A problem whose fit experiments are ``problem``'s validation experiments with data (or None)."""
    val = [e for e in problem.experiments if e.role == "validate" and problem.by_experiment.get(e.id)]
    if not val:
        return None
    ids = {e.id for e in val}
    meas = [m for m in problem.measurements if m.experiment_id in ids]
    return Problem(problem.model, [replace(e, role="fit") for e in val], meas, problem.noise, options=problem.options)
