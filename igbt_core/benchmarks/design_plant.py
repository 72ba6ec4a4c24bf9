"""Does a precision design deliver the confidence intervals it predicts? The plant runs it.

The design's answer predicts, to first order at the current estimate, each parameter's RSE after
the experiment (``ci_after``). Here a virtual plant runs the designed experiment with ``n_seeds``
noise seeds; for each seed the model is refitted on all data (warm start from the estimate, one
local least-squares run) and the RSE the user would then see is computed the same way
(``practical.py`` at the refitted estimate). Two plants: the case study's real one (Haldane
substrate inhibition the candidate model lacks, the data so far as measured), and a control
where the model is right — the candidate itself at the estimate, with the experiments so far run
again with fresh noise too, so that every seed is a full replication of the study.
Reported per parameter: the predicted RSE before and after, the median realised RSE after over
the seeds, their ratio, the predicted and realised shrinkage, and whether the realised median lies
within ``tolerance`` (30 %) of the prediction — the issue's test for the practically
non-identifiable parameters (RSE ≥ 50 % before).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from igbt_core.design.loop import Plant, plant_measurements
from igbt_core.design.precision import existing_information
from igbt_core.design.result import DesignResult
from igbt_core.design.space import DesignPoint
from igbt_core.estimation.problem import Measurement, Problem
from igbt_core.estimation.refinement import Tracker, local_refine
from igbt_core.identifiability.practical import RSE_THRESHOLD, covariance, relative_standard_error

__all__ = ["PlantRun", "plant_runs", "precision_on_the_plant"]


@dataclass(frozen=True)
class PlantRun:
    """One noise seed: the refitted estimate (log10), its objective and the RSE of every parameter."""

    seed: int
    x_log10: np.ndarray
    phi: float
    rse: np.ndarray


def _rerun_existing(problem: Problem, plant: Plant, rng: np.random.Generator) -> list[Measurement]:
    """The experiments so far run again on the plant, at the same times, with fresh noise."""
    out: list[Measurement] = []
    for e in problem.experiments:
        mine = [m for m in problem.measurements if m.experiment_id == e.id]
        if not mine:
            continue
        times = {o: tuple(sorted({m.t for m in mine if m.output == o})) for o in {m.output for m in mine}}
        out += plant_measurements(plant, DesignPoint(e.with_t_out(()), times), rng)
    return out


def _with_design(problem: Problem, plant: Plant, result: DesignResult, rng: np.random.Generator,
                 rerun: bool) -> Problem:
    point = result.design
    existing = _rerun_existing(problem, plant, rng) if rerun else list(problem.measurements)
    new = plant_measurements(plant, point, rng)
    exps = [*problem.experiments, point.experiment.with_t_out(())]
    return Problem(problem.model, exps, [*existing, *new], problem.noise)


def plant_runs(problem: Problem, x_hat: np.ndarray, plant: Plant, result: DesignResult, seeds: range,
               *, rerun_existing: bool = False, max_nfev: int = 100) -> list[PlantRun]:
    """Run the design on the plant once per seed (with ``rerun_existing`` the experiments so far
    too, with fresh noise), refit the model from ``x_hat`` and compute the RSE at the refit."""
    out = []
    for seed in seeds:
        data = _with_design(problem, plant, result, np.random.default_rng(seed), rerun_existing)
        lo, hi = data.log10_bounds()
        run = local_refine(data, x_hat, lo, hi, Tracker(), max_nfev=max_nfev, tol=1e-6)
        F = existing_information(data, np.asarray(run.x))
        rse = (relative_standard_error(np.sqrt(np.maximum(np.diag(covariance(F)), 0.0)))
               if F is not None else np.full(x_hat.size, np.nan))
        out.append(PlantRun(seed, np.asarray(run.x), float(run.phi), rse))
    return out


def precision_on_the_plant(problem: Problem, x_hat: np.ndarray, plant: Plant, result: DesignResult, *,
                           n_seeds: int = 20, tolerance: float = 0.3, rerun_existing: bool = False) -> dict[str, Any]:
    """Predicted against realised RSE after the design, per parameter (see the module docstring)."""
    if result.precision is None or not result.precision.ci_after:
        raise ValueError("result: not a precision design with expected CIs")
    t0 = time.perf_counter()
    runs = plant_runs(problem, x_hat, plant, result, range(n_seeds), rerun_existing=rerun_existing)
    realised = np.array([r.rse for r in runs])  # (seeds, p)
    per: dict[str, Any] = {}
    for j, (before, after) in enumerate(zip(result.precision.ci_before, result.precision.ci_after, strict=True)):
        med = float(np.nanmedian(realised[:, j]))
        ratio = med / after.rse if after.rse > 0 else float("nan")
        per[after.name] = {
            "rse_before": before.rse, "rse_after_predicted": after.rse, "rse_after_realised_median": med,
            "rse_after_realised_iqr": [float(np.nanpercentile(realised[:, j], 25)),
                                       float(np.nanpercentile(realised[:, j], 75))],
            "ratio": ratio, "shrink_predicted": after.rse / before.rse, "shrink_realised": med / before.rse,
            "practically_non_identifiable_before": bool(before.rse >= RSE_THRESHOLD),
            "within_tolerance": bool(abs(ratio - 1.0) <= tolerance),
        }
    weak = [n for n, v in per.items() if v["practically_non_identifiable_before"]]
    return {
        "plant": plant.model.name, "existing_data": "run again with fresh noise" if rerun_existing else "as measured",
        "seeds": n_seeds, "tolerance": tolerance, "parameters": per,
        "practically_non_identifiable": weak,
        "weak_within_tolerance": sum(per[n]["within_tolerance"] for n in weak),
        "all_within_tolerance": sum(v["within_tolerance"] for v in per.values()),
        "refit_phi_median": float(np.median([r.phi for r in runs])),
        "seconds": time.perf_counter() - t0,
    }
