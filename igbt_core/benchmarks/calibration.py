"""``igbt bench calibration``: false alarms and band coverage on data from the model itself.

For each design the candidate model itself (no hidden effect) generates the data: its
trajectories at fixed true parameters plus the design's noise, one seed per data set. Every data
set is fitted as the diagnosis fits it (M5 with the computed M_id, then the baseline refit of
:func:`~igbt_core.discovery.analyse_improvements`: the estimate plus ``n_starts + 1`` LHS starts)
and diagnosed twice at the same estimate:

* **before** — ``diagnose(…, uncertainty="linear")``: validation innovations whitened by the
  delta method ``I + J_v C J_vᵀ`` (the method before the ensemble);
* **after** — ``diagnose(…)`` with its default ``uncertainty="auto"``: the profile test (a
  joint refit of fit and validation data) where the fit data pass, the linear validation test
  rejects and a parameter is practically non-identifiable;
* **ensemble** — ``diagnose(…, uncertainty="ensemble")``: innovations whitened by the Loewner
  maximum of the linear and a bootstrap ensemble's covariance (``members`` refits).

A verdict "not adequate" is a false alarm. Reported per design: the rate with a Clopper–Pearson
95 % interval, which tests raised the alarms, and the coverage of 95 % bands on fresh data of the
model (a new noise realisation on every experiment of the design): the band of the mean
(``y(θ̂) ± z·sd`` against the true trajectory) and the prediction interval of a new observation
(``± z·sqrt(sd² + σ²)``), with sd from the delta method, the ensemble, and their maximum.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy import stats

from igbt_core.benchmarks.design import bench_experiment
from igbt_core.discovery.diagnostics import Diagnosis, diagnose
from igbt_core.discovery.ensemble import Ensemble, EnsembleSettings, ensemble_bands, parametric_bootstrap
from igbt_core.discovery.innovations import validation_problem
from igbt_core.discovery.refit import RefitBudget, refit, serial_numba, start_box
from igbt_core.engine import execute
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Measurement, Problem
from igbt_core.estimation.summary import bands, uncertainty
from igbt_core.identifiability.practical import Z95
from igbt_core.models.builtin import fedbatch
from igbt_core.models.spec import ModelSpec
from igbt_core.simulate.batch import simulate
from igbt_core.simulate.experiment import Experiment

__all__ = ["CalibrationDesign", "bench_calibration", "binomial_ci", "designs", "run_seed"]

TESTS = ("fit_chi2", "fit_failures", "runs", "validation_chi2", "validation_failures")


@dataclass(frozen=True)
class CalibrationDesign:
    """A model, its true parameters (linear units), the experiments (roles fit/validate), the noise."""

    name: str
    model: ModelSpec
    theta: np.ndarray
    experiments: tuple[Experiment, ...]
    noise: NoiseModel


def designs() -> list[CalibrationDesign]:
    """The case study (AV1 + AV2, CV), a batch + fed-batch of the fed-batch model (the control of
    the improvement tests), a yeast/ethanol batch + fed-batch, and two substrate-limited fed-batches."""
    from igbt_core.benchmarks.design import YEAST_NOISE, YEAST_PLANT, yeast
    from igbt_core.study.casestudy import case_study, experiments

    fb = fedbatch()
    plant = dict(Y_SX=5.0, mu_maxX=0.2, K_SX=6.0, K_PX=0.1, Y_SP=1.0, mu_maxP=0.01, k_m=1.0, k_i=0.5)
    control = {**plant, "mu_maxX": 0.3, "K_SX": 2.0}
    ye = yeast()
    x0 = {"c_P": 0.0}
    return [
        CalibrationDesign(
            "case study: AV1 + AV2 fit, CV validation",
            fb,
            np.asarray(case_study().pseudo_true_paper, float),
            tuple(experiments()),
            NoiseModel.case_study(),
        ),
        CalibrationDesign(
            "fed-batch model: batch + fed-batch fit, fed-batch validation",
            fb,
            _theta(fb, control),
            (
                bench_experiment("B1", {"c_S": 20, "c_X": 1, **x0}, 48, 3),
                bench_experiment("F1", {"c_S": 5, "c_X": 1, **x0}, 60, 4, [[6, 60, 0.004]]),
                bench_experiment("V1", {"c_S": 15, "c_X": 2, **x0}, 50, 5, [[10, 30, 0.01]], role="validate"),
            ),
            NoiseModel.case_study(),
        ),
        CalibrationDesign(
            "yeast/ethanol: batch + fed-batch fit, fed-batch validation",
            ye,
            _theta(ye, YEAST_PLANT),
            (
                bench_experiment("B1", {"c_G": 60, "c_X": 0.5, "c_E": 0}, 36, 3, inp="u_G"),
                bench_experiment("F1", {"c_G": 10, "c_X": 0.5, "c_E": 0}, 36, 3, [[4, 36, 0.004]], inp="u_G"),
                bench_experiment("V1", {"c_G": 30, "c_X": 1.0, "c_E": 0}, 36, 3, [[6, 30, 0.008]], inp="u_G",
                                 role="validate"),
            ),
            YEAST_NOISE,
        ),
        CalibrationDesign(
            "fed-batch model: two substrate-limited fed-batches fit, a third validation",
            fb,
            _theta(fb, plant),
            (
                bench_experiment("F1", {"c_S": 2, "c_X": 2, **x0}, 100, 5, [[0, 100, 0.003]]),
                bench_experiment("F2", {"c_S": 2, "c_X": 1, **x0}, 100, 5, [[0, 100, 0.002]]),
                bench_experiment("V1", {"c_S": 2, "c_X": 3, **x0}, 80, 5, [[0, 80, 0.004]], role="validate"),
            ),
            NoiseModel.case_study(),
        ),
    ]


def _theta(spec: ModelSpec, values: dict[str, float]) -> np.ndarray:
    return np.array([values[n] for n in spec.parameter_names], dtype=float)


def _noisy(design: CalibrationDesign, rng: np.random.Generator) -> tuple[list[Measurement], dict[str, Any]]:
    """A noisy data set of every experiment (σ at the true values) and the true trajectories."""
    res = simulate(design.model, design.theta, list(design.experiments))
    if not res.feasible.all():
        raise ValueError(f"{design.name}: the model's simulation at the true parameters failed")
    meas: list[Measurement] = []
    truth: dict[str, Any] = {}
    for e, exp in enumerate(design.experiments):
        tr = res.trajectory(0, e)
        truth[exp.id] = tr
        noisy = design.noise.sample({o: tr[o] for o in design.noise.outputs}, rng)
        meas += [Measurement(exp.id, float(t), o, float(v)) for o, vals in noisy.items() for t, v in zip(tr["t"], vals)]
    return meas, truth


_M_ID: dict[str, np.ndarray] = {}


def _m_id(spec: ModelSpec) -> np.ndarray:
    """M_id of ``spec`` (computed once per model name and process)."""
    from igbt_core.identifiability import structural_identifiability

    if spec.name not in _M_ID:
        _M_ID[spec.name] = np.asarray(structural_identifiability(spec.to_symbolic(), rng=np.random.default_rng(0)).m_id)
    return _M_ID[spec.name]


def fit_as_diagnosed(problem: Problem, seed: int, budget: RefitBudget | None = None) -> np.ndarray:
    """The estimate the diagnosis judges: M5 (as ``fit_and_report``), then the baseline refit."""
    from igbt_core.estimation.methods import identify, preset

    budget = budget if budget is not None else RefitBudget()
    rng = np.random.default_rng(seed)
    x = identify(problem, preset("M5", n_sim=500, n_ref=5), rng, m_id=_m_id(problem.model)).x
    blo, bhi = start_box(problem, x, budget.box_log10, None)
    return np.asarray(refit(problem, [x], blo, bhi, replace(budget, n_starts=budget.n_starts + 1), rng).x)


def _alarms(d: Diagnosis) -> dict[str, bool]:
    """Which tests of the verdict fired (the verdict is 'not adequate' iff any did)."""
    runs_alpha = d.alpha / max(len(d.series), 1)
    v = d.validation
    return {
        "fit_chi2": bool(np.isfinite(d.chi2_p_value) and d.chi2_p_value < d.alpha),
        "fit_failures": bool(d.failures),
        "runs": any(np.isfinite(s.runs_p) and s.runs_p < runs_alpha for s in d.series),
        "validation_chi2": bool(v is not None and v.chi2_p_value < d.alpha),
        "validation_failures": bool(d.validation_failures),
    }


def _coverage(
    problem: Problem, design: CalibrationDesign, x: np.ndarray, ens: Ensemble, truth: dict[str, Any], seed: int
) -> dict[str, dict[str, list[int]]]:
    """Hits and points of the 95 % bands (linear, ensemble, max) on fresh data: {band: {scope: [hits, n]}}."""
    exps = list(design.experiments)
    grids = [np.asarray(e.t_out, float) for e in exps]
    cov, _ = uncertainty(problem, x)
    constants = design.model.constants
    lin = bands(problem.compiled, x, cov, exps, constants, grids)
    sets = {
        "linear": lin,
        "ensemble": ensemble_bands(problem.compiled, ens, exps, constants, grids),
        "max": ensemble_bands(problem.compiled, ens, exps, constants, grids, linear_cov=cov),
    }
    rng = np.random.default_rng(seed)
    out: dict[str, dict[str, list[int]]] = {k: {} for k in sets}
    for exp in exps:
        scope = "validation" if exp.role == "validate" else "fit"
        for o in design.noise.outputs:
            y_true = np.asarray(truth[exp.id][o], float)
            fresh = design.noise.sample({o: y_true}, rng)[o]
            for name, traj in sets.items():
                band = traj[exp.id].outputs[o]
                sd = (band.hi - band.lo) / (2 * Z95)
                sigma = design.noise.sigma(o, np.abs(band.y))
                mean_hit = np.abs(y_true - band.y) <= Z95 * sd
                new_hit = np.abs(fresh - band.y) <= Z95 * np.sqrt(sd**2 + sigma**2)
                for key, hits in ((f"{scope}_mean", mean_hit), (f"{scope}_new", new_hit)):
                    acc = out[name].setdefault(key, [0, 0])
                    acc[0] += int(np.sum(hits & np.isfinite(sd)))
                    acc[1] += int(y_true.size)
    return out


def run_seed(task: tuple[int, int, int]) -> dict[str, Any]:
    """One data set: ``(design index, seed, ensemble members)`` → alarms before/after, coverage, seconds."""
    k, seed, members = task
    design = designs()[k]
    t0 = time.perf_counter()
    with serial_numba():
        meas, truth = _noisy(design, np.random.default_rng(seed))
        problem = Problem(design.model, list(design.experiments), meas, design.noise)
        vproblem = validation_problem(problem)
        x = fit_as_diagnosed(problem, seed + 1000)
        t_fit = time.perf_counter()
        before = diagnose(problem, x, validation=vproblem, uncertainty="linear")
        t_lin = time.perf_counter()
        after = diagnose(problem, x, validation=vproblem, seed=seed + 2000)
        t_auto = time.perf_counter()
        settings = EnsembleSettings(members=members)
        ensemble = diagnose(
            problem, x, validation=vproblem, uncertainty="ensemble", ensemble=settings, seed=seed + 2000
        )
        t_ens = time.perf_counter()
        ens = parametric_bootstrap(problem, x, np.random.default_rng(seed + 3000), settings, seed=seed + 3000)
        coverage = _coverage(problem, design, x, ens, truth, seed + 4000)
    verdicts = {"before": before, "ensemble": ensemble, "after": after}
    u = after.validation.uncertainty if after.validation is not None else None
    return {
        "design": k,
        "seed": seed,
        **{name: {"adequate": d.adequate, **_alarms(d)} for name, d in verdicts.items()},
        "validation_p": {n: d.validation.chi2_p_value if d.validation else None for n, d in verdicts.items()},
        "fit_p": before.chi2_p_value,
        "method_after": u.method if u is not None else None,
        "max_rse": u.max_rse if u is not None else None,
        "coverage": coverage,
        "seconds": {"fit": t_fit - t0, "linear": t_lin - t_fit, "auto": t_auto - t_lin, "ensemble": t_ens - t_auto},
    }


def binomial_ci(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Clopper–Pearson (exact) interval of a binomial proportion k/n."""
    a = (1 - level) / 2
    lo = float(stats.beta.ppf(a, k, n - k + 1)) if k > 0 else 0.0
    hi = float(stats.beta.ppf(1 - a, k + 1, n - k)) if k < n else 1.0
    return lo, hi


