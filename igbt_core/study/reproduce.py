"""Reproduce the paper's evaluation (Table IV, Figs 1–4) and a matched-budget comparison.

One *task* is one identification run ``(method, setting, seed)`` on the NOISY data of AV1 + AV2
(``Problem`` with σ at the measured values, M_id of Table III by default). Run ``k`` uses
``np.random.default_rng(seed0 + k)``; the result of a task depends only on its seed and
settings, not on the number of workers. For each run we record (eqs 21–26):

* NRMSE_{e,ℓ} and NRMSE_total over AV1, AV2 and CV (model prediction with θ̂ vs the noisy
  measurements; CV is predicted, never fitted);
* ε_j and ε̄ against θ^pseudo (:mod:`igbt_core.study.pseudo_true`), and ε̄ over the practically
  identifiable subset (FIM rule, see there);
* Φ(θ̂), its relative gap to the reference optimum Φ* of the noisy problem, N_eval, the
  simulation counts, the run time and the convergence history (best Φ vs N_eval).

Settings: the paper's grids (``methods.GRIDS``); headline settings (Table IV) ``HEADLINE``:
M1 N_ref = 10, M2 N_pop = 50 / N_gen = 20, M3–M6 N_sim = 500 (n_best = 10, N_ref = 10 or GA 20×10).
Matched budgets (:func:`matched_config`): every method capped at the same total N_eval = B via
``MethodConfig(budget=B)``. BT methods screen N_sim = B/2; multi-start methods start local runs
until the cap; GA methods spend half of what is left after screening on the GA (N_pop = 20,
N_gen = ⌊(B − N_sim)/2/20⌋) and the rest on the local refinement of the best individual.

Execution: ``workers`` local processes (a spawn pool, one numba thread each), or a Dask cluster
(``scheduler="local"`` for a loopback ``LocalCluster`` of ``workers`` processes, ``"tcp://…"``
for an existing scheduler; :mod:`igbt_core.engine`). Every task carries its seed, so the records
do not depend on the backend; a task whose Dask worker dies is re-run and the loss is reported in
``summary.json`` (``execution``).

Results are appended as one JSON line per finished task to ``out_dir/runs.jsonl``; a restart
skips the finished keys. Summaries: ``table4.json``/``table4.md``, ``matched.json``/``.csv``,
``fig1``–``fig4`` and ``fig_matched`` (PNG + JSON/CSV data), ``summary.json``.
"""

from __future__ import annotations

import csv
import gzip
import json
import math
import multiprocessing
import os
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from igbt_core.estimation.methods import GRIDS, MethodConfig, identify, preset
from igbt_core.estimation.metrics import median_iqr, relative_parameter_error, success_fraction
from igbt_core.estimation.problem import Problem
from igbt_core.estimation.screening import screen, tighten
from igbt_core.estimation.tightening import joint_elites, output_elites
from igbt_core.study.casestudy import OUTPUTS, case_study
from igbt_core.study.pseudo_true import (
    EVALUATED_EXPERIMENTS,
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
    "SUCCESS_RTOLS",
    "HISTORY_GRID",
    "TIMING_FIELDS",
    "PAPER_TABLE4",
    "Task",
    "setting_label",
    "matched_config",
    "build_tasks",
    "m_id_matrix",
    "reproduce",
    "compress_runs",
]

METHODS = ("M1", "M2", "M3", "M4", "M5", "M6")
HEADLINE: dict[str, dict[str, int]] = {
    "M1": {"n_ref": 10},
    "M2": {"n_pop": 50, "n_gen": 20},
    **{m: {"n_sim": 500} for m in ("M3", "M4", "M5", "M6")},
}
MATCHED_BUDGETS = (50, 100, 150, 300, 600, 1200, 2400)
SUCCESS_RTOLS = (1e-6, 1e-4, 1e-2)
PRIMARY_RTOL = 1e-4
HISTORY_GRID: tuple[int, ...] = tuple(int(v) for v in np.unique(np.round(np.geomspace(10, 20000, 34))))
TIMING_FIELDS = ("seconds",)
PAPER_TABLE4: dict[str, tuple[float, float, float, float]] = {  # NRMSE median, IQR, ε̄ median, IQR
    "M1": (8.9, 0.1, 1.5, 0.1),
    "M2": (8.9, 0.1, 1.5, 0.1),
    "M3": (6.6, 0.3, 1.0, 0.2),
    "M4": (7.6, 0.3, 1.2, 0.3),
    "M5": (7.5, 0.2, 1.1, 0.2),
    "M6": (7.1, 0.2, 0.8, 0.2),
}
BT_METHODS = ("M3", "M4", "M5", "M6")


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


def matched_config(method: str, budget: int) -> MethodConfig:
    """``method`` capped at total N_eval = ``budget`` (rule in the module docstring)."""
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
) -> list[Task]:
    """All tasks: per method its grid settings (or only the headline one), then the budgets."""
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
    return tasks


def m_id_matrix(source: str = "table3") -> np.ndarray:
    """M_id (outputs × parameters): ``"table3"`` (the paper's) or ``"computed"`` (STRIKE-GOLDD rank test)."""
    if source == "table3":
        return np.asarray(case_study().m_id_table3, dtype=np.int8)
    if source == "computed":
        from igbt_core.identifiability import structural_identifiability
        from igbt_core.models.builtin import fedbatch

        return np.asarray(structural_identifiability(fedbatch().to_symbolic()).m_id, dtype=np.int8)
    raise ValueError("m_id must be 'table3' or 'computed'")


# --------------------------------------------------------------------------- workers


@dataclass(frozen=True)
class _ContextSpec:
    m_id: str
    theta_ref: tuple[float, ...]
    subset: tuple[int, ...]
    phi_ref: float
    threads: int | None = None


