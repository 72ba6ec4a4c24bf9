"""Stage 2 refinement inside a box (log10 θ): gradient multi-start and a GA hybrid.

* ``least_squares``: scipy's trust-region reflective solver on r(θ) with the Jacobian from
  forward sensitivities and bounds in log10 (the default local solver).
* ``gradient``: an fmincon-like bound-constrained quasi-Newton solver (L-BFGS-B) on Φ with the
  analytic gradient ∇Φ = −2 Σ (y^M − y)ᵀ C⁻¹ ∂y/∂θ (eq 6 with the correct sign).
* ``ga_hybrid``: an evolutionary population search (scipy ``differential_evolution``:
  mutation, crossover and selection on a population of ``n_pop`` evaluated as one batch per
  generation, explicit ``numpy.random.Generator``), then local refinement of the best.

Every run counts objective evaluations as the paper does (eqs 21–22): one evaluation is one
Φ evaluation = one simulation of the fit experiments; state-only and sensitivity simulations
are also counted separately, and the best-so-far Φ is recorded against the evaluation count.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import differential_evolution, least_squares, minimize

from igbt_core.estimation.problem import Problem
from igbt_core.estimation.sampling import latin_hypercube_log10

__all__ = ["LocalRun", "RefinementResult", "local_refine", "multistart", "ga_hybrid", "Tracker"]

_PENALTY = 1e6  # residual magnitude standing in for a failed simulation (rejects the trial step)


@dataclass
class Tracker:
    """Evaluation accounting and the convergence history (best Φ after each evaluation)."""

    budget: int | None = None  # max objective evaluations (None: unlimited)
    n_eval: int = 0
    best_phi: float = math.inf
    best_x: np.ndarray | None = None
    history: list[tuple[int, float]] = field(default_factory=list)

    def remaining(self) -> int:
        return (self.budget - self.n_eval) if self.budget is not None else 10**9

    def record(self, x: np.ndarray, phi: float, count: int = 1) -> None:
        self.n_eval += count
        if phi < self.best_phi:
            self.best_phi = float(phi)
            self.best_x = np.array(x, dtype=float)
        self.history.append((self.n_eval, self.best_phi))


class _BudgetExhaustedError(Exception):
    pass


@dataclass(frozen=True)
class LocalRun:
    x0: np.ndarray  # log10 start
    x: np.ndarray  # log10 result
    phi: float
    n_eval: int  # objective evaluations of this run (fmincon's funcCount analogue)
    n_jac: int
    status: str


@dataclass(frozen=True)
class RefinementResult:
    x: np.ndarray  # best log10 θ
    phi: float
    runs: tuple[LocalRun, ...]
    n_eval: int
    history: tuple[tuple[int, float], ...]
    seconds: float

    @property
    def theta(self) -> np.ndarray:
        return 10.0**self.x


def non_finite_residuals_message(problem: Problem, out: tuple[np.ndarray, np.ndarray] | None, limit: int = 5) -> str:
    """What to say when the residuals at the start are not finite: the measurements at fault
    (experiment, t, output, value, σ), at most ``limit`` of them, so the data can be excluded."""
    if out is None:
        return "residuals are not finite in the initial point"
    bad = np.flatnonzero(~np.isfinite(out[0]))
    parts = []
    for k in bad[:limit]:
        exp = problem.fit_experiments[int(problem.e_idx[k])]
        parts.append(f"{exp.id} t={exp.t_out[int(problem.t_idx[k])]:g} {problem.output_names[int(problem.o_idx[k])]}"
                     f" value={problem.y_meas[k]:g} sigma={problem.sigma[k]:g}")
    more = f" and {bad.size - limit} more" if bad.size > limit else ""
    return f"residuals are not finite at {bad.size} measurement(s): {'; '.join(parts)}{more}"


class _TrfResiduals:
    """``fun``/``jac`` of one TRF run with evaluation accounting (``counts``, ``tracker``, ``cap``).

    ``every == 1``: TRF asks for jac(x) at almost every point it evaluates (measured: 515 of 553),
    so one sensitivity simulation serves both; the states step exactly as in a state-only run.
    ``every == k > 1``: r from a state-only simulation; at an accepted point J is exact on every
    k-th call (and on the first, or after a failed simulation), else J + (Δr − J Δx) Δxᵀ / ΔxᵀΔx."""

    def __init__(self, problem: Problem, tracker: Tracker, cap: int, counts: dict[str, int], every: int) -> None:
        if every < 1:
            raise ValueError("jacobian_every must be ≥ 1")
        self.problem, self.tracker, self.cap, self.counts, self.every = problem, tracker, cap, counts, every
        self.last_key = b""
        self.last_out: tuple[np.ndarray, np.ndarray] | None = None  # (r, J) or (r, empty) of the last point
        self.accepted = 0
        self.J: np.ndarray | None = None
        self.x_prev: np.ndarray | None = None
        self.r_prev: np.ndarray | None = None

    def fun(self, x: np.ndarray) -> np.ndarray:
        if self.counts["f"] >= self.cap:
            raise _BudgetExhaustedError
        self.counts["f"] += 1
        p = self.problem
        if self.every == 1:
            out = p.residuals_and_jacobian(x)
        else:
            sim = p.simulate(10.0 ** np.asarray(x, dtype=float))
            out = (p.residuals_from(sim.y)[0], np.empty((0, 0))) if sim.feasible[0] else None
        self.last_key, self.last_out = x.tobytes(), out
        if out is None:
            self.tracker.record(x, math.inf)
            return np.full(p.n_measurements, _PENALTY)
        r = out[0]
        self.tracker.record(x, float(r @ r))
        return r

    def jac(self, x: np.ndarray) -> np.ndarray:
        self.counts["j"] += 1
        here = self.last_out if x.tobytes() == self.last_key else None
        if self.every == 1:
            out = here if here is not None else self.problem.residuals_and_jacobian(x)
            return out[1] if out is not None else np.zeros((self.problem.n_measurements, x.size))
        self.accepted += 1
        r = here[0] if here is not None else None
        J, x_prev, r_prev = self.J, self.x_prev, self.r_prev
        dx = x - x_prev if x_prev is not None else np.zeros_like(x)
        if J is not None and r is not None and r_prev is not None and self.accepted % self.every and dx @ dx > 0:
            J = J + np.outer((r - r_prev) - J @ dx, dx) / float(dx @ dx)
        else:
            out = self.problem.residuals_and_jacobian(x)
            J = out[1] if out is not None else np.zeros((self.problem.n_measurements, x.size))
            r = out[0] if out is not None else None
        self.J, self.x_prev, self.r_prev = J, np.array(x, dtype=float), r
        return J


def _best_or(tracker: Tracker, x0: np.ndarray) -> np.ndarray:
    return tracker.best_x if tracker.best_x is not None else x0


def local_refine(
    problem: Problem,
    x0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    tracker: Tracker,
    *,
    solver: str = "least_squares",
    max_nfev: int = 200,
    tol: float = 1e-8,
    x_scale: float | str = "jac",
    jacobian_every: int = 1,
) -> LocalRun:
    """One local run from ``x0`` (log10) within [lower, upper] (log10).

    ``jacobian_every`` (TRF only): 1 computes r and J from one forward-sensitivity simulation at
    every evaluated point; k > 1 evaluates r by a state-only simulation (≈ 7× cheaper on the case
    study), computes the exact J at every k-th accepted point and updates it by Broyden's rank-1
    formula in between, then finishes with exact Jacobians from where that run stopped (so it
    terminates on the same tests). See :class:`_TrfResiduals`.

    ``x_scale`` is the TRF's variable scaling: ``"jac"`` (scipy's column norms of the Jacobian) or
    a number (every log10 θ on one scale: the variables are already decades). On the case study
    ``1.0`` converges to the same Φ in fewer evaluations: with ``"jac"`` the near-non-identifiable
    product parameters get tiny column norms and the trust region crawls along their ridge
    (docs/benchmarks.md, ``igbt bench reproduce``)."""
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    width = hi - lo
    fixed = width <= 0
    lo_eff = np.where(fixed, lo - 1e-12, lo)
    hi_eff = np.where(fixed, hi + 1e-12, hi)
    x0 = np.clip(np.asarray(x0, float), lo_eff, hi_eff)
    counts = {"f": 0, "j": 0}
    cap = min(max_nfev, tracker.remaining())
    if cap <= 0:
        return LocalRun(x0, x0, math.inf, 0, 0, "budget exhausted")
    res_fn = _TrfResiduals(problem, tracker, cap, counts, jacobian_every)

    status = "converged"
    if solver == "least_squares":

        def trf(start: np.ndarray, nfev: int) -> Any:
            return least_squares(
                res_fn.fun,
                start,
                jac=res_fn.jac,
                bounds=(lo_eff, hi_eff),
                method="trf",
                x_scale=x_scale,
                xtol=tol,
                ftol=tol,
                gtol=tol,
                max_nfev=nfev,
            )

        try:
            res = trf(x0, cap)
            if jacobian_every > 1 and not np.all(res.fun == _PENALTY) and counts["f"] < cap:
                res_fn.every = 1  # the last steps on exact Jacobians: same termination as without reuse
                res = trf(res.x, cap - counts["f"])
            x, status, phi = res.x, str(res.message), 2.0 * float(res.cost)
            if np.all(res.fun == _PENALTY):
                phi = math.inf
        except _BudgetExhaustedError:
            x, status, phi = _best_or(tracker, x0), "budget exhausted", tracker.best_phi
        except ValueError as exc:  # scipy: "Residuals are not finite in the initial point"
            if "not finite" not in str(exc):
                raise
            raise ValueError(non_finite_residuals_message(problem, res_fn.last_out)) from None
    elif solver == "gradient":

        def fg(x: np.ndarray) -> tuple[float, np.ndarray]:
            if counts["f"] >= cap:
                raise _BudgetExhaustedError
            counts["f"] += 1
            counts["j"] += 1
            out = problem.gradient(x)
            if out is None:
                tracker.record(x, math.inf)
                return 1e12, np.zeros_like(x)
            tracker.record(x, out[0])
            return out

        try:
            res = minimize(
                fg,
                x0,
                jac=True,
                method="L-BFGS-B",
                bounds=list(zip(lo_eff, hi_eff, strict=True)),
                options={"maxfun": cap, "ftol": tol * 1e-3, "gtol": tol},
            )
            x, status, phi = res.x, str(res.message), float(res.fun) if res.fun < 1e12 else math.inf
        except _BudgetExhaustedError:
            x, status, phi = _best_or(tracker, x0), "budget exhausted", tracker.best_phi
    else:
        raise ValueError(f"solver must be 'least_squares' or 'gradient', not {solver!r}")
    return LocalRun(np.asarray(x0), np.asarray(x), phi, counts["f"], counts["j"], status)


def multistart(
    problem: Problem,
    starts: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    solver: str = "least_squares",
    max_nfev: int = 200,
    budget: int | None = None,
    tracker: Tracker | None = None,
    x_scale: float | str = "jac",
    jacobian_every: int = 1,
) -> RefinementResult:
    """Local runs from each row of ``starts`` (log10), best kept (M1, M3, M5)."""
    t0 = time.perf_counter()
    tracker = tracker or Tracker(budget=budget)
    runs = []
    for x0 in np.atleast_2d(starts):
        if tracker.remaining() <= 0:
            break
        runs.append(local_refine(problem, x0, lower, upper, tracker, solver=solver, max_nfev=max_nfev,
                                 x_scale=x_scale, jacobian_every=jacobian_every))
    best = min(runs, key=lambda r: r.phi) if runs else None
    x = best.x if best is not None else np.asarray(starts)[0]
    return RefinementResult(
        x=np.asarray(x),
        phi=best.phi if best else math.inf,
        runs=tuple(runs),
        n_eval=tracker.n_eval,
        history=tuple(tracker.history),
        seconds=time.perf_counter() - t0,
    )


def lhs_starts(n: int, lower: np.ndarray, upper: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``n`` LHS start points (log10) in the box [lower, upper] given in log10."""
    lo, hi = 10.0 ** np.asarray(lower), 10.0 ** np.asarray(upper)
    return np.log10(latin_hypercube_log10(n, lo, hi, rng, allow_degenerate=True))


