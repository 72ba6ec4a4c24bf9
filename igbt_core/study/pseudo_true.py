"""Pseudo-true parameters (paper eq 19) and the practically identifiable subset.

``θ^pseudo = argmin_Θ Φ_PI(θ; y^plant,clean)``: the candidate model (eqs 11–17) fitted to the
noise-free plant data (eq 18) of AV1 and AV2, weighted with σ = a·|y| + b at the clean values.
:func:`thorough_fit` is the global + local search (many LHS starts of tightly converged
least-squares TRF over the full prior box, a large GA hybrid, then a polish of the best);
:func:`pseudo_true` applies it to the clean problem and adds the evidence that it found the
global optimum, the spread of the parameters over the starts that reached it, and a local
practical identifiability analysis (FIM, :func:`fim_analysis`).

Rule for the *practically identifiable subset*: parameter j is practically identifiable when its
first-order relative standard error at θ^pseudo, ``RSE_j = ln(10)·sqrt([(JᵀJ)⁻¹]_jj)`` with
``J = ∂r/∂log10θ`` the σ-weighted residual Jacobian (forward sensitivities) on the clean data,
i.e. the standard error a fit to data with the Table II noise would have, is below 50 %.

:func:`noisy_optimum` runs the same search on the noisy data: its Φ is the reference global
optimum Φ* for objective gaps. Results are cached as JSON (:func:`load_or_compute`).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from igbt_core.estimation.metrics import nrmse_table, nrmse_total
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Problem, measurements_from_tables
from igbt_core.estimation.refinement import Tracker, ga_hybrid, lhs_starts, local_refine
from igbt_core.identifiability import practical
from igbt_core.identifiability.practical import RSE_THRESHOLD
from igbt_core.models.builtin import fedbatch
from igbt_core.simulate import compile_model, prepare, simulate
from igbt_core.simulate.experiment import Experiment
from igbt_core.study.casestudy import OUTPUTS, case_study, experiments, load_data

__all__ = [
    "RESULTS_DIR",
    "PSEUDO_TRUE_PATH",
    "NOISY_OPTIMUM_PATH",
    "RSE_THRESHOLD",
    "case_study_problem",
    "Predictor",
    "thorough_fit",
    "fim_analysis",
    "pseudo_true",
    "noisy_optimum",
    "SearchEffort",
    "CLEAN_EFFORT",
    "NOISY_EFFORT",
    "load_or_compute",
]

RESULTS_DIR = Path(__file__).resolve().parents[2] / "docs" / "results"
PSEUDO_TRUE_PATH = RESULTS_DIR / "pseudo_true.json"
NOISY_OPTIMUM_PATH = RESULTS_DIR / "noisy_optimum.json"
EVALUATED_EXPERIMENTS = ("AV1", "AV2", "CV")


def case_study_problem(kind: str = "noisy") -> Problem:
    """Φ_PI on AV1 + AV2 (``kind`` "noisy" or "clean" data); CV is passed as a validation experiment."""
    exps = experiments()
    data = load_data(kind)
    fit = {e.id: data[e.id] for e in exps if e.role == "fit"}
    return Problem(fedbatch(), exps, measurements_from_tables(fit), NoiseModel.case_study())


class Predictor:
    """Simulate θ on AV1, AV2 and CV at the sampling times; NRMSE (eqs 23–24) vs measured data."""

    def __init__(self, kind: str = "noisy") -> None:
        self.model = fedbatch()
        self.compiled = compile_model(self.model)
        self.experiments: tuple[Experiment, ...] = tuple(experiments())
        self.prepared = prepare(self.compiled, self.experiments, self.model.constants)
        data = load_data(kind)
        self.measured = {e.id: {o: np.asarray(data[e.id][o]) for o in OUTPUTS} for e in self.experiments}
        for e in self.experiments:
            if not np.allclose(np.sort(e.t_out), data[e.id]["t"]):
                raise ValueError(f"sampling times of {e.id} differ between protocol and data")

    def tables(self, theta: np.ndarray) -> dict[str, dict[str, np.ndarray]] | None:
        """``{exp: {output: y(t_k)}}`` for linear ``theta``; None if a simulation failed."""
        res = simulate(self.compiled, np.asarray(theta, float), self.prepared)
        if not res.feasible[0]:
            return None
        return {e.id: {o: res.trajectory(0, e.id)[o] for o in OUTPUTS} for e in self.experiments}

    def nrmse(self, theta: np.ndarray) -> tuple[dict[str, dict[str, float]], float]:
        """NRMSE_{e,ℓ} table and NRMSE_total over AV1, AV2, CV (inf tables if θ fails)."""
        pred = self.tables(theta)
        if pred is None:
            return {e: dict.fromkeys(OUTPUTS, math.inf) for e in self.measured}, math.inf
        table = nrmse_table(pred, self.measured)
        return table, nrmse_total(table, EVALUATED_EXPERIMENTS)

    def dense(self, theta: np.ndarray, n: int = 161) -> dict[str, dict[str, list[float]]]:
        """Trajectories on a dense grid (0 … t_end) of every experiment, for figures."""
        exps = [e.with_t_out(np.linspace(0.0, e.t_end, n).tolist()) for e in self.experiments]
        res = simulate(self.compiled, np.asarray(theta, float), exps, constants=self.model.constants)
        out: dict[str, dict[str, list[float]]] = {}
        for e in exps:
            tr = res.trajectory(0, e.id)
            out[e.id] = {k: [float(v) for v in tr[k]] for k in ("t", *OUTPUTS)}
        return out


def _quantiles(values: np.ndarray) -> dict[str, float | int]:
    v = values[np.isfinite(values)]
    out: dict[str, float | int] = {"n_finite": int(v.size), "n_failed": int(values.size - v.size)}
    if v.size:
        for name, q in (("min", 0), ("q10", 10), ("q25", 25), ("median", 50), ("q75", 75), ("q90", 90), ("max", 100)):
            out[name] = float(np.percentile(v, q))
    return out


def thorough_fit(
    problem: Problem,
    rng: np.random.Generator,
    *,
    n_starts: int = 500,
    ga_pop: int = 1000,
    ga_gen: int = 500,
    tol: float = 1e-12,
    max_nfev: int = 2000,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Global + local minimisation of Φ_PI over the full prior box (log10).

    ``n_starts`` LHS starts of least-squares TRF (``tol`` on x, f and g, ``max_nfev`` per run),
    a GA hybrid with ``ga_pop × ga_gen`` evaluations, then a polish (tol 1e-15) of the best point.
    Returns ``x`` (log10), ``phi``, the final ``x``/Φ of every start (``start_x``, ``start_phi``),
    ``ga_phi``, ``n_eval`` (all objective evaluations) and ``seconds``.
    """
    t0 = time.perf_counter()
    lo, hi = problem.log10_bounds()
    n_eval = 0
    start_x = np.full((n_starts, lo.size), np.nan)
    start_phi = np.full(n_starts, np.inf)
    for i, x0 in enumerate(lhs_starts(n_starts, lo, hi, rng) if n_starts > 0 else []):
        tracker = Tracker()
        run = local_refine(problem, x0, lo, hi, tracker, tol=tol, max_nfev=max_nfev)
        n_eval += tracker.n_eval
        start_x[i], start_phi[i] = run.x, run.phi if math.isfinite(run.phi) else math.inf
        if progress is not None:
            progress(i + 1, n_starts + 1)
    ga_x, ga_phi = None, math.inf
    if ga_pop > 0 and ga_gen > 0:
        ga = ga_hybrid(problem, lo, hi, rng, n_pop=ga_pop, n_gen=ga_gen, max_nfev=max_nfev)
        n_eval += ga.n_eval
        ga_x, ga_phi = np.asarray(ga.x), float(ga.phi)
    if progress is not None:
        progress(n_starts + 1, n_starts + 1)
    cands = [(float(p), x) for p, x in zip(start_phi, start_x, strict=True) if math.isfinite(p)]
    if ga_x is not None and math.isfinite(ga_phi):
        cands.append((ga_phi, ga_x))
    if not cands:
        raise RuntimeError("no start of the thorough fit converged to a finite objective")
    best_phi, best_x = min(cands, key=lambda c: c[0])
    tracker = Tracker()
    polish = local_refine(problem, best_x, lo, hi, tracker, tol=1e-15, max_nfev=max_nfev)
    n_eval += tracker.n_eval
    if math.isfinite(polish.phi) and polish.phi <= best_phi:
        best_phi, best_x = float(polish.phi), np.asarray(polish.x)
    return {
        "x": np.asarray(best_x, float),
        "phi": float(best_phi),
        "start_x": start_x,
        "start_phi": start_phi,
        "ga_phi": ga_phi,
        "n_eval": int(n_eval),
        "seconds": time.perf_counter() - t0,
    }