class _Context:
    """Per-process state: the noisy problem (built once), the predictor and the references."""

    def __init__(self, spec: _ContextSpec) -> None:
        self.spec = spec
        self.problem: Problem = case_study_problem("noisy")
        self.predictor = Predictor("noisy")
        self.m_id = m_id_matrix(spec.m_id)
        self.theta_ref = np.asarray(spec.theta_ref, float)
        self.subset = list(spec.subset)
        self.phi_ref = float(spec.phi_ref)


_CTX: _Context | None = None


def _init_worker(spec: _ContextSpec) -> None:
    global _CTX
    if spec.threads is not None:
        import numba

        numba.set_num_threads(spec.threads)
    _CTX = _Context(spec)


def _run_in_worker(task: Task) -> dict[str, Any]:
    if _CTX is None:
        raise RuntimeError("worker not initialised")
    return run_task(_CTX, task)


def _context_spec(pt: Mapping[str, Any], opt: Mapping[str, Any], m_id: str) -> _ContextSpec:
    """The workers' context from θ^pseudo (``pt``) and the noisy optimum (``opt``)."""
    return _ContextSpec(
        m_id,
        tuple(float(v) for v in pt["parameters"].values()),
        tuple(int(i) for i in pt["practically_identifiable_indices"]),
        float(opt["objective"]),
    )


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
    client.run(_init_worker, replace(_context_spec(pt, opt, m_id), threads=1))


def _run_on_cluster(item: tuple[_ContextSpec, Task]) -> dict[str, Any]:
    """Dask worker side: build this process's context on its first task (or when the protocol
    changed), then run the task."""
    spec, task = item
    if _CTX is None or _CTX.spec != spec:
        _init_worker(spec)
    assert _CTX is not None
    if spec.threads is not None:  # numba's thread count is per calling thread: set it in the one running tasks
        import numba

        numba.set_num_threads(spec.threads)
    return run_task(_CTX, task)


def _r(v: float, sig: int = 6) -> float | None:
    """Round to ``sig`` significant digits; None for non-finite (JSON has no inf)."""
    v = float(v)
    return float(f"{v:.{sig}g}") if math.isfinite(v) else None


def _history_on_grid(history: Sequence[tuple[int, float]]) -> list[float | None]:
    if not history:
        return [None] * len(HISTORY_GRID)
    ns = np.array([h[0] for h in history])
    phis = np.minimum.accumulate(np.array([h[1] for h in history], dtype=float))
    idx = np.searchsorted(ns, np.asarray(HISTORY_GRID), side="right") - 1
    return [_r(phis[i], 8) if i >= 0 else None for i in idx]


def run_task(ctx: _Context, task: Task) -> dict[str, Any]:
    """Run one task and return its JSON-able record (see module docstring)."""
    base: dict[str, Any] = {"method": task.method, "setting": task.setting, "group": task.group, "seed": task.seed}
    rng = np.random.default_rng(task.seed)
    try:
        res = identify(ctx.problem, task.config, rng, m_id=ctx.m_id, seed=task.seed)
    except Exception as err:  # a failed run is a result, not a crash of the whole study
        return {**base, "error": f"{type(err).__name__}: {err}", "seconds": 0.0}
    theta = res.theta
    table, total = ctx.predictor.nrmse(theta)
    eps = relative_parameter_error(theta, ctx.theta_ref)
    phi = float(res.objective)
    box = res.box
    rec: dict[str, Any] = {
        **base,
        "objective": phi if math.isfinite(phi) else None,
        "gap_ref": _r((phi - ctx.phi_ref) / abs(ctx.phi_ref), 8),
        "n_eval": int(res.n_eval),
        "n_eval_screening": int(res.n_eval_screening),
        "n_eval_refinement": int(res.n_eval_refinement),
        "state_sims": int(res.state_sims),
        "sensitivity_sims": int(res.sensitivity_sims),
        "n_local_runs": len(res.refinement.runs),
        "nrmse": {e: {o: _r(v) for o, v in row.items()} for e, row in table.items()},
        "nrmse_total": _r(total),
        "nrmse_fit": _r(sum(table[e][o] for e in ("AV1", "AV2") for o in OUTPUTS)),
        "nrmse_cv": _r(sum(table["CV"][o] for o in OUTPUTS)),
        "eps": [_r(v) for v in eps],
        "eps_bar": _r(float(eps.mean())),
        "eps_identifiable": _r(float(eps[ctx.subset].mean())) if ctx.subset else None,
        "log10_theta": [_r(v, 9) for v in res.x],
        "box_log10": None
        if box is None
        else [[_r(v, 9) for v in np.log10(box.lower)], [_r(v, 9) for v in np.log10(box.upper)]],
        "box_contains_pseudo_true": None
        if box is None
        else [bool(lo <= t <= hi) for lo, t, hi in zip(box.lower, ctx.theta_ref, box.upper, strict=True)],
        "history": _history_on_grid(res.history),
        "seconds": float(res.seconds),
    }
    return rec


# --------------------------------------------------------------------------- persistence


def _read_records(path: Path) -> dict[tuple[str, str, int], dict[str, Any]]:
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
    recs = _read_records(path)
    lines = [json.dumps(recs[k], allow_nan=False, separators=(",", ":")) for k in sorted(recs)]
    gz = path.with_name(path.name + ".gz")
    gz.write_bytes(gzip.compress(("\n".join(lines) + "\n").encode(), mtime=0))
    path.unlink(missing_ok=True)
    return gz


def _write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")


def _write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    if not rows:
        path.write_text("")
        return
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


# --------------------------------------------------------------------------- statistics


def _vals(recs: Iterable[Mapping[str, Any]], field: str) -> np.ndarray:
    return np.array([np.inf if r.get(field) is None else float(r[field]) for r in recs], dtype=float)


