"""``igbt bench groups``: one cold screening + fit of a many-experiment problem with a per-group parameter.

The problem: the case study's fed-batch model (AV2's protocol), ``replicates`` wells in each of
``groups`` groups (32 = 4 × 8 by default) with their own initial biomass, ``points`` samples per
well (356, the BioLector's 6-minute readings over a run), c_S, c_X and c_P measured with the case
study's kind of noise, μ_max per group (0.10, 0.15, … 1/h), every other parameter shared. The
baseline, measured in the same run on the same wells and data: the plain model with one μ_max
shared by all wells (the problem without groups). Reported: the seconds of each stage
(screening, tightening, refinement, uncertainty; medians over ``repeats``), the ratio to the
baseline, and the recovered μ_max per group against the true values and their 95 % intervals.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import replace
from typing import Any

import numpy as np

from igbt_core.estimation.config import StudyConfig
from igbt_core.estimation.groups import group_parameter
from igbt_core.estimation.online import reidentify
from igbt_core.estimation.problem import Measurement
from igbt_core.estimation.screening import interpolate_on_grid
from igbt_core.simulate.batch import compile_model, simulate
from igbt_core.simulate.experiment import Experiment
from igbt_core.study.casestudy import experiments as case_study_experiments

__all__ = ["bench_groups", "bench_interpolation", "grouped_problem"]

SHARED = {"Y_SX": 0.5, "K_SX": 1.0, "K_PX": 50.0, "Y_SP": 1.0, "mu_maxP": 0.02, "k_m": 1.0, "k_i": 50.0}


def grouped_problem(
    groups: int = 4, replicates: int = 8, points: int = 356, seed: int = 0
) -> tuple[list[Experiment], list[Measurement], dict[str, list[str]], dict[str, float]]:
    """The wells, their measurements, the ``per_group`` setting and the true parameter values
    (expanded names)."""
    rng = np.random.default_rng(seed)
    labels = [f"s{i + 1}" for i in range(groups)]
    per_group = {"mu_maxX": labels}
    av2 = next(e for e in case_study_experiments() if e.id == "AV2")
    t_out = tuple(float(t) for t in np.linspace(av2.t_end / points, av2.t_end, points))
    wells = []
    for g in labels:
        for r in range(replicates):
            x0 = dict(av2.initial_state)
            x0["c_X"] = float(x0["c_X"] * (1 + 0.1 * rng.standard_normal()))
            wells.append(replace(av2, id=f"w_{g}_{r}", group=g, initial_state=x0, t_out=t_out))
    cfg = StudyConfig.from_json({"model": "fedbatch", "per_group": per_group})
    truth = SHARED | {group_parameter("mu_maxX", g): 0.1 + 0.05 * i for i, g in enumerate(labels)}
    theta = np.array([[truth[n] for n in cfg.model.parameter_names]])
    assigned = cfg.assign_groups(wells)
    res = simulate(compile_model(cfg.model), theta, assigned)
    meas = []
    for k, e in enumerate(assigned):
        for i, t in enumerate(e.t_out):
            for j, o in enumerate(cfg.model.output_names):
                y = float(res.y[0, k, i, j])
                noisy = y * (1 + 0.02 * rng.standard_normal()) + 0.01 * rng.standard_normal()
                meas.append(Measurement(e.id, t, o, noisy))
    return wells, meas, per_group, truth


def _interpolate_loop(grid: np.ndarray, y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The baseline: what ``ScreeningCache.rank`` did before, one ``np.interp`` per sample, time, output."""
    out = np.empty((y.shape[0], t.size, y.shape[2]))
    for k in range(t.size):
        for j in range(y.shape[2]):
            out[:, k, j] = [np.interp(t[k], grid, y[i, :, j]) for i in range(y.shape[0])]
    return out