def ga_hybrid(
    problem: Problem,
    lower: np.ndarray,
    upper: np.ndarray,
    rng: np.random.Generator,
    *,
    n_pop: int = 20,
    n_gen: int = 10,
    solver: str = "least_squares",
    max_nfev: int = 200,
    budget: int | None = None,
    x_scale: float | str = "jac",
    jacobian_every: int = 1,
) -> RefinementResult:
    """Population search over [lower, upper] (log10), then local refinement of the best (M2, M4, M6).

    The population (``n_pop`` LHS points) is evaluated as one batched simulation per
    generation; ``n_gen`` generations give N_GA = n_pop · n_gen evaluations (eq 22).
    """
    t0 = time.perf_counter()
    tracker = Tracker(budget=budget)
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    fixed = hi - lo <= 0
    lo_eff = np.where(fixed, lo - 1e-9, lo)
    hi_eff = np.where(fixed, hi + 1e-9, hi)
    init = lhs_starts(n_pop, lo_eff, hi_eff, rng)

    def batch(xs: np.ndarray) -> np.ndarray:  # xs (d, S)
        pts = xs.T
        if tracker.remaining() < pts.shape[0]:
            return np.full(pts.shape[0], np.inf)
        res = problem.simulate(10.0**pts)
        phi, _ = problem.objectives_from(res.y)
        phi = np.where(res.feasible & np.isfinite(phi), phi, 1e12)
        for p, v in zip(pts, phi, strict=True):
            tracker.record(p, float(v))
        return phi

    differential_evolution(
        batch,
        list(zip(lo_eff, hi_eff, strict=True)),
        init=init,
        maxiter=max(n_gen - 1, 0),
        popsize=1,
        rng=rng,
        polish=False,
        vectorized=True,
        updating="deferred",
        tol=0.0,
        atol=0.0,
    )
    start = tracker.best_x if tracker.best_x is not None else init[0]
    run = local_refine(
        problem, start, lo, hi, tracker, solver=solver, max_nfev=max_nfev, x_scale=x_scale,
        jacobian_every=jacobian_every,
    )
    best_x, best_phi = (run.x, run.phi) if run.phi <= tracker.best_phi else (tracker.best_x, tracker.best_phi)
    return RefinementResult(
        x=np.asarray(best_x),
        phi=float(best_phi),
        runs=(run,),
        n_eval=tracker.n_eval,
        history=tuple(tracker.history),
        seconds=time.perf_counter() - t0,
    )