def fim_analysis(problem: Problem, x: np.ndarray, *, threshold: float = RSE_THRESHOLD) -> dict[str, Any]:
    """Local practical identifiability at log10 θ = ``x`` from J = ∂r/∂log10θ (forward sensitivities),
    as JSON: :func:`igbt_core.identifiability.practical.fim_analysis` (FIM JᵀJ, its eigenvalue-floored
    inverse, RSE = ln(10)·sd(log10θ), practically identifiable iff ``rse < threshold``) by name."""
    out = problem.residuals_and_jacobian(np.asarray(x, float))
    if out is None:
        raise RuntimeError("the simulation at the optimum failed")
    a = practical.fim_analysis(out[1], threshold=threshold)
    names = problem.parameter_names
    lo, hi = problem.log10_bounds()
    at_bound = (np.asarray(x) - lo < 1e-6) | (hi - np.asarray(x) < 1e-6)
    ident = [n for n, ok in zip(names, a.identifiable, strict=True) if ok]
    return {
        "rule": f"practically identifiable iff ln(10)*sqrt([(J^T J)^-1]_jj) < {threshold:g} "
        "(first-order relative standard error; J = d r/d log10 theta, r = (y^M - y)/sigma)",
        "rse": {n: float(r) for n, r in zip(names, a.rse, strict=True)},
        "sd_log10": {n: float(s) for n, s in zip(names, a.sd_log10, strict=True)},
        "fim_eigenvalues": [float(v) for v in a.eigenvalues],
        "fim_condition_number": a.condition_number,
        "correlation": [[float(c) for c in row] for row in a.correlation],
        "at_bound": {n: bool(b) for n, b in zip(names, at_bound, strict=True)},
        "practically_identifiable": ident,
        "practically_identifiable_indices": [names.index(n) for n in ident],
    }


