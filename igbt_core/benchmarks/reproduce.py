"""``igbt bench reproduce``: a stratified sample of the paper's grid and the full grid's wall time.

The sample is every setting of the paper's grids (``methods.GRIDS``: M1 3, M2 3, M3–M6 5
settings each, 26 in all) with ``runs`` seeds ``0 … runs−1`` each, run through
:func:`igbt_core.study.reproduce.reproduce` itself on ``workers`` processes, twice in one
process so both have the same machine:

* **current**: the library's settings (TRF ``x_scale = 1`` in log10, the longest tasks first);
* **baseline**: the same tasks with the settings before issue 15 (``x_scale = "jac"``, an exact
  Jacobian at every point, tasks in the order they are planned).

Reported per variant: tasks, wall seconds, CPU seconds (this process and its workers,
``getrusage``), per-setting mean task CPU and wall seconds and N_eval, and
``extrapolated_grid_wall_seconds``: the paper grid at 100 runs per setting on this machine's
cores. Model: every one of the 100 runs of a setting takes that setting's measured mean task
**CPU** seconds (``cpu_seconds`` of the records: on a shared machine the wall time of a task
measures the load, its CPU time the work); the 2600 tasks are packed onto ``cores`` workers
longest first (greedy LPT, as ``reproduce`` orders them); the result is that schedule's makespan
plus the sample run's fixed cost per worker (CPU seconds not spent in tasks — process start-up,
imports, contexts, kernels loading — divided by the workers). That is the wall time on the cores
when nothing else runs on them. ``extrapolated_grid_wall_seconds_at_measured_load`` does the same
with the tasks' wall seconds and the measured wall overhead: the grid under the load of the run.

How the two variants' results compare is reported too: per method, the median and worst relative
difference of Φ over the tasks and the fraction of runs reaching Φ* (gap ≤ 1e-4) in each.
"""

from __future__ import annotations

import heapq
import json
import os
import resource
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from statistics import mean, median
from typing import Any

__all__ = ["bench_reproduce", "lpt_makespan"]

BASELINE_SOLVER: dict[str, Any] = {"x_scale": "jac", "jacobian_every": 1}
GRID_RUNS = 100
SUCCESS_GAP = 1e-4


def lpt_makespan(durations: Sequence[float], workers: int) -> float:
    """Wall time of ``durations`` on ``workers`` identical workers, longest first (greedy LPT)."""
    if workers < 1:
        raise ValueError("workers must be ≥ 1")
    loads = [0.0] * workers
    for d in sorted(durations, reverse=True):
        heapq.heapreplace(loads, loads[0] + d)
    return max(loads)


def _cpu_seconds() -> float:
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _records(out: Path) -> list[dict[str, Any]]:
    from igbt_core.study.reproduce import read_records

    return list(read_records(out / "runs.jsonl").values())


def _task_cpu(r: Mapping[str, Any]) -> float:
    return float(r.get("cpu_seconds", r["seconds"]))


