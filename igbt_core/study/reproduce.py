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

Execution (:func:`igbt_core.engine.execute`): in this process (``workers=1``), ``workers`` local
processes (a spawn pool, one numba thread each), or a Dask cluster (``scheduler="local"`` for a
loopback ``LocalCluster`` of ``workers`` processes, ``"tcp://…"`` for an existing scheduler).
Every task carries its seed and its worker context, so the records do not depend on the backend;
a task whose Dask worker dies is re-run and the loss is reported in ``summary.json``
(``execution``).

Results are appended as one JSON line per finished task to ``out_dir/runs.jsonl``; a restart
skips the finished keys. Summaries: ``table4.json``/``table4.md``, ``matched.json``/``.csv``,
``fig1``–``fig4`` and ``fig_matched`` (PNG + JSON/CSV data), ``summary.json``.

The stages of :func:`reproduce`: references → output directory (resume) → plan tasks → run the
pending ones → aggregate (Table IV, matched budgets) → tables → figures → summary. The tasks and
records live in :mod:`~igbt_core.study.reproduce_tasks`, the statistics and tables in
:mod:`~igbt_core.study.reproduce_tables`, the figures in :mod:`~igbt_core.study.reproduce_figures`.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from igbt_core.engine import ExecutionReport, execute
from igbt_core.estimation.methods import preset
from igbt_core.simulate.threads import numba_threads
from igbt_core.study import reproduce_figures as figures
from igbt_core.study import reproduce_tables as tables
from igbt_core.study.pseudo_true import (
    EVALUATED_EXPERIMENTS,
    NOISY_OPTIMUM_PATH,
    PSEUDO_TRUE_PATH,
    Predictor,
    case_study_problem,
    load_or_compute,
)
from igbt_core.study.reproduce_figures import PRIMARY_RTOL
from igbt_core.study.reproduce_tables import PAPER_TABLE4, SUCCESS_RTOLS
from igbt_core.study.reproduce_tasks import (
    HEADLINE,
    HISTORY_GRID,
    MATCHED_BUDGETS,
    METHODS,
    TIMING_FIELDS,
    ContextSpec,
    Task,
    TaskItem,
    build_tasks,
    compress_runs,
    context_spec,
    longest_first,
    m_id_matrix,
    matched_config,
    read_records,
    run_task_item,
    setting_label,
    warm_workers,
)

__all__ = [
    "METHODS",
    "HEADLINE",
    "MATCHED_BUDGETS",
    "SUCCESS_RTOLS",
    "PRIMARY_RTOL",
    "HISTORY_GRID",
    "TIMING_FIELDS",
    "PAPER_TABLE4",
    "Task",
    "ReproduceOptions",
    "StudyReferences",
    "setting_label",
    "matched_config",
    "build_tasks",
    "m_id_matrix",
    "plan_tasks",
    "run_pending",
    "reproduce",
    "read_records",
    "compress_runs",
    "warm_workers",
]


@dataclass(frozen=True)
class ReproduceOptions:
    """How to run the study (see :func:`reproduce` for each field)."""

    runs: int = 100
    methods: tuple[str, ...] = METHODS
    grid: bool = True
    matched_budget: bool = True
    budgets: tuple[int, ...] = MATCHED_BUDGETS
    workers: int = 2
    scheduler: str | None = None
    retries: int = 3
    progress: bool = True
    seed0: int = 0
    resume: bool = True
    m_id: str = "table3"
    settings: Mapping[str, Sequence[Mapping[str, int]]] | None = None
    headline: Mapping[str, Mapping[str, int]] | None = None
    pseudo_true_path: str | Path | None = None
    optimum_path: str | Path | None = None
    figures: bool = True
    compress: bool = False
    solver: Mapping[str, Any] | None = None
    order: str = "longest_first"

    def __post_init__(self) -> None:
        object.__setattr__(self, "methods", tuple(m.upper() for m in self.methods))
        object.__setattr__(self, "budgets", tuple(int(b) for b in self.budgets))
        for m in self.methods:
            preset(m, **dict(self.solver or {}))  # validates the name and the solver overrides
        if self.order not in ("longest_first", "submitted"):
            raise ValueError("order must be 'longest_first' or 'submitted'")

    @property
    def heads(self) -> dict[str, str]:
        """Headline setting label per method."""
        chosen = {**HEADLINE, **(self.headline or {})}
        return {m: setting_label(chosen[m]) for m in self.methods}