def bench_interpolation(n: int = 200, points: int = 356, grid_points: int = 300, ny: int = 3,
                        repeats: int = 3, seed: int = 0) -> dict[str, Any]:
    """Reading ``points`` off-grid measurement times of one experiment from ``n`` cached samples:
    the vectorised interpolation against the per-sample loop (median seconds, max difference)."""
    rng = np.random.default_rng(seed)
    grid = np.linspace(0.0, 36.0, grid_points)
    y = rng.normal(size=(n, grid_points, ny))
    t = np.sort(rng.uniform(0.0, 36.0, points))
    times: dict[str, list[float]] = {"vectorised": [], "loop": []}
    for _ in range(repeats):
        t0 = time.perf_counter()
        fast = interpolate_on_grid(grid, y, t)
        times["vectorised"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        slow = _interpolate_loop(grid, y, t)
        times["loop"].append(time.perf_counter() - t0)
    v, loop = statistics.median(times["vectorised"]), statistics.median(times["loop"])
    return {"samples": n, "times": points, "outputs": ny, "vectorised_s": v, "loop_s": loop,
            "speedup": loop / v, "max_abs_difference": float(np.max(np.abs(fast - slow)))}


def _fit(config: StudyConfig, wells: list[Experiment], meas: list[Measurement]) -> tuple[float, Any]:
    t0 = time.perf_counter()
    est, _ = reidentify(config, wells, meas, None)
    return time.perf_counter() - t0, est


def bench_groups(
    *, n_sim: int = 200, n_ref: int = 5, groups: int = 4, replicates: int = 8, points: int = 356,
    repeats: int = 1, seed: int = 0,
) -> dict[str, Any]:
    """One cold screening + fit with μ_max per group, and the same problem with one shared μ_max."""
    wells, meas, per_group, truth = grouped_problem(groups, replicates, points, seed)
    settings = {"model": "fedbatch", "n_sim": n_sim, "n_ref": n_ref, "seed": seed}
    grouped_cfg = StudyConfig.from_json(settings | {"per_group": per_group})
    shared_cfg = StudyConfig.from_json(settings)
    shared_wells = [replace(w, group=None) for w in wells]
    _fit(replace(grouped_cfg, n_sim=10, n_ref=1), wells[:1], [m for m in meas if m.experiment_id == wells[0].id])
    _fit(replace(shared_cfg, n_sim=10, n_ref=1), shared_wells[:1], [m for m in meas if m.experiment_id == wells[0].id])
    runs: dict[str, list[tuple[float, Any]]] = {"grouped": [], "shared": []}
    for _ in range(repeats):  # alternate, so that a change of load hits both
        runs["grouped"].append(_fit(grouped_cfg, wells, meas))
        runs["shared"].append(_fit(shared_cfg, shared_wells, meas))
    out: dict[str, Any] = {"experiments": len(wells), "groups": groups, "points_per_experiment": points,
                           "measurements": len(meas), "n_sim": n_sim, "n_ref": n_ref, "repeats": repeats}
    for name, rs in runs.items():
        est = rs[-1][1]
        out[name] = {
            "seconds": statistics.median(s for s, _ in rs),
            "stages": {k: statistics.median(r[1].timings.get(k, 0.0) for r in rs)
                       for k in ("screening_s", "tightening_s", "refinement_s", "uncertainty_s")},
            "parameters": len(est.parameters),
            "objective": est.objective,
            "sensitivity_simulations": est.n_eval.sensitivity_simulations,
        }
    out["ratio"] = out["grouped"]["seconds"] / out["shared"]["seconds"]
    est = runs["grouped"][-1][1]
    out["mu_max"] = {
        name: {"true": truth[name], "estimate": est.parameters[name].value, "ci95": est.parameters[name].ci95,
               "covered": bool(est.parameters[name].ci95
                               and est.parameters[name].ci95[0] <= truth[name] <= est.parameters[name].ci95[1])}
        for name in truth if name.startswith("mu_maxX__")
    }
    out["shared_mu_max"] = runs["shared"][-1][1].parameters["mu_maxX"].value
    return out