def _per_setting(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = defaultdict(list)
    for r in records:
        groups[(r["method"], r["setting"])].append(r)
    return [
        {
            "method": m,
            "setting": s,
            "tasks": len(rs),
            "mean_task_seconds": mean(r["seconds"] for r in rs),
            "mean_task_cpu_seconds": mean(_task_cpu(r) for r in rs),
            "mean_n_eval": mean(r.get("n_eval", 0) for r in rs),
        }
        for (m, s), rs in sorted(groups.items())
    ]


def _variant(out: Path, common: Mapping[str, Any], workers: int, cores: int, **options: Any) -> dict[str, Any]:
    from igbt_core.study.reproduce import reproduce

    cpu0, t0 = _cpu_seconds(), time.perf_counter()
    reproduce(out, **common, workers=workers, **options)
    wall, cpu = time.perf_counter() - t0, _cpu_seconds() - cpu0
    records = _records(out)
    settings = _per_setting(records)
    task_cpu = sum(_task_cpu(r) for r in records)
    fixed_cpu = max(cpu - task_cpu, 0.0) / workers
    fixed_wall = max(wall - lpt_makespan([r["seconds"] for r in records], workers), 0.0)
    grid_cpu = [s["mean_task_cpu_seconds"] for s in settings for _ in range(GRID_RUNS)]
    grid_wall = [s["mean_task_seconds"] for s in settings for _ in range(GRID_RUNS)]
    return {
        "tasks": len(records),
        "wall_seconds": wall,
        "cpu_seconds": cpu,
        "task_seconds_sum": sum(r["seconds"] for r in records),
        "task_cpu_seconds_sum": task_cpu,
        "n_eval_sum": sum(int(r.get("n_eval", 0)) for r in records),
        "fixed_seconds_per_worker": fixed_cpu,
        "extrapolated_grid_wall_seconds": lpt_makespan(grid_cpu, cores) + fixed_cpu,
        "extrapolated_grid_cpu_seconds": sum(grid_cpu),
        "extrapolated_grid_wall_seconds_at_measured_load": lpt_makespan(grid_wall, workers) + fixed_wall,
        "per_setting": settings,
        "_records": records,
    }


def _compare(current: Sequence[Mapping[str, Any]], baseline: Sequence[Mapping[str, Any]],
             phi_star: float) -> dict[str, Any]:
    """Per method: relative Φ difference current − baseline (median, worst) and success fractions."""
    base = {(r["method"], r["setting"], r["seed"]): r for r in baseline}
    by_method: dict[str, list[tuple[float, float]]] = defaultdict(list)
    for r in current:
        b = base.get((r["method"], r["setting"], r["seed"]))
        if b is None or r.get("objective") is None or b.get("objective") is None:
            continue
        by_method[r["method"]].append((float(r["objective"]), float(b["objective"])))
    out: dict[str, Any] = {}
    for m, pairs in sorted(by_method.items()):
        rel = [(c - b) / abs(b) for c, b in pairs]
        out[m] = {
            "tasks": len(pairs),
            "objective_relative_difference_median": median(rel),
            "objective_relative_difference_max": max(rel, key=abs),
            "success_current": mean((c - phi_star) / phi_star <= SUCCESS_GAP for c, _ in pairs),
            "success_baseline": mean((b - phi_star) / phi_star <= SUCCESS_GAP for _, b in pairs),
        }
    return out


def bench_reproduce(
    runs: int = 10,
    workers: int = 2,
    baseline: bool = True,
    methods: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the stratified sample (current, then baseline) and extrapolate the 100-run grid."""
    from igbt_core.study.pseudo_true import NOISY_OPTIMUM_PATH, load_or_compute
    from igbt_core.study.reproduce import METHODS

    if runs < 1:
        raise ValueError("runs must be ≥ 1")
    cores = os.cpu_count() or 1
    chosen = tuple(methods or METHODS)
    common: dict[str, Any] = {
        "runs": runs, "methods": chosen, "grid": True, "matched_budget": False, "figures": False,
        "progress": False, "resume": False,
    }
    phi_star = float(load_or_compute(NOISY_OPTIMUM_PATH, kind="noisy", progress=False)["objective"])
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="igbt-bench-reproduce-") as tmp:
        root = Path(tmp)
        if progress:
            progress(f"current settings: {runs} runs of every grid setting on {workers} workers")
        current = _variant(root / "current", common, workers, cores)
        base = None
        if baseline:
            if progress:
                progress("baseline: the same tasks with x_scale='jac', exact Jacobians, in planned order")
            base = _variant(root / "baseline", common, workers, cores, solver=BASELINE_SOLVER, order="submitted")
    result: dict[str, Any] = {
        "tasks": current["tasks"],
        "wall_seconds": current["wall_seconds"],
        "cpu_seconds": current["cpu_seconds"],
        "extrapolated_grid_wall_seconds": current["extrapolated_grid_wall_seconds"],
        "runs": runs,
        "workers": workers,
        "cores": cores,
        "grid_runs": GRID_RUNS,
        "methods": list(chosen),
        "load_average_before": list(load_before),
        "load_average_after": list(os.getloadavg()),
        "current": {k: v for k, v in current.items() if k != "_records"},
    }
    if base is not None:
        result["baseline"] = {k: v for k, v in base.items() if k != "_records"} | {"solver": BASELINE_SOLVER,
                                                                                   "order": "submitted"}
        result["speedup_wall"] = base["wall_seconds"] / current["wall_seconds"]
        result["speedup_cpu"] = base["cpu_seconds"] / current["cpu_seconds"]
        result["speedup_extrapolated"] = (
            base["extrapolated_grid_wall_seconds"] / current["extrapolated_grid_wall_seconds"]
        )
        result["n_eval_ratio"] = current["n_eval_sum"] / base["n_eval_sum"]
        result["same_results"] = _compare(current["_records"], base["_records"], phi_star)
    json.dumps(result)  # JSON-able
    return result
