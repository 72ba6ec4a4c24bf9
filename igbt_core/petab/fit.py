"""Multi-start maximum likelihood for an imported PEtab problem (L-BFGS-B on the parameter scales).

Starts are drawn uniformly on each parameter's scale (lin/log/log10) within its bounds, PEtab's
default for starting points; each local run uses the gradient from igbt's forward sensitivities.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from igbt_core.petab.problem import ImportedProblem
from igbt_core.simulate import SimOptions

__all__ = ["MultiStartResult", "LocalResult", "multistart"]

_FAILED = 1e12  # −llh of a simulation that failed (finite, so L-BFGS-B backs off instead of stopping)


@dataclass(frozen=True)
class LocalResult:
    start: np.ndarray  # linear scale
    theta: np.ndarray  # linear scale
    nllh: float
    evaluations: int
    message: str


@dataclass(frozen=True)
class MultiStartResult:
    best: LocalResult
    runs: tuple[LocalResult, ...]  # sorted by nllh
    seconds: float


def _to_scale(theta: np.ndarray, scales: tuple[str, ...]) -> np.ndarray:
    out = np.array(theta, dtype=float)
    for i, s in enumerate(scales):
        if s == "log10":
            out[i] = math.log10(theta[i])
        elif s == "log":
            out[i] = math.log(theta[i])
    return out


def _from_scale(z: np.ndarray, scales: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """θ and dθ/dz."""
    theta = np.array(z, dtype=float)
    dtheta = np.ones_like(theta)
    for i, s in enumerate(scales):
        if s == "log10":
            theta[i] = 10.0 ** z[i]
            dtheta[i] = theta[i] * math.log(10.0)
        elif s == "log":
            theta[i] = math.exp(z[i])
            dtheta[i] = theta[i]
    return theta, dtheta


def multistart(
    problem: ImportedProblem,
    n_starts: int,
    rng: np.random.Generator,
    *,
    options: SimOptions | None = None,
    maxiter: int = 500,
) -> MultiStartResult:
    """Minimise −llh from ``n_starts`` points drawn with ``rng`` in the scaled prior box."""
    from scipy.optimize import minimize

    if n_starts < 1:
        raise ValueError("n_starts must be at least 1")
    opts = options or SimOptions(rtol=1e-8, atol=1e-10, max_steps=50_000)
    lo = _to_scale(problem.lower, problem.scales)
    hi = _to_scale(problem.upper, problem.scales)
    t0 = time.perf_counter()
    runs = []
    for _ in range(n_starts):
        z0 = rng.uniform(lo, hi)
        count = [0]

        def objective(z: np.ndarray, count: list[int] = count) -> tuple[float, np.ndarray]:
            count[0] += 1
            theta, dtheta = _from_scale(z, problem.scales)
            result = problem.likelihood(theta, gradient=True, options=opts)
            if not math.isfinite(result.llh) or result.gradient is None or not np.all(np.isfinite(result.gradient)):
                return _FAILED, np.zeros_like(z)
            return -result.llh, -result.gradient * dtheta

        res = minimize(
            objective, z0, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)), options={"maxiter": maxiter}
        )
        theta, _ = _from_scale(res.x, problem.scales)
        runs.append(LocalResult(_from_scale(z0, problem.scales)[0], theta, float(res.fun), count[0], str(res.message)))
    runs.sort(key=lambda r: r.nllh)
    return MultiStartResult(runs[0], tuple(runs), time.perf_counter() - t0)