def _stats(values: np.ndarray) -> dict[str, float | int | None]:
    v = np.asarray(values, float)
    v = v[~np.isnan(v)]
    if v.size == 0:
        return {"median": None, "iqr": None, "q25": None, "q75": None, "n": 0}
    big = np.where(np.isfinite(v), v, 1e300)
    q25, q75 = np.percentile(big, [25.0, 75.0])
    med, iqr = median_iqr(big)
    return {
        "median": _r(med, 8) if med < 1e299 else None,
        "iqr": _r(iqr, 8) if q75 < 1e299 else None,
        "q25": _r(q25, 8) if q25 < 1e299 else None,
        "q75": _r(q75, 8) if q75 < 1e299 else None,
        "n": int(v.size),
    }


def _box_stats(
    ok: Sequence[Mapping[str, Any]], x_opt: np.ndarray | None, names: Sequence[str]
) -> dict[str, Any] | None:
    """How often the tightened box contained θ^pseudo and the noisy-data optimum (BT methods only)."""
    boxed = [r for r in ok if r.get("box_log10") is not None]
    if not boxed:
        return None
    pt = np.array([r["box_contains_pseudo_true"] for r in boxed], bool)
    out: dict[str, Any] = {
        "n": len(boxed),
        "contains_pseudo_true_all": float(pt.all(axis=1).mean()),
        "contains_pseudo_true": {n: float(v) for n, v in zip(names, pt.mean(axis=0), strict=True)},
    }
    if x_opt is not None:
        lo = np.array([r["box_log10"][0] for r in boxed], float)
        hi = np.array([r["box_log10"][1] for r in boxed], float)
        inside = (lo <= x_opt + 1e-6) & (x_opt - 1e-6 <= hi)
        out["contains_noisy_optimum_all"] = float(inside.all(axis=1).mean())
        out["contains_noisy_optimum"] = {n: float(v) for n, v in zip(names, inside.mean(axis=0), strict=True)}
        out["median_log10_width"] = {n: float(v) for n, v in zip(names, np.median(hi - lo, axis=0), strict=True)}
    return out


def _group_stats(
    recs: Sequence[Mapping[str, Any]], phi_star: float, names: Sequence[str], x_opt: np.ndarray | None = None
) -> dict[str, Any]:
    ok = [r for r in recs if "error" not in r]
    phi = _vals(ok, "objective")
    gap = (phi - phi_star) / abs(phi_star)
    eps = np.array([[np.inf if v is None else v for v in r["eps"]] for r in ok], float).reshape(len(ok), len(names))
    out: dict[str, Any] = {
        "n_runs": len(recs),
        "n_errors": len(recs) - len(ok),
        "nrmse_total": _stats(_vals(ok, "nrmse_total")),
        "eps_bar": _stats(_vals(ok, "eps_bar")),
        "eps_identifiable": _stats(_vals(ok, "eps_identifiable")),
        "n_eval": _stats(_vals(ok, "n_eval")),
        "nrmse_fit": _stats(_vals(ok, "nrmse_fit")),
        "nrmse_cv": _stats(_vals(ok, "nrmse_cv")),
        "objective": _stats(phi),
        "gap": _stats(gap),
        "success": {f"{t:g}": success_fraction(phi, phi_star, t) if ok else None for t in SUCCESS_RTOLS},
        "seconds": _stats(_vals(ok, "seconds")),
        "sensitivity_sims": _stats(_vals(ok, "sensitivity_sims")),
        "eps_per_parameter": {n: _stats(eps[:, j]) for j, n in enumerate(names)},
        "box": _box_stats(ok, x_opt, names),
    }
    return out


def _by_setting(records: Iterable[Mapping[str, Any]]) -> dict[tuple[str, str], list[Mapping[str, Any]]]:
    out: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in records:
        out.setdefault((r["method"], r["setting"]), []).append(r)
    for v in out.values():
        v.sort(key=lambda r: r["seed"])
    return out


def _setting_order(setting: str) -> tuple[int, ...]:
    """Numeric sort key of a setting label (``n_ref=5`` before ``n_ref=10``)."""
    return tuple(int(part.partition("=")[2]) for part in setting.split(",") if part.partition("=")[2].isdigit())


def _setting_value(setting: str, key: str) -> int | None:
    for part in setting.split(","):
        k, _, v = part.partition("=")
        if k == key:
            return int(v)
    return None


# --------------------------------------------------------------------------- figures


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


COLORS = {"M1": "#9467bd", "M2": "#000000", "M3": "#e69f00", "M4": "#d55e00", "M5": "#56b4e9", "M6": "#0072b2"}


