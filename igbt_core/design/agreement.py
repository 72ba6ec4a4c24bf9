"""How well can two rivals agree on a design while both still fit the data so far? (nonlinear BF)

For rivals i, j with their problems on the existing data, the smallest

    Δ = min over θ_i, θ_j in the prior box of
        [Φ_i(θ_i) − Φ_i(θ̂_i)] + [Φ_j(θ_j) − Φ_j(θ̂_j)] + Σ_new (y_i(θ_i) − y_j(θ_j))² / σ²       (agreement)

is the log-likelihood-ratio noncentrality the design can guarantee: whichever of the two is true,
with any parameters the data so far allow, the other mispredicts the new samples by at least that
much after both are refitted. Linearised at θ̂ it is ``dᵀ(Σ + S_i + S_j)⁻¹d``, the expected ΔΦ of
:mod:`~igbt_core.design.criteria`; unlike the linearisation it sees the nonlinear ridges and the
prior bounds of practically non-identifiable parameters — which is where the linearised
criterion was measured to be overconfident. One joint least-squares fit (trust-region
reflective, Jacobian from forward sensitivities) per design, warm-started at the estimates.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

from igbt_core.design.evaluate import added_initial_states, point_rows, run_designs
from igbt_core.design.space import DesignPoint
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Problem

__all__ = ["agreement_gap"]

_FAILED = 1e3  # residual standing in for a failed simulation (rejects the trial step)


def agreement_gap(
    problem_i: Problem,
    x_i: np.ndarray,
    problem_j: Problem,
    x_j: np.ndarray,
    point: DesignPoint,
    noise: NoiseModel,
    *,
    max_nfev: int = 30,
) -> float:
    """Δ of the module docstring (≥ 0; NaN if a rival cannot be simulated on the design at its estimate)."""
    exp = point.experiment
    times = np.union1d(point.sample_times(), [exp.t_end])
    models = (problem_i.model, problem_j.model)
    added = [added_initial_states(m, exp) for m in models]
    p_i = len(x_i)
    start = [
        run_designs(m, x[None, :], [exp], times, sensitivities=False, added=a)
        for m, x, a in zip(models, (x_i, x_j), added, strict=True)
    ]
    if not all(r.ok.all() for r in start):
        return math.nan
    ti, oi = point_rows(point, times, start[0].output_names)
    mean = 0.5 * (start[0].y[0, 0, ti, oi] + start[1].y[0, 0, ti, oi])
    sigma = np.array(
        [float(noise.sigma(start[0].output_names[o], np.array([v]))[0]) for v, o in zip(mean, oi, strict=True)]
    )
    base = [float(_phi(problem_i, x_i)), float(_phi(problem_j, x_j))]
    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def evaluate(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = z.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = _residuals(z, p_i, (problem_i, problem_j), models, added, exp, times, ti, oi, sigma)
        return cache[key]

    lo = np.concatenate([problem_i.log10_bounds()[0], problem_j.log10_bounds()[0]])
    hi = np.concatenate([problem_i.log10_bounds()[1], problem_j.log10_bounds()[1]])
    z0 = np.clip(np.concatenate([x_i, x_j]), lo, hi)
    fit = least_squares(
        lambda z: evaluate(z)[0],
        z0,
        jac=lambda z: evaluate(z)[1],
        bounds=(lo, hi),
        method="trf",
        max_nfev=max_nfev,
        xtol=1e-6,
        ftol=1e-6,
    )
    return float(max(2.0 * fit.cost - base[0] - base[1], 0.0))


def _phi(problem: Problem, x: np.ndarray) -> float:
    out = problem.residuals_and_jacobian(x)
    return float(out[0] @ out[0]) if out is not None else math.inf


def _residuals(z, p_i, problems, models, added, exp, times, ti, oi, sigma):  # type: ignore[no-untyped-def]
    """Stacked residuals [r_i; r_j; (y_i − y_j)/σ] and their block Jacobian in log10 θ."""
    xs = (z[:p_i], z[p_i:])
    blocks_r, blocks_J, ys, Gs = [], [], [], []
    for prob, m, a, x in zip(problems, models, added, xs, strict=True):
        out = prob.residuals_and_jacobian(x)
        run = run_designs(m, x[None, :], [exp], times, sensitivities=True, added=a)
        if out is None or not run.ok.all():
            n = sum(pr.n_measurements for pr in problems) + len(ti)
            return np.full(n, _FAILED), np.zeros((n, z.size))
        blocks_r.append(out[0])
        blocks_J.append(out[1])
        ys.append(run.y[0, 0, ti, oi])
        Gs.append(run.G[0, 0, ti, oi, :])
    m_i, m_j = blocks_r[0].size, blocks_r[1].size
    r = np.concatenate([blocks_r[0], blocks_r[1], (ys[0] - ys[1]) / sigma])
    J = np.zeros((r.size, z.size))
    J[:m_i, :p_i] = blocks_J[0]
    J[m_i : m_i + m_j, p_i:] = blocks_J[1]
    J[m_i + m_j :, :p_i] = Gs[0] / sigma[:, None]
    J[m_i + m_j :, p_i:] = -Gs[1] / sigma[:, None]
    return r, J