def _rate(rows: list[dict[str, Any]], when: str) -> dict[str, Any]:
    n = len(rows)
    k = sum(not r[when]["adequate"] for r in rows)
    lo, hi = binomial_ci(k, n)
    return {
        "false_alarms": k,
        "n": n,
        "rate": k / n if n else None,
        "ci95": [lo, hi],
        "by_test": {t: sum(r[when][t] for r in rows) for t in TESTS},
    }


def _pooled_coverage(rows: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for band in ("linear", "ensemble", "max"):
        acc: dict[str, list[int]] = {}
        for r in rows:
            for key, (h, n) in r["coverage"][band].items():
                tot = acc.setdefault(key, [0, 0])
                tot[0] += h
                tot[1] += n
        out[band] = {key: h / n for key, (h, n) in sorted(acc.items()) if n}
    return out


def _summarise(design: CalibrationDesign, rows: list[dict[str, Any]]) -> dict[str, Any]:
    rse = [r["max_rse"] for r in rows if r["max_rse"] is not None]
    return {
        "design": design.name,
        "model": design.model.name,
        "experiments": {e.id: e.role for e in design.experiments},
        "seeds": [r["seed"] for r in rows],
        "before": _rate(rows, "before"),
        "after": _rate(rows, "after"),
        "ensemble": _rate(rows, "ensemble"),
        "after_method": {m: sum(r["method_after"] == m for r in rows) for m in ("linear", "profile", "none")},
        "max_rse_median": float(np.median(rse)) if rse else None,
        "coverage_95": _pooled_coverage(rows),
        "flipped_seeds": [r["seed"] for r in rows if r["before"]["adequate"] != r["after"]["adequate"]],
        "validation_p_where_linear_below_0.05": [
            [r["seed"], r["validation_p"]["before"], r["validation_p"]["ensemble"], r["validation_p"]["after"]]
            for r in rows
            if r["validation_p"]["before"] is not None and r["validation_p"]["before"] < 0.05
        ],
        "seconds_per_seed_median": {k: float(np.median([r["seconds"][k] for r in rows])) for k in rows[0]["seconds"]},
    }


def bench_calibration(
    seeds: int = 30, members: int = 40, workers: int = 2, first_seed: int = 0, which: tuple[int, ...] | None = None
) -> dict[str, Any]:
    """The ``igbt bench calibration --json`` contract: per design the false-alarm rate of the
    adequacy verdict before (linear) and after (auto, the ensemble) with 95 % intervals, which
    tests fired, and the 95 % bands' coverage on fresh data; the same seeds and run for both."""
    if seeds < 1:
        raise ValueError("seeds: must be at least 1")
    t0 = time.perf_counter()
    all_designs = designs()
    chosen = tuple(range(len(all_designs))) if which is None else which
    tasks = [(k, first_seed + s, members) for k in chosen for s in range(seeds)]
    results: list[dict[str, Any]] = [{} for _ in tasks]
    pool: dict[str, Any] = {}
    if workers > 1:  # spawn: numba's OpenMP layer must not be forked
        pool = {"scheduler": "processes", "mp_context": multiprocessing.get_context("spawn")}
    for i, res in execute(run_seed, tasks, workers=workers, **pool):
        results[i] = res
    out: dict[str, Any] = {
        "designs": [_summarise(all_designs[k], [r for r in results if r["design"] == k]) for k in chosen],
        "settings": {
            "seeds_per_design": seeds,
            "first_seed": first_seed,
            "ensemble_members": members,
            "alpha": 0.01,
            "fit": "M5 (n_sim 500, n_ref 5) + baseline refit (RefitBudget(), n_starts + 1 LHS starts)",
        },
        "seconds": time.perf_counter() - t0,
        "workers": workers,
        "load_average_1min": os.getloadavg()[0],
        "cpu_count": os.cpu_count(),
    }
    return out


if __name__ == "__main__":  # pragma: no cover
    print(json.dumps(bench_calibration(seeds=3), indent=1, default=float))