def _evidence(fit: Mapping[str, Any], names: Sequence[str], best_rtol: float) -> dict[str, Any]:
    phi = np.asarray(fit["start_phi"])
    best = float(fit["phi"])
    in_best = np.isfinite(phi) & ((phi - best) <= best_rtol * abs(best))
    xs = 10.0 ** np.asarray(fit["start_x"])[in_best]
    theta_best = 10.0 ** np.asarray(fit["x"])
    spread: dict[str, dict[str, float]] = {}
    for j, n in enumerate(names):
        col = xs[:, j] if xs.size else np.array([theta_best[j]])
        spread[n] = {
            "min": float(col.min()),
            "max": float(col.max()),
            "rel_spread": float((col.max() - col.min()) / theta_best[j]),
            "log10_range": float(np.log10(col.max()) - np.log10(col.min())),
        }
    others = phi[np.isfinite(phi) & ~in_best]
    levels = np.unique(np.round(phi[np.isfinite(phi)], 4))
    return {
        "n_starts": int(phi.size),
        "n_reaching_best": int(in_best.sum()),
        "best_rtol": best_rtol,
        "phi_spread": _quantiles(phi),
        "best_phi_outside_best_cluster": float(others.min()) if others.size else None,
        "n_distinct_final_phi_1e-4": int(levels.size),
        "ga_phi": float(fit["ga_phi"]) if math.isfinite(fit["ga_phi"]) else None,
        "parameter_spread_of_best_cluster": spread,
    }


def _settings(**kw: Any) -> dict[str, Any]:
    return dict(kw)


def _fit_report(
    kind: str,
    rng: np.random.Generator | None,
    seed: int | None,
    effort: SearchEffort,
    progress: bool,
) -> dict[str, Any]:
    rng = np.random.default_rng(seed) if rng is None else rng
    e = effort
    problem = case_study_problem(kind)
    names = problem.parameter_names
    cb = _progress_printer(f"{kind} fit") if progress else None
    fit = thorough_fit(
        problem, rng, n_starts=e.n_starts, ga_pop=e.ga_pop, ga_gen=e.ga_gen, tol=e.tol, max_nfev=e.max_nfev, progress=cb
    )
    theta = 10.0 ** fit["x"]
    fim = fim_analysis(problem, fit["x"], threshold=e.rse_threshold)
    tab_clean, tot_clean = Predictor("clean").nrmse(theta)
    tab_noisy, tot_noisy = Predictor("noisy").nrmse(theta)
    cs = case_study()
    return {
        "method": "pseudo-true" if kind == "clean" else "noisy-optimum",
        "data": f"{kind} plant data of AV1 and AV2 (Phi_PI, eq 3; sigma = a|y^M| + b at the {kind} values)",
        "seed": seed,
        "parameters": {n: float(v) for n, v in zip(names, theta, strict=True)},
        "log10_parameters": [float(v) for v in fit["x"]],
        "objective": float(fit["phi"]),
        "nrmse_total": float(tot_clean if kind == "clean" else tot_noisy),
        "nrmse_total_vs_clean": float(tot_clean),
        "nrmse_total_vs_noisy": float(tot_noisy),
        "nrmse_vs_clean": tab_clean,
        "nrmse_vs_noisy": tab_noisy,
        "n_eval": fit["n_eval"],
        "seconds": float(fit["seconds"]),
        "evidence": {**_evidence(fit, names, e.best_rtol), "fim": fim},
        "practically_identifiable": fim["practically_identifiable"],
        "practically_identifiable_indices": fim["practically_identifiable_indices"],
        "plant_parameters": {n: float(v) for n, v in zip(names, cs.plant_params, strict=True)},
        "paper_table1_pseudo_true": {n: float(v) for n, v in zip(names, cs.pseudo_true_paper, strict=True)},
        "settings": _settings(
            n_starts=e.n_starts,
            ga_pop=e.ga_pop,
            ga_gen=e.ga_gen,
            tol=e.tol,
            max_nfev=e.max_nfev,
            solver="least_squares TRF",
        ),
    }


