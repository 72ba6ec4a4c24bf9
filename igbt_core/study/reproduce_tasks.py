"""The study's tasks and their records: what one identification run is, how it runs in a worker,
and how its JSON record is kept in ``runs.jsonl`` (see :mod:`igbt_core.study.reproduce`).

A task is ``(method, setting, seed)``; run ``k`` uses ``np.random.default_rng(seed0 + k)``. The
worker-side state (the noisy problem, the predictor and the references) is built from a
:class:`ContextSpec` that travels with every task (:class:`TaskItem`) and is made once per
process (:func:`worker_context`), so a task's record depends only on its seed and settings —
not on the backend, the number of workers or which worker ran it.
"""

from __future__ import annotations

import gzip
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from igbt_core.estimation.methods import GRIDS, MethodConfig, identify, preset
from igbt_core.estimation.metrics import relative_parameter_error
from igbt_core.estimation.problem import Problem
from igbt_core.simulate.threads import numba_threads
from igbt_core.study.casestudy import OUTPUTS, case_study
from igbt_core.study.pseudo_true import (
    NOISY_OPTIMUM_PATH,
    PSEUDO_TRUE_PATH,
    Predictor,
    case_study_problem,
    load_or_compute,
)

__all__ = [
    "METHODS",
    "HEADLINE",
    "MATCHED_BUDGETS",
    "HISTORY_GRID",
    "TIMING_FIELDS",
    "Task",
    "ContextSpec",
    "WorkerContext",
    "TaskItem",
    "setting_label",
    "setting_order",
    "setting_value",
    "matched_config",
    "build_tasks",
    "expected_cost",
    "longest_first",
    "m_id_matrix",
    "context_spec",
    "worker_context",
    "run_task",
    "run_task_item",
    "warm_workers",
    "rounded",
    "read_records",
    "compress_runs",
]

METHODS = ("M1", "M2", "M3", "M4", "M5", "M6")
HEADLINE: dict[str, dict[str, int]] = {
    "M1": {"n_ref": 10},
    "M2": {"n_pop": 50, "n_gen": 20},
    **{m: {"n_sim": 500} for m in ("M3", "M4", "M5", "M6")},
}
MATCHED_BUDGETS = (50, 100, 150, 300, 600, 1200, 2400)
HISTORY_GRID: tuple[int, ...] = tuple(int(v) for v in np.unique(np.round(np.geomspace(10, 20000, 34))))
TIMING_FIELDS = ("seconds", "cpu_seconds")


# --------------------------------------------------------------------------- tasks


@dataclass(frozen=True)
class Task:
    """One identification run: ``method`` at ``setting`` (label) with ``seed``."""

    method: str
    setting: str
    group: str  # "grid" (paper settings) or "matched" (budget caps)
    seed: int
    config: MethodConfig

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.method, self.setting, self.seed)


def setting_label(overrides: Mapping[str, int]) -> str:
    """``{"n_pop": 50, "n_gen": 20}`` → ``"n_pop=50,n_gen=20"``."""
    return ",".join(f"{k}={v}" for k, v in overrides.items())


def setting_order(setting: str) -> tuple[int, ...]:
    """Numeric sort key of a setting label (``n_ref=5`` before ``n_ref=10``)."""
    return tuple(int(part.partition("=")[2]) for part in setting.split(",") if part.partition("=")[2].isdigit())


def setting_value(setting: str, key: str) -> int | None:
    """The value of ``key`` in a setting label, or None."""
    for part in setting.split(","):
        k, _, v = part.partition("=")
        if k == key:
            return int(v)
    return None