@dataclass(frozen=True, eq=False)
class StudyReferences:
    """θ^pseudo (``pt``, eq 19) and the noisy-data optimum (``opt``) the records are measured against."""

    pt: Mapping[str, Any]
    opt: Mapping[str, Any]
    names: tuple[str, ...] = field(init=False)
    theta_ref: np.ndarray = field(init=False)
    subset: tuple[int, ...] = field(init=False)
    phi_ref: float = field(init=False)
    x_opt: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        names = tuple(self.pt["parameters"])
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "theta_ref", np.array([self.pt["parameters"][n] for n in names], float))
        object.__setattr__(self, "subset", tuple(int(i) for i in self.pt["practically_identifiable_indices"]))
        object.__setattr__(self, "phi_ref", float(self.opt["objective"]))
        object.__setattr__(self, "x_opt", np.array(self.opt["log10_parameters"], float))

    @property
    def subset_names(self) -> list[str]:
        return [self.names[i] for i in self.subset]


# --------------------------------------------------------------------------- stages


def _references(opts: ReproduceOptions) -> StudyReferences:
    pt = load_or_compute(opts.pseudo_true_path or PSEUDO_TRUE_PATH, kind="clean", progress=opts.progress)
    opt = load_or_compute(opts.optimum_path or NOISY_OPTIMUM_PATH, kind="noisy", progress=opts.progress)
    return StudyReferences(pt, opt)


def _prepare_out_dir(out: Path, refs: StudyReferences, opts: ReproduceOptions) -> Path:
    """Create ``out``, refuse records of another protocol when resuming (else drop the old ones),
    write ``config.json``; returns the path of ``runs.jsonl``."""
    out.mkdir(parents=True, exist_ok=True)
    cfg_path, runs_path = out / "config.json", out / "runs.jsonl"
    config = {
        "m_id": opts.m_id,
        "pseudo_true": refs.pt["parameters"],
        "identifiable_subset": refs.subset_names,
        "phi_ref": refs.phi_ref,
    }
    gz_path = runs_path.with_name(runs_path.name + ".gz")
    if opts.resume and cfg_path.exists() and (runs_path.exists() or gz_path.exists()):
        old = json.loads(cfg_path.read_text())
        if old != config:
            raise ValueError(f"{out} holds runs of another protocol ({cfg_path}); use resume=False or a new out_dir")
    if not opts.resume:
        runs_path.unlink(missing_ok=True)
        gz_path.unlink(missing_ok=True)
    tables.write_json(cfg_path, config)
    return runs_path


def plan_tasks(opts: ReproduceOptions) -> list[Task]:
    """Every task of the study (grid or headline settings, then the matched budgets)."""
    return build_tasks(
        opts.methods,
        runs=opts.runs,
        seed0=opts.seed0,
        grid=opts.grid,
        matched_budget=opts.matched_budget,
        budgets=opts.budgets,
        settings=opts.settings,
        headline=opts.headline,
        solver=opts.solver,
    )


def _progress_bar(enabled: bool) -> Any:
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TimeRemainingColumn())
    return Progress(*columns, disable=not enabled)