def _fig1(out: Path, problem: Problem, m_id: np.ndarray, theta_ref: np.ndarray, x_opt: np.ndarray, seed: int) -> None:
    """Stage-1 screening at N_sim = 300, n_best = 10 (paper Fig. 1)."""
    plt = _plt()
    rng = np.random.default_rng(seed)
    cache, ranking = screen(problem, 300, rng)
    lo, hi = problem.log10_bounds()
    u = (np.log10(cache.samples) - lo) / (hi - lo)
    je = joint_elites(ranking.phi, 10, ranking.feasible)
    oe = output_elites(ranking.phi_out, 10, ranking.feasible)
    names = problem.parameter_names
    pools = [sorted({int(i) for ell, e in enumerate(oe) if m_id[ell, j] for i in e}) for j in range(len(names))]
    boxes = {
        mode: tighten(
            cache.samples,
            ranking,
            mode=mode,
            n_best=10,
            m_id=m_id,
            prior_lower=problem.prior_lower,
            prior_upper=problem.prior_upper,
            output_names=problem.output_names,
        )
        for mode in ("joint", "ig")
    }
    u_ref = (np.log10(theta_ref) - lo) / (hi - lo)
    u_opt = (np.asarray(x_opt) - lo) / (hi - lo)
    data = {
        "n_sim": 300,
        "n_best": 10,
        "seed": seed,
        "parameter_names": list(names),
        "normalisation": "u = (log10 theta - log10 LB) / (log10 UB - log10 LB)",
        "samples_u": [[_r(v, 5) for v in row] for row in u],
        "feasible": [bool(f) for f in ranking.feasible],
        "joint_elites": [int(i) for i in je],
        "output_elites": {o: [int(i) for i in e] for o, e in zip(problem.output_names, oe, strict=True)},
        "ig_pools": {n: p for n, p in zip(names, pools, strict=True)},
        "pseudo_true_u": [_r(v) for v in u_ref],
        "noisy_optimum_u": [_r(v) for v in u_opt],
        "boxes_u": {
            m: [
                [_r(v) for v in (np.log10(b.lower) - lo) / (hi - lo)],
                [_r(v) for v in (np.log10(b.upper) - lo) / (hi - lo)],
            ]
            for m, b in boxes.items()
        },
    }
    _write_json(out / "fig1.json", data)
    fig, axes = plt.subplots(2, 4, figsize=(12, 5.2), sharex=True)
    bins = np.linspace(0, 1, 21)
    for j, ax in enumerate(axes.ravel()):
        feas = ranking.feasible
        ax.hist(u[feas, j], bins=bins, density=True, color="0.75", label="LHS samples")
        ax.hist(u[je, j], bins=bins, density=True, color="#f0c000", alpha=0.75, label="joint elites (M3–M4)")
        if pools[j]:
            ax.hist(u[pools[j], j], bins=bins, density=True, color="#3070d0", alpha=0.6, label="IG elites (M5–M6)")
        ax.axvline(u_ref[j], color="red", lw=2, label="pseudo-true")
        ax.axvline(u_opt[j], color="k", lw=1, ls="--", label="noisy-data optimum")
        top = ax.get_ylim()[1]
        for k, (m, col) in enumerate((("joint", "#f0c000"), ("ig", "#3070d0"))):
            b = boxes[m]
            a0, a1 = (np.log10(b.lower[j]) - lo[j]) / (hi[j] - lo[j]), (np.log10(b.upper[j]) - lo[j]) / (hi[j] - lo[j])
            ax.plot([a0, a1], [top * (1.04 + 0.05 * k)] * 2, color=col, lw=3, solid_capstyle="butt")
        ax.set_ylim(0, top * 1.14)
        ax.set_title(names[j] + ("" if pools[j] else " (IG: prior kept)"), fontsize=9)
        ax.set_yticks([])
    for ax in axes[1]:
        ax.set_xlabel("normalised log10 θ")
    axes[0, 0].legend(fontsize=6, loc="upper left")
    fig.suptitle(
        "Stage-1 screening, N_sim = 300, n_best = 10 (bars on top: tightened intervals joint / IG)", fontsize=10
    )
    fig.tight_layout()
    fig.savefig(out / "fig1.png", dpi=100)
    plt.close(fig)