def _progress_printer(label: str) -> Callable[[int, int], None]:
    step = {"next": 0.0}

    def cb(done: int, total: int) -> None:
        frac = done / max(total, 1)
        if frac >= step["next"] or done == total:
            print(f"{label}: {done}/{total}", flush=True)
            step["next"] = frac + 0.1

    return cb


@dataclass(frozen=True)
class SearchEffort:
    """How hard :func:`thorough_fit` searches: LHS starts of TRF, the GA's population × generations,
    the local tolerance and budget; ``best_rtol`` and ``rse_threshold`` shape the evidence."""

    n_starts: int
    ga_pop: int
    ga_gen: int
    tol: float = 1e-12
    max_nfev: int = 2000
    best_rtol: float = 1e-6
    rse_threshold: float = RSE_THRESHOLD


CLEAN_EFFORT = SearchEffort(n_starts=500, ga_pop=1000, ga_gen=500)  # the paper's effort
NOISY_EFFORT = SearchEffort(n_starts=300, ga_pop=500, ga_gen=200)


def pseudo_true(
    rng: np.random.Generator | None = None, *, seed: int | None = 0, progress: bool = False, **effort: Any
) -> dict[str, Any]:
    """θ^pseudo (eq 19) on the CLEAN AV1 + AV2 data, with evidence and the identifiable subset.

    ``rng`` defaults to ``default_rng(seed)``; pass ``seed`` as well to have it recorded. ``effort``
    overrides fields of :data:`CLEAN_EFFORT` (the paper's: 500 LHS starts, GA 1000 × 500; a few
    minutes). Returns a JSON-able dict (``parameters``, ``objective``, ``nrmse_total`` vs the clean
    data, ``n_eval``, ``seconds``, ``evidence`` incl. ``fim``, ``practically_identifiable``).
    """
    return _fit_report("clean", rng, seed, replace(CLEAN_EFFORT, **effort), progress)


def noisy_optimum(
    rng: np.random.Generator | None = None, *, seed: int | None = 1, progress: bool = False, **effort: Any
) -> dict[str, Any]:
    """The same thorough search on the NOISY AV1 + AV2 data (effort :data:`NOISY_EFFORT`, overridable):
    the reference global optimum Φ*."""
    return _fit_report("noisy", rng, seed, replace(NOISY_EFFORT, **effort), progress)


def load_or_compute(
    path: str | Path | None = None,
    *,
    kind: str = "clean",
    recompute: bool = False,
    **kwargs: Any,
) -> dict[str, Any]:
    """Read the cached JSON of :func:`pseudo_true` (``kind="clean"``) or :func:`noisy_optimum`
    (``kind="noisy"``) at ``path`` (default ``docs/results/{pseudo_true,noisy_optimum}.json``);
    compute and write it if absent or ``recompute``. ``kwargs`` go to the computing function."""
    if kind not in ("clean", "noisy"):
        raise ValueError("kind must be 'clean' or 'noisy'")
    default = PSEUDO_TRUE_PATH if kind == "clean" else NOISY_OPTIMUM_PATH
    p = Path(path) if path is not None else default
    if p.exists() and not recompute:
        return dict(json.loads(p.read_text()))
    result = pseudo_true(**kwargs) if kind == "clean" else noisy_optimum(**kwargs)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(result, indent=1, allow_nan=False) + "\n")
    return result
