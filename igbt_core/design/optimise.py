"""The optimiser: scipy's differential evolution (seeded Generator, whole generations evaluated as
one batch), then a batched compass-search polish, within a budget of design evaluations.

Infeasible candidates are ranked behind every feasible one by their relative violation
(``INFEASIBLE + violation``; Deb's feasibility rules), so the search moves toward feasibility and
never sees an exception.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import differential_evolution

__all__ = ["INFEASIBLE", "OptimiserSettings", "OptimiserTrace", "optimise"]

INFEASIBLE = 1e12


@dataclass(frozen=True)
class OptimiserSettings:
    """``budget``: candidate designs evaluated in all (each one simulation with sensitivities per
    model and parameter sample); ``polish_fraction`` of it goes to the local polish; ``popsize``:
    candidates per generation (default ``clip(4·dim, 16, 60)``), run for the whole budget (no early
    stop: penalised candidates would pass a relative convergence test); ``exchange``: exchange passes
    on the final design's sampling times; ``search_rtol``: integrator tolerance during the search
    (the final design and the baseline are valued at the default 1e-6; 1e-4 changes sensitivities
    by ~1e-4 relative and halves the cost); ``refit_candidates``: for discrimination, how many of
    the best candidates are judged by refits (the final choice, :mod:`~igbt_core.design.discrimination`)."""

    budget: int = 1500
    polish_fraction: float = 0.15
    popsize: int | None = None
    exchange: int = 3
    search_rtol: float = 1e-4
    refit_candidates: int = 4

    def __post_init__(self) -> None:
        if not 1 <= self.budget <= 1_000_000:
            raise ValueError("budget: must be between 1 and 1000000")
        if not 0 <= self.polish_fraction < 1:
            raise ValueError("polish_fraction: must be in [0, 1)")
        if self.popsize is not None and self.popsize < 5:
            raise ValueError("popsize: must be at least 5")


@dataclass(frozen=True)
class OptimiserTrace:
    """The best vector, its objective (minimised), evaluations used and generations run."""

    x: np.ndarray
    fun: float
    n_eval: int
    generations: int
    polish_eval: int
    population: np.ndarray  # (n, d) the last DE population (for a final re-ranking)
    energies: np.ndarray  # (n,)


def optimise(
    fun: Callable[[np.ndarray], np.ndarray],
    lower: np.ndarray,
    upper: np.ndarray,
    settings: OptimiserSettings,
    rng: np.random.Generator,
    x0: np.ndarray | None = None,
) -> OptimiserTrace:
    """Minimise ``fun`` (a batch ``Z`` (n, d) → (n,)) over the box within ``settings.budget`` evaluations."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    d = lower.size
    count = {"n": 0}

    def batch(Z: np.ndarray) -> np.ndarray:
        Z = np.atleast_2d(Z)
        count["n"] += Z.shape[0]
        return np.asarray(fun(Z), dtype=float)

    if d == 0:
        f = float(batch(np.zeros((1, 0)))[0])
        return OptimiserTrace(np.zeros(0), f, count["n"], 0, 0, np.zeros((1, 0)), np.array([f]))
    free = upper > lower
    pop = settings.popsize or int(np.clip(4 * int(free.sum()), 16, 60))
    de_budget = max(pop, int(settings.budget * (1 - settings.polish_fraction)))
    maxiter = max(0, de_budget // pop - 1)
    bounds = [(lo, hi if hi > lo else lo + 1e-12) for lo, hi in zip(lower, upper, strict=True)]
    init = _initial_population(pop, lower, upper, rng, x0)
    res = differential_evolution(
        lambda X: batch(X.T),
        bounds,
        maxiter=maxiter,
        popsize=pop,
        init=init,
        tol=0.0,  # penalised (infeasible) energies would look "converged" to the relative test: run the budget
        rng=rng,
        polish=False,
        updating="deferred",
        vectorized=True,
    )
    best_x, best_f = np.asarray(res.x, float), float(res.fun)
    generations = int(res.nit)
    polish_budget = settings.budget - count["n"]
    before = count["n"]
    if polish_budget >= 2 * d and best_f < INFEASIBLE:
        best_x, best_f = _polish(batch, best_x, best_f, bounds, polish_budget)
    return OptimiserTrace(
        best_x,
        best_f,
        count["n"],
        generations,
        count["n"] - before,
        np.asarray(getattr(res, "population", best_x[None, :])),
        np.asarray(getattr(res, "population_energies", [best_f])),
    )


def _initial_population(
    pop: int, lower: np.ndarray, upper: np.ndarray, rng: np.random.Generator, x0: np.ndarray | None
) -> np.ndarray:
    """A Latin hypercube of ``pop`` points in the box (``x0`` replaces the first, when given)."""
    d = lower.size
    u = (rng.permuted(np.tile(np.arange(pop), (d, 1)), axis=1).T + rng.random((pop, d))) / pop
    P = lower + u * (upper - lower)
    if x0 is not None:
        P[0] = np.clip(np.asarray(x0, float), lower, upper)
    return P


def _polish(
    batch: Callable[[np.ndarray], np.ndarray],
    x: np.ndarray,
    f: float,
    bounds: list[tuple[float, float]],
    budget: int,
    step: float = 0.05,
    min_step: float = 1e-3,
) -> tuple[np.ndarray, float]:
    """Batched compass (pattern) search from ``x``: all 2·d moves ``x ± h·w_i e_i`` (``w`` the box
    widths) are evaluated as one batch; move to the best improving one, else halve ``h``; stop at
    ``min_step`` or when the next batch would exceed ``budget`` evaluations. Derivative-free, since
    the chosen sampling times make the criterion piecewise smooth."""
    lo = np.array([b[0] for b in bounds])
    hi = np.array([b[1] for b in bounds])
    width = hi - lo
    free = np.flatnonzero(width > 1e-9)
    used, h = 0, step
    while h >= min_step and used + 2 * free.size <= budget and free.size:
        moves = np.repeat(x[None, :], 2 * free.size, axis=0)
        moves[np.arange(free.size), free] += h * width[free]
        moves[free.size + np.arange(free.size), free] -= h * width[free]
        moves = np.clip(moves, lo, hi)
        vals = batch(moves)
        used += moves.shape[0]
        k = int(np.argmin(vals))
        if vals[k] < f - 1e-12 * max(1.0, abs(f)):
            x, f = moves[k], float(vals[k])
        else:
            h *= 0.5
    return x, f