def run_pending(
    todo: Sequence[Task], spec: ContextSpec, runs_path: Path, opts: ReproduceOptions, client: Any = None
) -> dict[str, Any]:
    """Run ``todo`` through :func:`igbt_core.engine.execute`, appending each record to ``runs_path``
    as it finishes; returns how it ran (backend, workers lost and tasks re-run on Dask)."""
    dask = client is not None or opts.scheduler is not None
    serial = not dask and opts.workers <= 1
    execution: dict[str, Any] = {
        "backend": ("dask " + (opts.scheduler or "client")) if dask else ("serial" if serial else "processes"),
        "workers": opts.workers,
        "workers_lost": 0,
        "tasks_retried": 0,
        "notes": [],
    }
    if not todo:
        return execution
    # one numba thread per task: ``workers`` cores in all (in process: a parallel region over the
    # experiments is much slower on a busy machine); the longest tasks first (``opts.order``)
    ordered = longest_first(todo) if opts.order == "longest_first" else list(todo)
    items = [TaskItem(spec, t, threads=1) for t in ordered]
    report = ExecutionReport(backend="dask")
    pool: dict[str, Any] = {}
    if not dask and not serial:
        pool = {"scheduler": "processes", "mp_context": multiprocessing.get_context("spawn")}
    elif dask:
        pool = {"scheduler": opts.scheduler, "client": client, "retries": opts.retries, "report": report}
    with ExitStack() as stack:
        bar = stack.enter_context(_progress_bar(opts.progress))
        fh = stack.enter_context(runs_path.open("a"))
        stack.enter_context(numba_threads(1) if serial else _single_threaded_children())
        tid = bar.add_task("identification runs", total=len(items))
        for _, rec in execute(run_task_item, items, workers=opts.workers, **pool):
            fh.write(json.dumps(rec, allow_nan=False, separators=(",", ":")) + "\n")
            fh.flush()
            bar.advance(tid)
    if dask:
        execution |= {"workers_lost": report.workers_lost, "tasks_retried": report.retried, "notes": list(report.notes)}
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


def _write_tables(out: Path, table4: Mapping[str, Any], matched: Mapping[str, Any], refs: StudyReferences) -> list[str]:
    tables.write_json(out / "table4.json", table4)
    (out / "table4.md").write_text(tables.table4_markdown(table4, refs.subset_names))
    files = ["table4.json", "table4.md"]
    if matched:
        tables.write_json(out / "matched.json", matched)
        tables.write_csv(out / "matched.csv", tables.matched_rows(matched))
        files += ["matched.json", "matched.csv"]
    return files


_FIGURE_FILES = [
    "fig1.png", "fig1.json", "fig2.png", "fig2.json", "fig2.csv", "fig3.png", "fig3.json", "fig3.csv",
    "fig4.png", "fig4.json", "fig4.csv",
]


def _write_figures(
    out: Path,
    groups: tables.Groups,
    table4: Mapping[str, Any],
    matched: Mapping[str, Any],
    refs: StudyReferences,
    phi_star: float,
    opts: ReproduceOptions,
) -> list[str]:
    heads = opts.heads
    figures.fig1(out, case_study_problem("noisy"), m_id_matrix(opts.m_id), refs.theta_ref, refs.x_opt, opts.seed0)
    grid_stats = {m: v["grid"] for m, v in table4.items()}
    figures.fig2(out, groups, heads, grid_stats, phi_star)
    figures.fig3(out, grid_stats, table4)
    figures.fig4(out, groups, heads, Predictor("noisy"), refs.theta_ref)
    files = list(_FIGURE_FILES)
    if matched:
        figures.fig_matched(out, matched)
        files.append("fig_matched.png")
    return files


def _summary(
    out: Path,
    opts: ReproduceOptions,
    refs: StudyReferences,
    counts: tuple[int, int],
    seconds: tuple[float, float],
    execution: Mapping[str, Any],
    phi_star: float,
    files: Sequence[str],
) -> dict[str, Any]:
    """``summary.json`` (this invocation appended to the earlier ones when resuming)."""
    n_total, n_run = counts
    task_seconds, wall_seconds = seconds
    summary: dict[str, Any] = {
        "out_dir": str(out),
        "tasks_total": n_total,
        "tasks_run": n_run,
        "tasks_skipped": n_total - n_run,
        "task_seconds": task_seconds,
        "wall_seconds": wall_seconds,
        "workers": opts.workers,
        "execution": execution,
        "runs": opts.runs,
        "seed0": opts.seed0,
        "methods": list(opts.methods),
        "m_id": opts.m_id,
        "m_id_matrix": m_id_matrix(opts.m_id).tolist(),
        "headline": opts.heads,
        "budgets": list(opts.budgets) if opts.matched_budget else [],
        "phi_star": phi_star,
        "phi_ref_noisy_optimum": refs.phi_ref,
        "pseudo_true": refs.pt["parameters"],
        "identifiable_subset": refs.subset_names,
        "parameter_names": list(refs.names),
        "history_grid": list(HISTORY_GRID),
        "success_rtols": list(SUCCESS_RTOLS),
        "evaluated_experiments": list(EVALUATED_EXPERIMENTS),
        "files": list(files),
    }
    path = out / "summary.json"
    prev = json.loads(path.read_text()).get("invocations", []) if path.exists() and opts.resume else []
    summary["invocations"] = [
        *prev,
        {
            "tasks_run": n_run,
            "task_seconds": task_seconds,
            "wall_seconds": wall_seconds,
            "workers": opts.workers,
            "execution": execution,
        },
    ]
    tables.write_json(path, summary)
    return summary


