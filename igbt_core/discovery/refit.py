"""Refitting a model (the baseline or a candidate) with the same care: warm starts plus LHS starts.

Every refit runs local refinements (bounds: the prior) from the given warm starts and
``budget.n_starts`` LHS starts in a box around the estimate; the best run is the fit. The
ranking refits single samples, which run faster on one numba thread (:func:`serial_numba`), and
compiles the candidates' kernels ahead in a background thread or a child process (:func:`precompile`).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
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

__all__ = [
    "Fit", "PRECOMPILE_MODES", "Precompiler", "RefitBudget", "precompile", "problem_for", "refit", "serial_numba",
    "start_box", "typical_states",
]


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


#: how :func:`precompile` compiles ahead (``IGBT_PRECOMPILE`` overrides the default "thread": on the
#: shared 2-core machine the child process did not pay, docs/benchmarks.md)
PRECOMPILE_MODES = ("process", "thread", "off")


class Precompiler:
    """Candidates' kernels compiled ahead of their refits, in candidate order.

    ``"process"``: a child process (``python -m igbt_core.discovery._precompile_worker``) compiles
    them into the shared on-disk caches while this process refits — on a second core, without
    this process's GIL. :meth:`wait` blocks until candidate ``i`` is on disk when the child has
    started it, so that :func:`~igbt_core.simulate.batch.compile_model` loads it instead of
    compiling it twice; when the child is behind, this process compiles ``i`` itself and the
    child, reaching it later, loads it from the cache (two compilers, one from each side).
    ``"thread"`` (the default): a background thread in this process. ``"off"``: each
    candidate compiles when first simulated. A child that fails to start or dies falls back to
    compiling here.
    """

    def __init__(self, specs: Sequence[ModelSpec], mode: str | None = None, timeout: float = 300.0) -> None:
        mode = mode or os.environ.get("IGBT_PRECOMPILE", "thread")
        if mode not in PRECOMPILE_MODES:
            raise ValueError(f"precompile mode must be one of {', '.join(PRECOMPILE_MODES)}, not {mode!r}")
        self.specs = list(specs)
        self.timeout = timeout
        self.seconds: dict[int, float] = {}  # compile seconds per candidate, from the child
        self._done = [threading.Event() for _ in self.specs]
        self._started = [threading.Event() for _ in self.specs]
        self._proc: subprocess.Popen[str] | None = None
        self.mode = mode
        if mode == "process" and self.specs:
            try:
                self._start_process()
            except OSError:
                self.mode = "thread"
        if self.mode == "thread":
            threading.Thread(target=self._compile_here, name="igbt-precompile", daemon=True).start()
        elif self.mode == "off" or not self.specs:
            for e in self._done:
                e.set()

    def _start_process(self) -> None:
        proc = subprocess.Popen(
            [sys.executable, "-m", "igbt_core.discovery._precompile_worker"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            env=os.environ.copy(),
        )
        self._proc = proc
        assert proc.stdin is not None
        for i, spec in enumerate(self.specs):
            proc.stdin.write(json.dumps({"i": i, "spec": spec.to_json()}) + "\n")
        proc.stdin.close()  # the child ends after the last candidate
        threading.Thread(target=self._read, args=(proc,), name="igbt-precompile-reader", daemon=True).start()

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        try:
            for line in proc.stdout:
                msg = json.loads(line)
                if "start" in msg:
                    self._started[int(msg["start"])].set()
                if "i" in msg:
                    self.seconds[int(msg["i"])] = float(msg["seconds"])
                    self._done[int(msg["i"])].set()
        except (ValueError, OSError):  # pragma: no cover - a garbled or closed pipe: compile here
            pass
        finally:
            for e in self._done:  # the child ended (or died): whatever is left compiles here
                e.set()
            for e in self._started:
                e.set()

    def _compile_here(self) -> None:
        for spec, done in zip(self.specs, self._done, strict=True):
            try:
                compile_model(spec).sensitivity_kernels()
            except Exception:  # noqa: BLE001 - the candidate's own evaluation reports the error
                pass
            finally:
                done.set()

    def wait(self, index: int) -> None:
        """Process mode: block until candidate ``index`` is compiled if the child has started it
        (else return at once: it compiles here on first use). The thread mode's kernels are shared
        in memory and wait on their own lock."""
        if self.mode == "process" and 0 <= index < len(self._done) and self._started[index].is_set():
            self._done[index].wait(self.timeout)

    def close(self) -> None:
        """Stop a child still compiling (candidates left unevaluated, e.g. by the time budget)."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(5)
            except subprocess.TimeoutExpired:  # pragma: no cover
                self._proc.kill()


def precompile(specs: Sequence[ModelSpec], mode: str | None = None) -> Precompiler:
    """Compile the candidates' kernels (states, then sensitivities) ahead of their refits, so that
    a never-seen variant compiles while earlier candidates are refitted (a cached one loads at once);
    see :class:`Precompiler` for the modes."""
    return Precompiler(specs, mode)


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
