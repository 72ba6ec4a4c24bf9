"""Refitting a model (the baseline or a candidate) with the same care: warm starts plus LHS starts.

Every refit runs local refinements (bounds: the prior) from the given warm starts and
``budget.n_starts`` LHS starts in a box around the estimate; the best run is the fit. The
ranking refits single samples, which run faster on one numba thread (:func:`serial_numba`), and
compiles the candidates' kernels ahead in a background thread (:func:`precompile`).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from igbt_core.estimation.problem import Problem
from igbt_core.estimation.refinement import Tracker, lhs_starts, local_refine
from igbt_core.models.spec import ModelSpec
from igbt_core.simulate.batch import compile_model
from igbt_core.simulate.initial_states import extend_experiments

__all__ = ["Fit", "RefitBudget", "precompile", "problem_for", "refit", "serial_numba", "start_box", "typical_states"]


@dataclass(frozen=True)
class RefitBudget:
    """How carefully every model (baseline and candidates alike) is refitted.

    ``n_starts``: LHS starts besides a candidate's two warm starts (the estimate with the new
    parameters neutral, and mid-prior); the baseline gets ``n_starts + 1`` LHS starts instead.
    ``max_nfev``: evaluations per local run. ``box_log10``: half-width in decades of the start
    box around the estimate (new parameters: their prior range). ``max_seconds``: evaluate no
    further candidates after this wall time. ``tol``: the local solver's x/f/g tolerance (1e-6
    resolves Φ to about 1e-4, plenty for ΔΦ).
    """

    n_starts: int = 3
    max_nfev: int = 100
    box_log10: float = 1.0
    max_seconds: float | None = None
    tol: float = 1e-6

    def __post_init__(self) -> None:
        if not 0 <= self.n_starts <= 100:
            raise ValueError("n_starts: must be between 0 and 100")
        if not 5 <= self.max_nfev <= 5000:
            raise ValueError("max_nfev: must be between 5 and 5000")
        if not (math.isfinite(self.box_log10) and self.box_log10 > 0):
            raise ValueError("box_log10: must be a positive number")


@dataclass(frozen=True)
class Fit:
    """A multi-start refit: best log10 θ (p,), Φ, evaluations, wall seconds and the Φ of every start."""

    x: np.ndarray
    phi: float
    n_eval: int
    seconds: float
    start_phi: tuple[float, ...]


@contextmanager
def serial_numba() -> Iterator[None]:
    """Single-sample simulations run faster on one thread (no parallel wake-up); restored after."""
    try:
        import numba

        old = numba.get_num_threads()
        numba.set_num_threads(1)
    except Exception:  # pragma: no cover - numba without threading layer
        yield
        return
    try:
        yield
    finally:
        numba.set_num_threads(old)


def precompile(specs: Sequence[ModelSpec]) -> threading.Thread:
    """Compile the candidates' kernels (states, then sensitivities) in a background thread, so that
    a never-seen variant compiles while earlier candidates are refitted (a cached one loads at once)."""

    def work() -> None:
        for spec in specs:
            try:
                compile_model(spec).sensitivity_kernels()
            except Exception:  # noqa: BLE001 - the candidate's own evaluation reports the error
                continue

    thread = threading.Thread(target=work, name="igbt-precompile", daemon=True)
    thread.start()
    return thread


def problem_for(spec: ModelSpec, problem: Problem) -> Problem:
    """``problem`` with another model: same data and noise, experiments given added states' x0."""
    return Problem(
        spec,
        extend_experiments(spec, problem.experiments),
        problem.measurements,
        problem.noise,
        options=problem.options,
    )


def refit(
    problem: Problem,
    warm: Sequence[np.ndarray],
    box_lo: np.ndarray,
    box_hi: np.ndarray,
    budget: RefitBudget,
    rng: np.random.Generator,
) -> Fit:
    """Local runs from the warm starts and ``n_starts`` LHS starts in the box; bounds = prior."""
    t0 = time.perf_counter()
    lo, hi = problem.log10_bounds()
    starts = [np.clip(np.asarray(w, float), lo, hi) for w in warm]
    if budget.n_starts:
        starts += list(lhs_starts(budget.n_starts, box_lo, box_hi, rng))
    tracker = Tracker()
    best_x, best_phi, phis = starts[0], math.inf, []
    for s in starts:
        run = local_refine(problem, s, lo, hi, tracker, max_nfev=budget.max_nfev, tol=budget.tol)
        phis.append(float(run.phi))
        if run.phi < best_phi:
            best_x, best_phi = np.asarray(run.x), float(run.phi)
    return Fit(np.asarray(best_x), best_phi, tracker.n_eval, time.perf_counter() - t0, tuple(phis))


def start_box(
    problem: Problem, center: np.ndarray, width: float, fixed_box: tuple[np.ndarray, np.ndarray] | None
) -> tuple[np.ndarray, np.ndarray]:
    """The LHS box in log10: ``fixed_box`` or ``center ± width``, within the prior bounds."""
    lo, hi = problem.log10_bounds()
    if fixed_box is not None:
        return np.maximum(lo, fixed_box[0]), np.minimum(hi, fixed_box[1])
    return np.maximum(lo, center - width), np.minimum(hi, center + width)


def typical_states(problem: Problem, x: np.ndarray) -> dict[str, float]:
    """Mean predicted states over the fit data (for warm starts such as Contois')."""
    res = problem.simulate(10.0**x)
    out: dict[str, float] = {}
    if not res.feasible[0]:
        return out
    for k, s in enumerate(res.state_names):
        out[s] = float(np.nanmean(res.x[0, :, :, k]))
    return out