def matched_config(method: str, budget: int) -> MethodConfig:
    """``method`` capped at total N_eval = ``budget`` (rule in :mod:`igbt_core.study.reproduce`)."""
    if budget < 40:
        raise ValueError("matched budgets must be ≥ 40 evaluations")
    base = preset(method)
    n_sim = budget // 2 if base.tightening is not None else 0
    rest = budget - n_sim
    if base.refinement == "multistart":
        return replace(base, n_sim=n_sim, n_ref=rest, budget=budget)
    return replace(base, n_sim=n_sim, n_pop=20, n_gen=max(1, rest // 2 // 20), max_nfev=rest, budget=budget)


def build_tasks(
    methods: Sequence[str] = METHODS,
    *,
    runs: int = 100,
    seed0: int = 0,
    grid: bool = True,
    matched_budget: bool = True,
    budgets: Sequence[int] = MATCHED_BUDGETS,
    settings: Mapping[str, Sequence[Mapping[str, int]]] | None = None,
    headline: Mapping[str, Mapping[str, int]] | None = None,
    solver: Mapping[str, Any] | None = None,
) -> list[Task]:
    """All tasks: per method its grid settings (or only the headline one), then the budgets.

    ``solver`` overrides local-solver fields of every task's :class:`MethodConfig` (e.g.
    ``{"x_scale": "jac"}``, the setting before issue 15, for a baseline); it is not part of the
    setting label, so the records of both share their keys."""
    grids = {**GRIDS, **(settings or {})}
    heads = {**HEADLINE, **(headline or {})}
    tasks: list[Task] = []
    for m in methods:
        m = m.upper()
        chosen = [dict(s) for s in grids[m]] if grid else []
        if dict(heads[m]) not in chosen:
            chosen.append(dict(heads[m]))
        for s in chosen:
            cfg = preset(m, **s)
            tasks += [Task(m, setting_label(s), "grid", seed0 + k, cfg) for k in range(runs)]
        if matched_budget:
            for b in budgets:
                cfg = matched_config(m, int(b))
                tasks += [Task(m, f"budget={int(b)}", "matched", seed0 + k, cfg) for k in range(runs)]
    if solver:
        tasks = [replace(t, config=replace(t.config, **dict(solver))) for t in tasks]
    return tasks


#: relative cost of one forward-sensitivity simulation against a state-only one (measured on the
#: case study: ≈ 2.0 ms vs 0.3 ms) and the evaluations of one converged local run (≈ 50)
_SENSITIVITY_COST = 7.0
_LOCAL_RUN_EVALUATIONS = 50


def expected_cost(config: MethodConfig) -> float:
    """A task's rough cost in state-only simulations, to order tasks (not a measurement)."""
    local = _LOCAL_RUN_EVALUATIONS * _SENSITIVITY_COST
    if config.refinement == "multistart":
        cost = config.n_sim + config.n_ref * local
        if config.budget is not None:
            cost = min(cost, config.n_sim + (config.budget - config.n_sim) * _SENSITIVITY_COST)
        return float(cost)
    return float(config.n_sim + config.n_pop * config.n_gen + local)


def longest_first(tasks: Sequence[Task]) -> list[Task]:
    """``tasks`` by decreasing :func:`expected_cost` (stable): the longest start first, so no
    long task is left for the end of a run while the other workers idle."""
    return sorted(tasks, key=lambda t: -expected_cost(t.config))


def m_id_matrix(source: str = "table3") -> np.ndarray:
    """M_id (outputs × parameters): ``"table3"`` (the paper's) or ``"computed"`` (STRIKE-GOLDD rank test)."""
    if source == "table3":
        return np.asarray(case_study().m_id_table3, dtype=np.int8)
    if source == "computed":
        from igbt_core.identifiability import structural_identifiability
        from igbt_core.models.builtin import fedbatch

        return np.asarray(structural_identifiability(fedbatch().to_symbolic()).m_id, dtype=np.int8)
    raise ValueError("m_id must be 'table3' or 'computed'")


# --------------------------------------------------------------------------- worker side


@dataclass(frozen=True)
class ContextSpec:
    """What a worker needs to run tasks: the M_id source, θ^pseudo, the identifiable subset (its
    indices) and Φ* of the noisy problem (the reference optimum)."""

    m_id: str
    theta_ref: tuple[float, ...]
    subset: tuple[int, ...]
    phi_ref: float


class WorkerContext:
    """Per-process state built from a :class:`ContextSpec`: the noisy problem, the predictor and
    the references."""

    def __init__(self, spec: ContextSpec) -> None:
        self.spec = spec
        self.problem: Problem = case_study_problem("noisy")
        self.predictor = Predictor("noisy")
        self.m_id = m_id_matrix(spec.m_id)
        self.theta_ref = np.asarray(spec.theta_ref, float)
        self.subset = list(spec.subset)
        self.phi_ref = float(spec.phi_ref)


@dataclass(frozen=True)
class TaskItem:
    """A task as shipped to a worker: the context it runs in and the numba thread count to use
    (``None``: leave it as it is)."""

    spec: ContextSpec
    task: Task
    threads: int | None = 1


@lru_cache(maxsize=1)
def worker_context(spec: ContextSpec) -> WorkerContext:
    """This process's context for ``spec``, built on first use (and again only for another spec)."""
    return WorkerContext(spec)


def run_task_item(item: TaskItem) -> dict[str, Any]:
    """Worker entry point (any backend): run ``item.task`` in this process's context.

    numba's thread count is per calling thread, so it is set in the thread that runs the task."""
    if item.threads is not None:
        import numba

        numba.set_num_threads(item.threads)
    return run_task(worker_context(item.spec), item.task)


def context_spec(pt: Mapping[str, Any], opt: Mapping[str, Any], m_id: str) -> ContextSpec:
    """The workers' context from θ^pseudo (``pt``) and the noisy optimum (``opt``)."""
    return ContextSpec(
        m_id,
        tuple(float(v) for v in pt["parameters"].values()),
        tuple(int(i) for i in pt["practically_identifiable_indices"]),
        float(opt["objective"]),
    )


def _warm(spec: ContextSpec) -> None:
    with numba_threads(1):
        worker_context(spec)


def warm_workers(
    client: Any,
    m_id: str = "table3",
    pseudo_true_path: str | Path | None = None,
    optimum_path: str | Path | None = None,
) -> None:
    """Build the per-process context on every worker of a Dask ``client`` now (benchmarks: so the
    first task of each worker does not carry the set-up; the thread count is set per task)."""
    pt = load_or_compute(pseudo_true_path or PSEUDO_TRUE_PATH, kind="clean", progress=False)
    opt = load_or_compute(optimum_path or NOISY_OPTIMUM_PATH, kind="noisy", progress=False)
    client.run(_warm, context_spec(pt, opt, m_id))


# --------------------------------------------------------------------------- one record


def rounded(v: float, sig: int = 6) -> float | None:
    """Round to ``sig`` significant digits; None for non-finite (JSON has no inf)."""
    v = float(v)
    return float(f"{v:.{sig}g}") if math.isfinite(v) else None


def _history_on_grid(history: Sequence[tuple[int, float]]) -> list[float | None]:
    if not history:
        return [None] * len(HISTORY_GRID)
    ns = np.array([h[0] for h in history])
    phis = np.minimum.accumulate(np.array([h[1] for h in history], dtype=float))
    idx = np.searchsorted(ns, np.asarray(HISTORY_GRID), side="right") - 1
    return [rounded(phis[i], 8) if i >= 0 else None for i in idx]


def run_task(ctx: WorkerContext, task: Task) -> dict[str, Any]:
    """Run one task and return its JSON-able record (eqs 21–26, see :mod:`igbt_core.study.reproduce`)."""
    base: dict[str, Any] = {"method": task.method, "setting": task.setting, "group": task.group, "seed": task.seed}
    rng = np.random.default_rng(task.seed)
    cpu0 = time.process_time()
    try:
        res = identify(ctx.problem, task.config, rng, m_id=ctx.m_id, seed=task.seed)
    except Exception as err:  # a failed run is a result, not a crash of the whole study
        return {**base, "error": f"{type(err).__name__}: {err}", "seconds": 0.0, "cpu_seconds": 0.0}
    cpu = time.process_time() - cpu0
    theta = res.theta
    table, total = ctx.predictor.nrmse(theta)
    eps = relative_parameter_error(theta, ctx.theta_ref)
    phi = float(res.objective)
    box = res.box
    return {
        **base,
        "objective": phi if math.isfinite(phi) else None,
        "gap_ref": rounded((phi - ctx.phi_ref) / abs(ctx.phi_ref), 8),
        "n_eval": int(res.n_eval),
        "n_eval_screening": int(res.n_eval_screening),
        "n_eval_refinement": int(res.n_eval_refinement),
        "state_sims": int(res.state_sims),
        "sensitivity_sims": int(res.sensitivity_sims),
        "n_local_runs": len(res.refinement.runs),
        "nrmse": {e: {o: rounded(v) for o, v in row.items()} for e, row in table.items()},
        "nrmse_total": rounded(total),
        "nrmse_fit": rounded(sum(table[e][o] for e in ("AV1", "AV2") for o in OUTPUTS)),
        "nrmse_cv": rounded(sum(table["CV"][o] for o in OUTPUTS)),
        "eps": [rounded(v) for v in eps],
        "eps_bar": rounded(float(eps.mean())),
        "eps_identifiable": rounded(float(eps[ctx.subset].mean())) if ctx.subset else None,
        "log10_theta": [rounded(v, 9) for v in res.x],
        "box_log10": None
        if box is None
        else [[rounded(v, 9) for v in np.log10(box.lower)], [rounded(v, 9) for v in np.log10(box.upper)]],
        "box_contains_pseudo_true": None
        if box is None
        else [bool(lo <= t <= hi) for lo, t, hi in zip(box.lower, ctx.theta_ref, box.upper, strict=True)],
        "history": _history_on_grid(res.history),
        "seconds": float(res.seconds),
        "cpu_seconds": float(cpu),  # this process's CPU time for identify (one numba thread per task)
    }


# --------------------------------------------------------------------------- persistence


def read_records(path: Path) -> dict[tuple[str, str, int], dict[str, Any]]:
    """Records of ``runs.jsonl`` and of its compressed twin ``runs.jsonl.gz`` (see :func:`compress_runs`)."""
    out: dict[tuple[str, str, int], dict[str, Any]] = {}
    gz = path.with_name(path.name + ".gz")
    texts = [gzip.decompress(gz.read_bytes()).decode()] if gz.exists() else []
    if path.exists():
        texts.append(path.read_text())
    for text in texts:
        for line in text.splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by an interrupted run: that task is run again
            out[(rec["method"], rec["setting"], int(rec["seed"]))] = rec
    return out


def compress_runs(out_dir: str | Path) -> Path:
    """Merge ``runs.jsonl`` into ``runs.jsonl.gz`` (sorted by key) and delete the plain file.

    Resuming still works: new records are appended to a fresh ``runs.jsonl`` and both are read.
    """
    path = Path(out_dir) / "runs.jsonl"
    recs = read_records(path)
    lines = [json.dumps(recs[k], allow_nan=False, separators=(",", ":")) for k in sorted(recs)]
    gz = path.with_name(path.name + ".gz")
    gz.write_bytes(gzip.compress(("\n".join(lines) + "\n").encode(), mtime=0))
    path.unlink(missing_ok=True)
    return gz