def _curve_stats(recs: Sequence[Mapping[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    h = np.array([[np.inf if v is None else v for v in r["history"]] for r in recs if "error" not in r], float)
    if h.size == 0:
        nan = np.full(len(HISTORY_GRID), np.nan)
        return nan, nan, nan
    h = np.where(np.isfinite(h), h, 1e300)
    q25, q50, q75 = np.percentile(h, [25, 50, 75], axis=0)
    return tuple(np.where(q < 1e299, q, np.nan) for q in (q25, q50, q75))  # type: ignore[return-value]


def _fig2(
    out: Path,
    groups: Mapping[tuple[str, str], Sequence[Mapping[str, Any]]],
    heads: Mapping[str, str],
    grid_stats: Mapping[str, Mapping[str, Any]],
    phi_star: float,
) -> None:
    """Convergence over N_eval (paper Fig. 2): best Φ and gap vs N_eval, and NRMSE vs N_eval per setting."""
    plt = _plt()
    curves: dict[str, Any] = {}
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    grid = np.asarray(HISTORY_GRID)
    for m, s in heads.items():
        recs = groups.get((m, s), [])
        if not recs:
            continue
        q25, q50, q75 = _curve_stats(recs)
        n_fin = np.median(_vals(recs, "n_eval"))
        keep = grid <= max(n_fin, grid[0])
        curves[m] = {
            "setting": s,
            "n_eval": grid.tolist(),
            "q25": [_r(v, 8) for v in q25],
            "median": [_r(v, 8) for v in q50],
            "q75": [_r(v, 8) for v in q75],
            "median_final_n_eval": n_fin,
        }
        col = COLORS.get(m)
        axes[0].plot(grid[keep], q50[keep], color=col, label=f"{m} ({s})")
        axes[0].fill_between(grid[keep], q25[keep], q75[keep], color=col, alpha=0.2)
        g50 = np.maximum((q50 - phi_star) / phi_star, 1e-9)
        g25, g75 = (np.maximum((q - phi_star) / phi_star, 1e-9) for q in (q25, q75))
        axes[1].plot(grid[keep], g50[keep], color=col, label=m)
        axes[1].fill_between(grid[keep], g25[keep], g75[keep], color=col, alpha=0.2)
        # the final result (after the last history grid point, e.g. the GA's closing local run)
        phi_fin = float(np.median(_vals(recs, "objective")))
        axes[0].plot([n_fin], [phi_fin], marker="o", color=col, ms=5)
        axes[1].plot([n_fin], [max((phi_fin - phi_star) / phi_star, 1e-9)], marker="o", color=col, ms=5)
        curves[m]["median_final_objective"] = phi_fin
    rows = []
    for m, per in grid_stats.items():
        xs, ys, es = [], [], []
        for s, st in per.items():
            if st["n_eval"]["median"] is None or st["nrmse_total"]["median"] is None:
                continue
            xs.append(st["n_eval"]["median"])
            ys.append(st["nrmse_total"]["median"])
            es.append(st["nrmse_total"]["iqr"] or 0.0)
            rows.append(
                {
                    "method": m,
                    "setting": s,
                    "n_eval_median": xs[-1],
                    "nrmse_total_median": ys[-1],
                    "nrmse_total_iqr": es[-1],
                    "eps_bar_median": st["eps_bar"]["median"],
                    "gap_median": st["gap"]["median"],
                    "success_1e-4": st["success"]["0.0001"],
                }
            )
        if xs:
            order = np.argsort(xs)
            axes[2].errorbar(
                np.array(xs)[order],
                np.array(ys)[order],
                yerr=np.array(es)[order] / 2,
                marker="o",
                color=COLORS.get(m),
                label=m,
                capsize=2,
            )
    axes[0].set(
        xscale="log",
        yscale="log",
        xlabel="N_eval",
        ylabel="best Φ_PI so far",
        title="convergence, headline settings (median, IQR)",
    )
    axes[1].set(
        xscale="log",
        yscale="log",
        xlabel="N_eval",
        ylabel="(Φ_best − Φ*)/Φ*  (floor 1e-9)",
        title="relative gap to the global optimum",
    )
    axes[2].set(
        xscale="log", xlabel="median N_eval", ylabel="NRMSE_total (median, bar = IQR)", title="all grid settings"
    )
    from matplotlib.ticker import NullFormatter

    axes[2].xaxis.set_minor_formatter(NullFormatter())
    for ax in axes:
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.text(0.01, 0.01, "dots: median final result (N_eval, Φ)", fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig2.png", dpi=100)
    plt.close(fig)
    _write_json(out / "fig2.json", {"phi_star": phi_star, "curves": curves, "settings": rows})
    _write_csv(out / "fig2.csv", rows)


def _fig3(out: Path, grid_stats: Mapping[str, Mapping[str, Any]], head_stats: Mapping[str, Mapping[str, Any]]) -> None:
    """NRMSE_total, ε̄ and ε̄ (identifiable subset) vs N_sim for M3–M6 (paper Fig. 3)."""
    plt = _plt()
    fields = (("nrmse_total", "NRMSE_total"), ("eps_bar", "ε̄ (all 8)"), ("eps_identifiable", "ε̄ (identifiable subset)"))
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.9))
    rows = []
    for m in BT_METHODS:
        per = grid_stats.get(m, {})
        pts = sorted((v, s) for s in per if (v := _setting_value(s, "n_sim")) is not None)
        if not pts:
            continue
        ns = np.array([p[0] for p in pts])
        for ax, (f, _) in zip(axes, fields, strict=True):
            st = [per[s][f] for _, s in pts]
            med = np.array([np.nan if x["median"] is None else x["median"] for x in st])
            q25 = np.array([np.nan if x["q25"] is None else x["q25"] for x in st])
            q75 = np.array([np.nan if x["q75"] is None else x["q75"] for x in st])
            ax.plot(ns, med, marker="o", color=COLORS[m], label=m)
            ax.fill_between(ns, q25, q75, color=COLORS[m], alpha=0.15)
        for n, s in pts:
            rows.append(
                {
                    "method": m,
                    "n_sim": n,
                    **{f"{f}_{k}": per[s][f][k] for f, _ in fields for k in ("median", "q25", "q75")},
                }
            )
    for ax, (f, lab) in zip(axes, fields, strict=True):
        for m in ("M1", "M2"):
            if m in head_stats and head_stats[m][f]["median"] is not None:
                ax.axhline(
                    head_stats[m][f]["median"],
                    color=COLORS[m],
                    ls=":" if m == "M1" else "--",
                    lw=1,
                    label=f"{m} (headline)",
                )
        ax.set(xlabel="N_sim", ylabel=lab)
        _log_ticks(ax, sorted({int(r["n_sim"]) for r in rows}) or [100, 1000])
        if f != "nrmse_total":
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Effect of the screening budget N_sim (median, IQR band)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "fig3.png", dpi=100)
    plt.close(fig)
    _write_json(out / "fig3.json", rows)
    _write_csv(out / "fig3.csv", rows)


def _median_run(recs: Sequence[Mapping[str, Any]]) -> Mapping[str, Any] | None:
    ok = [r for r in recs if "error" not in r and r.get("nrmse_total") is not None]
    if not ok:
        return None
    med = float(np.median([r["nrmse_total"] for r in ok]))
    return min(ok, key=lambda r: (abs(r["nrmse_total"] - med), r["seed"]))


def _fig4(
    out: Path,
    groups: Mapping[tuple[str, str], Sequence[Mapping[str, Any]]],
    heads: Mapping[str, str],
    predictor: Predictor,
    theta_ref: np.ndarray,
) -> None:
    """c_X of the median runs (by NRMSE_total) of M2 and M6 in AV1, AV2, CV (paper Fig. 4)."""
    plt = _plt()
    pick = [m for m in ("M2", "M6") if (m, heads.get(m, "")) in groups] or list(heads)[:2]
    lines: dict[str, Any] = {}
    for m in pick:
        r = _median_run(groups.get((m, heads[m]), []))
        if r is not None:
            theta = 10.0 ** np.array(r["log10_theta"], float)
            lines[m] = {
                "setting": heads[m],
                "seed": r["seed"],
                "nrmse_total": r["nrmse_total"],
                "parameters": [float(v) for v in theta],
                "trajectories": predictor.dense(theta),
            }
    lines["pseudo-true"] = {"parameters": [float(v) for v in theta_ref], "trajectories": predictor.dense(theta_ref)}
    exps = [e.id for e in predictor.experiments]
    fig, axes = plt.subplots(1, len(exps), figsize=(13, 3.8))
    rows = []
    for ax, e in zip(axes, exps, strict=True):
        t = [float(v) for v in predictor.experiments[exps.index(e)].t_out]
        ym = predictor.measured[e]["c_X"]
        ax.plot(t, ym, "o", ms=4, color="k", mfc="none", label="noisy measurements")
        for name, d in lines.items():
            tr = d["trajectories"][e]
            style = {
                "M2": dict(color="#444444", ls="--", lw=1.0),
                "M6": dict(color="#0072b2", ls="--", lw=2.5),
                "pseudo-true": dict(color="red", ls="-", lw=0.8, alpha=0.7),
            }.get(name, dict(ls="--"))
            lab = name if name == "pseudo-true" else f"{name} median run (seed {d['seed']})"
            ax.plot(tr["t"], tr["c_X"], label=lab, **style)
        for k, tk in enumerate(t):
            rows.append({"experiment": e, "t": tk, "c_X_noisy": float(ym[k])})
        ax.set(title=e, xlabel="t [h]", ylabel="c_X [g/L]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig4.png", dpi=100)
    plt.close(fig)
    _write_json(
        out / "fig4.json",
        {"measured_c_X": {e: [float(v) for v in predictor.measured[e]["c_X"]] for e in exps}, "lines": lines},
    )
    _write_csv(out / "fig4.csv", rows)


def _log_ticks(ax: Any, values: Sequence[int]) -> None:
    from matplotlib.ticker import NullFormatter

    ax.set_xscale("log")
    ax.set_xticks(list(values))
    ax.set_xticklabels([str(v) for v in values], fontsize=7)
    ax.xaxis.set_minor_formatter(NullFormatter())


def _fig_matched(out: Path, matched: Mapping[str, Mapping[str, Any]]) -> None:
    """Matched total N_eval: NRMSE_total, ε̄, ε̄ (identifiable), gap and success fractions vs budget."""
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(14, 7))
    spec = (
        ("nrmse_total", "NRMSE_total"),
        ("eps_bar", "ε̄ (all 8)"),
        ("eps_identifiable", "ε̄ (identifiable subset)"),
        ("gap", "(Φ − Φ*)/Φ*  (floor 1e-9)"),
    )
    flat = axes.ravel()
    budgets: set[int] = set()
    for m, per in matched.items():
        pts = sorted((int(b), st) for b, st in per.items())
        if not pts:
            continue
        bs = np.array([p[0] for p in pts])
        budgets |= set(bs.tolist())
        for ax, (f, _) in zip(flat[:4], spec, strict=True):
            med = np.array([np.nan if p[1][f]["median"] is None else p[1][f]["median"] for p in pts], float)
            q25 = np.array([np.nan if p[1][f]["q25"] is None else p[1][f]["q25"] for p in pts], float)
            q75 = np.array([np.nan if p[1][f]["q75"] is None else p[1][f]["q75"] for p in pts], float)
            if f == "gap":
                med, q25, q75 = (np.maximum(v, 1e-9) for v in (med, q25, q75))
            ls = ":" if m == "M1" else "-"
            ax.plot(bs, med, marker="o", ms=4, ls=ls, color=COLORS.get(m), label=m)
            ax.fill_between(bs, q25, q75, color=COLORS.get(m), alpha=0.12)
        for ax, tol in ((flat[4], f"{PRIMARY_RTOL:g}"), (flat[5], "0.01")):
            ls = ":" if m == "M1" else "-"
            ax.plot(bs, [p[1]["success"][tol] for p in pts], marker="o", ms=4, ls=ls, color=COLORS.get(m), label=m)
    for ax, (f, lab) in zip(flat[:4], spec, strict=True):
        ax.set(ylabel=lab)
        if f != "nrmse_total":
            ax.set_yscale("log")
    flat[4].set(ylabel=f"fraction with gap ≤ {PRIMARY_RTOL:g}", ylim=(-0.03, 1.03))
    flat[5].set(ylabel="fraction with gap ≤ 0.01", ylim=(-0.03, 1.03))
    for ax in flat:
        _log_ticks(ax, sorted(budgets))
        ax.set_xlabel("total N_eval budget")
        ax.grid(alpha=0.3)
    flat[0].legend(fontsize=7)
    fig.suptitle("Matched total N_eval (median, IQR band); M1 dotted", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "fig_matched.png", dpi=100)
    plt.close(fig)


