"""``igbt bench improve``: rank every applicable effect for the pinned case study, against cold refits.

Problem: the candidate model on AV1 + AV2 (noisy), CV as validation. The estimate handed to the
ranking is the best of a seeded 10-start LHS multi-start over the prior box (not timed).

* ``warm``: :func:`~igbt_core.discovery.analyse_improvements` with its default budget, kernels
  already compiled (median of ``repeats``).
* ``cold``: the same in a fresh process with an empty kernel cache (``IGBT_CACHE_DIR``), so every
  model variant's kernels are generated and compiled (the generic integrator stays cached); along
  the current compile path (IR kernels, compiled ahead in a background thread), the IR kernels
  compiled ahead in a child process instead, and, as the baseline in the same run, the previous
  path (numba kernels in a background thread, the code before issue 15): :data:`COLD_PATHS`.
* ``compile``: :func:`~igbt_core.benchmarks.compile.bench_compile` — one new variant's kernels
  ready, current against previous kernels.
* baseline: what ranking costs without warm starts: the number of candidates × one cold refit of
  a candidate — igbt's M1 (LHS starts over the full prior box, as many local runs as a candidate
  refit gets) — timed on the first ``n_baseline`` candidates (median), kernels compiled; with the
  library's default numba threading and, for a like-for-like comparison, single-threaded as the
  ranking runs its single-sample simulations.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from typing import Any

import numpy as np

__all__ = ["bench_improve", "case_study_problem_with_validation", "reference_estimate", "rank_once"]

TARGET_SECONDS = 60.0
#: issue 15: a never-seen model's diagnosis, all candidates, kernels compiled on the way
COLD_TARGET_SECONDS = 20.0


def case_study_problem_with_validation() -> Any:
    """AV1 + AV2 fit data and the CV validation data of the pinned case study (noisy)."""
    from igbt_core.estimation.noise import NoiseModel
    from igbt_core.estimation.problem import Problem, measurements_from_tables
    from igbt_core.models.builtin import fedbatch
    from igbt_core.study.casestudy import experiments, load_data

    return Problem(fedbatch(), experiments(), measurements_from_tables(load_data("noisy")), NoiseModel.case_study())


def reference_estimate(problem: Any, seed: int = 0, n_starts: int = 10) -> np.ndarray:
    """Best of ``n_starts`` seeded LHS local runs over the prior box (log10)."""
    from igbt_core.estimation.refinement import Tracker, lhs_starts, local_refine

    lo, hi = problem.log10_bounds()
    runs = [
        local_refine(problem, s, lo, hi, Tracker(), max_nfev=200)
        for s in lhs_starts(n_starts, lo, hi, np.random.default_rng(seed))
    ]
    return np.asarray(min(runs, key=lambda r: r.phi).x)


def rank_once(seed: int) -> dict[str, Any]:
    """One timed ranking of every applicable effect from the reference estimate (JSON-able)."""
    from igbt_core.discovery import analyse_improvements

    problem = case_study_problem_with_validation()
    x = reference_estimate(problem, seed)
    t0, c0 = time.perf_counter(), time.process_time()
    result = analyse_improvements(problem, x, rng=np.random.default_rng(seed + 1))
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "seconds": seconds,
        "cpu_seconds": cpu,
        "n_candidates": len(result.ranking.candidates),
        "baseline_objective": result.baseline.phi,
        "ranking": [
            {"effect": c.effect, "target": c.target, "delta_bic": c.evidence.delta_bic, "significant": c.significant}
            for c in result.ranking.candidates
        ],
        "verdict": result.ranking.verdict,
    }


#: cold rankings measured: the current path, and the previous ones as baselines in the same run —
#: name → (kernel backend, how candidates compile ahead: refit.PRECOMPILE_MODES)
COLD_PATHS = {
    "current": ("ir", "thread"),
    "ir_process": ("ir", "process"),
    "previous": ("numba", "thread"),
}


def _cold_in_subprocess(seed: int, backend: str | None = None, precompile: str | None = None,
                        fresh_numba: bool = False) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="igbt-bench-improve-") as tmp:
        env = os.environ.copy()
        env["IGBT_CACHE_DIR"] = tmp
        if backend is not None:
            env["IGBT_KERNEL_BACKEND"] = backend
        if precompile is not None:
            env["IGBT_PRECOMPILE"] = precompile
        if fresh_numba:  # a fresh installation: the generic integrator compiles as well
            env["NUMBA_CACHE_DIR"] = os.path.join(tmp, "numba")
        code = (
            f"import json; from igbt_core.benchmarks.improve import rank_once; print(json.dumps(rank_once({seed})))"
        )
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _order(run: dict[str, Any]) -> list[tuple[str, str, bool]]:
    return [(c["effect"], c["target"], c["significant"]) for c in run["ranking"]]


def _bic_gap(run: dict[str, Any], ref: dict[str, Any]) -> float:
    """Largest |ΔBIC difference| of one candidate between two rankings (kernels that differ only
    by rounding, e.g. the previous numba kernels, give slightly different refits)."""
    a = {(c["effect"], c["target"]): c["delta_bic"] for c in run["ranking"]}
    b = {(c["effect"], c["target"]): c["delta_bic"] for c in ref["ranking"]}
    return max((abs(a[k] - b[k]) for k in a.keys() & b.keys()), default=0.0)


def bench_improve(
    seed: int = 0, repeats: int = 3, n_baseline: int = 3, cold: bool = True, cold_repeats: int = 1
) -> dict[str, Any]:
    """Ranking time for the case study (warm median, cold kernels) against candidates × cold refits;
    the cold ranking also along the previous compile paths (:data:`COLD_PATHS`), alternating,
    medians of ``cold_repeats``."""
    from igbt_core.benchmarks.compile import bench_compile
    from igbt_core.discovery import EFFECTS, RefitBudget, problem_for
    from igbt_core.estimation.methods import identify, preset
    from igbt_core.simulate.threads import numba_threads

    warm_runs = [rank_once(seed) for _ in range(repeats + 1)][1:]  # the first run only warms the caches
    warm = float(np.median([r["seconds"] for r in warm_runs]))
    cold_runs: dict[str, list[dict[str, Any]]] = {name: [] for name in COLD_PATHS}
    for _ in range(cold_repeats if cold else 0):
        for name, (backend, mode) in COLD_PATHS.items():
            cold_runs[name].append(_cold_in_subprocess(seed, backend, mode))
    cold_paths: dict[str, dict[str, Any]] = {
        name: {
            "backend": COLD_PATHS[name][0],
            "precompile": COLD_PATHS[name][1],
            "seconds_median": float(np.median([r["seconds"] for r in runs])),
            "seconds": [r["seconds"] for r in runs],
            "cpu_seconds": [r["cpu_seconds"] for r in runs],
            "same_order_as_warm": all(_order(r) == _order(warm_runs[0]) for r in runs),
            "max_abs_delta_bic_difference_vs_warm": max(_bic_gap(r, warm_runs[0]) for r in runs),
        }
        for name, runs in cold_runs.items()
        if runs
    }
    cold_run = cold_runs["current"][0] if cold else None
    compile_figures = bench_compile(repeats=repeats)

    problem = case_study_problem_with_validation()
    budget = RefitBudget()
    pairs = [(e, t) for e in EFFECTS.values() for t in e.targets(problem.model)]
    times, serial_times, phis = [], [], []
    for k, (effect, target) in enumerate(pairs[:n_baseline]):
        cand = problem_for(effect.apply(problem.model, target), problem)
        cand.simulate(np.array(cand.model.upper_bounds), sensitivities=True)  # compile outside the timing
        cfg = preset("M1", n_ref=budget.n_starts + 2, max_nfev=budget.max_nfev)
        t0 = time.perf_counter()
        res = identify(cand, cfg, np.random.default_rng(seed + 10 + k))
        times.append(time.perf_counter() - t0)
        with numba_threads(1):
            t0 = time.perf_counter()
            identify(cand, cfg, np.random.default_rng(seed + 10 + k))
            serial_times.append(time.perf_counter() - t0)
        phis.append({"effect": effect.name, "target": target, "objective": float(res.objective)})
    single = float(np.median(times))
    single_serial = float(np.median(serial_times))
    n = warm_runs[0]["n_candidates"]
    ranked = {(r["effect"], r["target"]): r for r in warm_runs[0]["ranking"]}
    return {
        "n_candidates": n,
        "warm_seconds_median": warm,
        "warm_seconds": [r["seconds"] for r in warm_runs],
        "warm_cpu_seconds_median": float(np.median([r["cpu_seconds"] for r in warm_runs])),
        "cold_kernels_cpu_seconds": cold_run["cpu_seconds"] if cold_run else None,
        "load_average_1min": os.getloadavg()[0],
        "cold_kernels_seconds": cold_paths["current"]["seconds_median"] if cold_run else None,
        "cold_paths": cold_paths,
        "cold_speedup_vs_previous": (
            cold_paths["previous"]["seconds_median"] / cold_paths["current"]["seconds_median"] if cold_run else None
        ),
        "cold_target_seconds": COLD_TARGET_SECONDS,
        "compile": compile_figures,
        "baseline_single_cold_refit_seconds": single,
        "baseline_seconds": single * n,
        "speedup_warm": single * n / warm,
        "baseline_single_cold_refit_serial_seconds": single_serial,
        "baseline_serial_seconds": single_serial * n,
        "speedup_warm_vs_serial_baseline": single_serial * n / warm,
        "target_seconds": TARGET_SECONDS,
        "meets_target": bool(warm <= TARGET_SECONDS and (cold_run is None or cold_run["seconds"] <= TARGET_SECONDS)),
        "ranking_top3": warm_runs[0]["ranking"][:3],
        "verdict": warm_runs[0]["verdict"],
        "baseline_objective": warm_runs[0]["baseline_objective"],
        "cold_refit_objectives": phis,
        "warm_refit_delta_bic": {f"{e}({t})": ranked[(e, t)]["delta_bic"] for e, t in ranked},
        "settings": {"seed": seed, "repeats": repeats, "n_baseline": n_baseline, "budget": budget.__dict__},
    }


if __name__ == "__main__":  # pragma: no cover
    print(json.dumps(bench_improve(), indent=1))