# --------------------------------------------------------------------------- driver


def reproduce(
    out_dir: str | Path, options: ReproduceOptions | None = None, *, client: Any = None, **overrides: Any
) -> dict[str, Any]:
    """Run the Monte-Carlo study into ``out_dir`` and write tables and figures.

    ``options`` (or keyword ``overrides`` of its fields): ``runs`` seeds ``seed0 … seed0+runs−1``
    per (method, setting); ``grid`` runs the paper's settings grids (else only ``HEADLINE``),
    ``matched_budget`` adds the ``budgets`` caps; ``workers`` processes (1 = in this process), or a
    Dask cluster: ``scheduler`` "local" (a loopback LocalCluster of ``workers`` processes) or
    "tcp://host:port", or a ready ``client`` (tasks of a lost worker are re-run up to ``retries``
    times); ``resume`` skips keys already in ``runs.jsonl`` (``False`` starts afresh); ``m_id``
    "table3" or "computed"; ``settings`` / ``headline`` override grids / headline settings per
    method (small test configurations). θ^pseudo and Φ* come from ``pseudo_true_path`` /
    ``optimum_path`` (default ``docs/results/{pseudo_true,noisy_optimum}.json``; computed if
    absent). ``compress`` gzips the records at the end (``runs.jsonl.gz``, :func:`compress_runs`).
    ``solver`` overrides local-solver fields of every task (``{"x_scale": "jac"}``: the solver before
    issue 15); ``order`` "longest_first" (default: the tasks of largest expected cost start first)
    or "submitted" (the order of :func:`plan_tasks`). Neither changes which tasks run or their keys.
    Returns a JSON-able summary (task counts, wall time, Φ*, table4, files).
    """
    t_start = time.perf_counter()
    opts = replace(options or ReproduceOptions(), **overrides)
    out = Path(out_dir)
    refs = _references(opts)
    runs_path = _prepare_out_dir(out, refs, opts)

    tasks = plan_tasks(opts)
    done = read_records(runs_path)
    todo = [t for t in tasks if t.key not in done]
    t_tasks = time.perf_counter()
    spec = context_spec(refs.pt, refs.opt, opts.m_id)
    execution = run_pending(todo, spec, runs_path, opts, client)
    task_seconds = time.perf_counter() - t_tasks

    wanted = {t.key for t in tasks}
    records = [r for k, r in read_records(runs_path).items() if k in wanted]
    finite = [r["objective"] for r in records if r.get("objective") is not None]
    phi_star = min([refs.phi_ref, *finite])
    groups = tables.by_setting(records)
    table4 = tables.table4(groups, opts.methods, opts.heads, phi_star, refs.names, refs.x_opt)
    matched = tables.matched(groups, opts.methods, phi_star, refs.names, refs.x_opt)

    files = ["runs.jsonl.gz" if opts.compress else "runs.jsonl", "config.json"]
    files += _write_tables(out, table4, matched, refs)
    if opts.figures:
        files += _write_figures(out, groups, table4, matched, refs, phi_star, opts)
    seconds = (task_seconds, time.perf_counter() - t_start)
    summary = _summary(out, opts, refs, (len(tasks), len(todo)), seconds, execution, phi_star, files)
    if opts.compress:
        compress_runs(out)
    return {**summary, "table4": {m: {k: v for k, v in st.items() if k != "grid"} for m, st in table4.items()}}