# --------------------------------------------------------------------------- tables


def _fmt(st: Mapping[str, Any], spec: str = ".3g") -> str:
    """``median [IQR]`` with the format ``spec`` for both."""
    if st["median"] is None:
        return "–"
    iqr = "–" if st["iqr"] is None else format(st["iqr"], spec)
    return f"{format(st['median'], spec)} [{iqr}]"


def _table4_md(table4: Mapping[str, Mapping[str, Any]], subset_names: Sequence[str]) -> str:
    lines = [
        "| Method | setting | NRMSE_total (this) | NRMSE_total (paper) | ε̄ (this) | ε̄ (paper) | "
        f"ε̄ identifiable ({', '.join(subset_names)}) | N_eval | success (gap ≤ 1e-4) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for m, st in table4.items():
        p = PAPER_TABLE4.get(m)
        paper_n = f"{p[0]:g} [{p[1]:g}]" if p else "–"
        paper_e = f"{p[2]:g} [{p[3]:g}]" if p else "–"
        lines.append(
            f"| {m} | {st['setting']} | {_fmt(st['nrmse_total'], '.4f')} | {paper_n} | {_fmt(st['eps_bar'])} | "
            f"{paper_e} | {_fmt(st['eps_identifiable'], '.4f')} | {_fmt(st['n_eval'], '.0f')} | "
            f"{st['success']['0.0001']:.2f} |"
        )
    lines += [
        "",
        "All grid settings (median [IQR] over runs):",
        "",
        "| Method | setting | NRMSE_total | ε̄ | ε̄ identifiable | N_eval | Φ | success 1e-4 | "
        "box ∋ θ^pseudo | box ∋ noisy optimum |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m, st in table4.items():
        for s, g in st["grid"].items():
            box = g.get("box") or {}
            b1 = f"{box['contains_pseudo_true_all']:.2f}" if box else "–"
            b2 = f"{box['contains_noisy_optimum_all']:.2f}" if "contains_noisy_optimum_all" in box else "–"
            lines.append(
                f"| {m} | {s} | {_fmt(g['nrmse_total'], '.4f')} | {_fmt(g['eps_bar'])} | "
                f"{_fmt(g['eps_identifiable'], '.4f')} | {_fmt(g['n_eval'], '.0f')} | {_fmt(g['objective'], '.3f')} | "
                f"{g['success']['0.0001']:.2f} | {b1} | {b2} |"
            )
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- driver


def reproduce(
    out_dir: str | Path,
    *,
    runs: int = 100,
    methods: Sequence[str] = METHODS,
    grid: bool = True,
    matched_budget: bool = True,
    budgets: Sequence[int] = MATCHED_BUDGETS,
    workers: int = 2,
    scheduler: str | None = None,
    client: Any = None,
    retries: int = 3,
    progress: bool = True,
    seed0: int = 0,
    resume: bool = True,
    m_id: str = "table3",
    settings: Mapping[str, Sequence[Mapping[str, int]]] | None = None,
    headline: Mapping[str, Mapping[str, int]] | None = None,
    pseudo_true_path: str | Path | None = None,
    optimum_path: str | Path | None = None,
    figures: bool = True,
    compress: bool = False,
) -> dict[str, Any]:
    """Run the Monte-Carlo study into ``out_dir`` and write tables and figures.

    ``runs`` seeds ``seed0 … seed0+runs−1`` per (method, setting); ``grid`` runs the paper's
    settings grids (else only ``HEADLINE``), ``matched_budget`` adds the ``budgets`` caps;
    ``workers`` processes (1 = in this process), or a Dask cluster: ``scheduler`` "local" (a
    loopback LocalCluster of ``workers`` processes) or "tcp://host:port", or a ready ``client``
    (tasks of a lost worker are re-run up to ``retries`` times); ``resume`` skips keys already in
    ``runs.jsonl`` (``False`` starts afresh); ``m_id`` "table3" or "computed"; ``settings`` /
    ``headline`` override grids / headline settings per method (small test configurations).
    θ^pseudo and Φ* come from ``pseudo_true_path`` / ``optimum_path`` (default
    ``docs/results/{pseudo_true,noisy_optimum}.json``; computed if absent). ``compress`` gzips
    the records at the end (``runs.jsonl.gz``, :func:`compress_runs`).
    Returns a JSON-able summary (task counts, wall time, Φ*, table4, files).
    """
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    methods = tuple(m.upper() for m in methods)
    for m in methods:
        preset(m)  # validates the name
    pt = load_or_compute(pseudo_true_path or PSEUDO_TRUE_PATH, kind="clean", progress=progress)
    opt = load_or_compute(optimum_path or NOISY_OPTIMUM_PATH, kind="noisy", progress=progress)
    names = tuple(pt["parameters"])
    theta_ref = np.array([pt["parameters"][n] for n in names], float)
    subset = tuple(int(i) for i in pt["practically_identifiable_indices"])
    phi_ref = float(opt["objective"])
    x_opt = np.array(opt["log10_parameters"], float)

    cfg_path, runs_path = out / "config.json", out / "runs.jsonl"
    config = {
        "m_id": m_id,
        "pseudo_true": pt["parameters"],
        "identifiable_subset": [names[i] for i in subset],
        "phi_ref": phi_ref,
    }
    gz_path = runs_path.with_name(runs_path.name + ".gz")
    if resume and cfg_path.exists() and (runs_path.exists() or gz_path.exists()):
        old = json.loads(cfg_path.read_text())
        if old != config:
            raise ValueError(f"{out} holds runs of another protocol ({cfg_path}); use resume=False or a new out_dir")
    if not resume:
        runs_path.unlink(missing_ok=True)
        gz_path.unlink(missing_ok=True)
    _write_json(cfg_path, config)

    tasks = build_tasks(
        methods,
        runs=runs,
        seed0=seed0,
        grid=grid,
        matched_budget=matched_budget,
        budgets=budgets,
        settings=settings,
        headline=headline,
    )
    done = _read_records(runs_path)
    todo = [t for t in tasks if t.key not in done]
    spec = _context_spec(pt, opt, m_id)
    t_tasks = time.perf_counter()
    execution = _run_tasks(
        todo, spec, runs_path, workers=workers, progress=progress, scheduler=scheduler, client=client, retries=retries
    )
    task_seconds = time.perf_counter() - t_tasks

    wanted = {t.key for t in tasks}
    records = [r for k, r in _read_records(runs_path).items() if k in wanted]
    finite = [r["objective"] for r in records if r.get("objective") is not None]
    phi_star = min([phi_ref, *finite])
    groups = _by_setting(records)
    heads = {m: setting_label({**HEADLINE, **(headline or {})}[m]) for m in methods}

    table4: dict[str, Any] = {}
    for m in methods:
        grid_part = {
            s: _group_stats(recs, phi_star, names, x_opt)
            for (mm, s), recs in sorted(groups.items(), key=lambda kv: _setting_order(kv[0][1]))
            if mm == m and not s.startswith("budget=")
        }
        head = grid_part.get(heads[m]) or _group_stats(groups.get((m, heads[m]), []), phi_star, names, x_opt)
        table4[m] = {"setting": heads[m], **head, "grid": grid_part}
    matched = {
        m: {
            s.removeprefix("budget="): _group_stats(recs, phi_star, names, x_opt)
            for (mm, s), recs in sorted(groups.items(), key=lambda kv: _setting_value(kv[0][1], "budget") or 0)
            if mm == m and s.startswith("budget=")
        }
        for m in methods
    }
    matched = {m: v for m, v in matched.items() if v}
    _write_json(out / "table4.json", table4)
    (out / "table4.md").write_text(_table4_md(table4, [names[i] for i in subset]))
    files = ["runs.jsonl.gz" if compress else "runs.jsonl", "config.json", "table4.json", "table4.md"]
    if matched:
        _write_json(out / "matched.json", matched)
        _write_csv(
            out / "matched.csv",
            [
                {
                    "method": m,
                    "budget": int(b),
                    "n_eval_median": st["n_eval"]["median"],
                    "nrmse_total_median": st["nrmse_total"]["median"],
                    "nrmse_total_iqr": st["nrmse_total"]["iqr"],
                    "eps_bar_median": st["eps_bar"]["median"],
                    "eps_identifiable_median": st["eps_identifiable"]["median"],
                    "eps_identifiable_iqr": st["eps_identifiable"]["iqr"],
                    "gap_median": st["gap"]["median"],
                    **{f"success_{k}": v for k, v in st["success"].items()},
                }
                for m, per in matched.items()
                for b, st in per.items()
            ],
        )
        files += ["matched.json", "matched.csv"]
    if figures:
        problem = case_study_problem("noisy")
        _fig1(out, problem, m_id_matrix(m_id), theta_ref, x_opt, seed0)
        grid_stats = {m: v["grid"] for m, v in table4.items()}
        _fig2(out, groups, heads, grid_stats, phi_star)
        _fig3(out, grid_stats, table4)
        _fig4(out, groups, heads, Predictor("noisy"), theta_ref)
        files += [
            "fig1.png",
            "fig1.json",
            "fig2.png",
            "fig2.json",
            "fig2.csv",
            "fig3.png",
            "fig3.json",
            "fig3.csv",
            "fig4.png",
            "fig4.json",
            "fig4.csv",
        ]
        if matched:
            _fig_matched(out, matched)
            files.append("fig_matched.png")
    summary = {
        "out_dir": str(out),
        "tasks_total": len(tasks),
        "tasks_run": len(todo),
        "tasks_skipped": len(tasks) - len(todo),
        "task_seconds": task_seconds,
        "wall_seconds": time.perf_counter() - t_start,
        "workers": workers,
        "execution": execution,
        "runs": runs,
        "seed0": seed0,
        "methods": list(methods),
        "m_id": m_id,
        "m_id_matrix": m_id_matrix(m_id).tolist(),
        "headline": heads,
        "budgets": [int(b) for b in budgets] if matched_budget else [],
        "phi_star": phi_star,
        "phi_ref_noisy_optimum": phi_ref,
        "pseudo_true": pt["parameters"],
        "identifiable_subset": [names[i] for i in subset],
        "parameter_names": list(names),
        "history_grid": list(HISTORY_GRID),
        "success_rtols": list(SUCCESS_RTOLS),
        "evaluated_experiments": list(EVALUATED_EXPERIMENTS),
        "files": files,
    }
    prev = (
        json.loads((out / "summary.json").read_text()).get("invocations", [])
        if (out / "summary.json").exists() and resume
        else []
    )
    summary["invocations"] = [
        *prev,
        {
            "tasks_run": len(todo),
            "task_seconds": task_seconds,
            "wall_seconds": summary["wall_seconds"],
            "workers": workers,
            "execution": execution,
        },
    ]
    _write_json(out / "summary.json", summary)
    if compress:
        compress_runs(out)
    return {**summary, "table4": {m: {k: v for k, v in st.items() if k != "grid"} for m, st in table4.items()}}


def _run_tasks(
    todo: Sequence[Task],
    spec: _ContextSpec,
    runs_path: Path,
    *,
    workers: int,
    progress: bool,
    scheduler: str | None = None,
    client: Any = None,
    retries: int = 3,
) -> dict[str, Any]:
    """Run ``todo``, appending each record to ``runs_path`` as it finishes; returns how it ran
    (backend, workers lost and tasks re-run on Dask)."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    dask = client is not None or scheduler is not None
    execution: dict[str, Any] = {
        "backend": ("dask " + (scheduler or "client")) if dask else ("serial" if workers <= 1 else "processes"),
        "workers": workers,
        "workers_lost": 0,
        "tasks_retried": 0,
        "notes": [],
    }
    if not todo:
        return execution
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns, disable=not progress) as bar, runs_path.open("a") as fh:
        tid = bar.add_task("identification runs", total=len(todo))

        def emit(rec: Mapping[str, Any]) -> None:
            fh.write(json.dumps(rec, allow_nan=False, separators=(",", ":")) + "\n")
            fh.flush()
            bar.advance(tid)

        wspec = replace(spec, threads=1)  # one numba thread per worker process: ``workers`` cores in all
        if dask:
            from igbt_core.engine import ExecutionReport, execute

            report = ExecutionReport(backend="dask")
            with _single_threaded_children():
                items = [(wspec, t) for t in todo]
                for _, rec in execute(
                    _run_on_cluster, items, scheduler=scheduler, workers=workers, retries=retries, report=report,
                    client=client,
                ):
                    emit(rec)
            execution |= {"workers_lost": report.workers_lost, "tasks_retried": report.retried,
                          "notes": list(report.notes)}
            return execution
        if workers <= 1:
            import numba

            prev = numba.get_num_threads()
            # one numba thread: a parallel region over 2 experiments is much slower on a busy machine
            _init_worker(wspec)
            assert _CTX is not None
            try:
                for t in todo:
                    emit(run_task(_CTX, t))
            finally:
                numba.set_num_threads(prev)
            return execution
        ctx = multiprocessing.get_context("spawn")
        with _single_threaded_children(), ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(wspec,)
        ) as pool:
            futures = [pool.submit(_run_in_worker, t) for t in todo]
            try:
                for fut in as_completed(futures):
                    emit(fut.result())
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
    return execution


@contextmanager
def _single_threaded_children() -> Iterator[None]:
    """``OMP_NUM_THREADS=1`` (unless set) for the worker processes started inside: one core each."""
    before = os.environ.get("OMP_NUM_THREADS")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("OMP_NUM_THREADS", None)
