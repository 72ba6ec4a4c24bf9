"""The ensemble discrimination criterion against Buzzi-Ferraris, in one run (issue 12's experiment).

For every pair of :func:`~igbt_core.benchmarks.design.pair_cases` (rivals fitted as the diagnosis
fits them, seed 0): the design optimised on the Buzzi-Ferraris criterion and the one optimised on
the ensemble criterion (:mod:`igbt_core.design.ensemble`), with the same budget, seed, design space
and final choice (the agreement gap of the best candidates), both against the strongest fixed
variant (best agreement gap). Reported per pair: the robust separation √Δ (agreement gap) of each
design and of the variant, the ratios, the design seconds (the ensemble's construction included),
each design's value under every criterion, and the closed loop (plant + noise, both rivals refitted, ΔBIC) for
both designs on the same noise seeds.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import replace
from typing import Any

import numpy as np

from igbt_core.benchmarks.design import PairCase, fitted_rivals, fixed_variants, pair_cases, pair_data
from igbt_core.design import Baseline, DesignPoint, OptimiserSettings, design_experiment
from igbt_core.design.discrimination import DiscriminationObjective, Rival
from igbt_core.design.ensemble import EnsembleSettings
from igbt_core.design.loop import run_loop
from igbt_core.design.result import DesignResult

__all__ = ["bench_ensemble", "bench_ensemble_pair"]


def _objective(rivals: tuple[Rival, ...], case: PairCase, criterion: str, seed: int,
               settings: EnsembleSettings | None) -> DiscriminationObjective:
    obj = DiscriminationObjective(rivals, case.plant.noise)
    return obj.with_ensemble(np.random.default_rng(seed), settings) if criterion == "ensemble" else obj


def _design(case: PairCase, rivals: tuple[Rival, ...], criterion: str, baseline: Baseline | None, seed: int,
            budget: int, settings: EnsembleSettings | None) -> tuple[DesignResult, DiscriminationObjective, float]:
    """One design with its objective and the seconds (ensemble construction included)."""
    t0 = time.perf_counter()
    obj = _objective(rivals, case, criterion, seed, settings)
    result = design_experiment(obj, case.space, case.constraints, rng=np.random.default_rng(seed),
                               baseline=baseline, settings=OptimiserSettings(budget=budget), seed=seed)
    return result, obj, time.perf_counter() - t0


def _sigma(value: float) -> float:
    return math.sqrt(max(value, 0.0)) if math.isfinite(value) else math.nan


def _summary(result: DesignResult, seconds: float, others: dict[str, DiscriminationObjective]) -> dict[str, Any]:
    d = result.discrimination
    assert d is not None
    return {
        "robust_sigma": d.robust_separation_sigma,
        "linear_sigma": d.separation_sigma,
        "seconds": seconds,
        "evaluations": result.evaluations,
        # √ of each criterion on this design: BF; the ensemble one without the linear term (an upper
        # bound on the global agreement gap) and with it (never above the linearised gap)
        "criteria_sigma": {k: _sigma(o.evaluate_point(result.design)) for k, o in others.items()},
        "design": result.design.body(),
    }


def _loops(case: PairCase, rivals: tuple[Rival, ...], data: Any, first: DesignPoint, criterion: str, seed: int,
           loop_seeds: int, loop_budget: int, settings: EnsembleSettings | None) -> dict[str, Any]:
    true = rivals[0].label

    def propose(current: Any, rnd: int) -> DesignPoint:
        if rnd == 1:
            return first
        return _design(case, tuple(current), criterion, None, seed + rnd, loop_budget, settings)[0].design

    outs = [run_loop(rivals, data, case.plant, true, propose, 1000 + s) for s in range(loop_seeds)]
    return {
        "correct": sum(o.correct for o in outs),
        "seeds": loop_seeds,
        "rounds": [o.rounds for o in outs],
        "delta_bic": [[round(v, 2) for v in o.delta_bic] for o in outs],
        "median_delta_bic_after_1": float(np.median([o.delta_bic[0] for o in outs])),
    }


def bench_ensemble_pair(case: PairCase, seed: int = 0, budget: int = 800, loop_seeds: int = 3,
                        loop_budget: int = 400, settings: EnsembleSettings | None = None) -> dict[str, Any]:
    """One pair: BF design, ensemble design and the strongest fixed variant (module docstring)."""
    data = pair_data(case, seed)
    rivals = fitted_rivals(case, data, seed)
    bf = DiscriminationObjective(rivals, case.plant.noise)
    variants = fixed_variants(case, bf)
    desc, vpoint, vlinear, vrobust = max(variants, key=lambda v: v[3] if math.isfinite(v[3]) else -math.inf)
    baseline = Baseline(f"the best fixed variant ({desc})", vpoint)
    r_bf, _, s_bf = _design(case, rivals, "BF", baseline, seed, budget, settings)
    r_en, ens, s_en = _design(case, rivals, "ensemble", baseline, seed, budget, settings)
    others = {
        "BF": bf,
        "ensemble_pure": replace(ens, ensemble_settings=replace(ens.ensemble_settings, linear=False)),
        "ensemble_linear": replace(ens, ensemble_settings=replace(ens.ensemble_settings, linear=True)),
    }
    out: dict[str, Any] = {
        "name": case.name,
        "rivals": [r.label for r in rivals],
        "members": [e.size for e in ens.ensemble],
        "fixed_variant": desc,
        "fixed_variant_robust_sigma": vrobust,
        "fixed_variant_linear_sigma": vlinear,
        "fixed_variant_criteria_sigma": {k: _sigma(o.evaluate_point(vpoint)) for k, o in others.items()},
        "BF": _summary(r_bf, s_bf, others),
        "ensemble": _summary(r_en, s_en, others),
    }
    for k in ("BF", "ensemble"):
        out[k]["robust_ratio"] = out[k]["robust_sigma"] / vrobust if vrobust > 0 else None
    if loop_seeds:
        for k, r in (("BF", r_bf), ("ensemble", r_en)):
            out[k]["loop"] = _loops(case, rivals, data, r.design, k, seed, loop_seeds, loop_budget, settings)
    return out


def bench_ensemble(seed: int = 0, budget: int = 800, loop_seeds: int = 3,
                   settings: EnsembleSettings | None = None) -> dict[str, Any]:
    """:func:`bench_ensemble_pair` for every pair, the median ratios and the machine's load."""
    t0 = time.perf_counter()
    load = [os.getloadavg()[0]]
    pairs = []
    for case in pair_cases():
        pairs.append(bench_ensemble_pair(case, seed, budget, loop_seeds, settings=settings))
        load.append(os.getloadavg()[0])
    return {
        "pairs": pairs,
        "median_robust_ratio": {k: float(np.median([p[k]["robust_ratio"] for p in pairs])) for k in ("BF", "ensemble")},
        "seconds": time.perf_counter() - t0,
        "load_average_1min": load,
        "cpu_count": os.cpu_count(),
        "settings": (settings or EnsembleSettings()).__dict__,
    }


if __name__ == "__main__":  # pragma: no cover
    print(json.dumps(bench_ensemble(loop_seeds=10), indent=1, default=float))
