"""Scaling of the Monte-Carlo study: ``reproduce`` in process, on a local process pool, and on Dask.

The study is a slice of ``igbt reproduce``: ``runs`` M5 identifications (N_sim = ``n_sim``,
N_ref = 10, seeds ``0 … runs−1``) of the case study, run through :func:`igbt_core.study.reproduce.reproduce`
itself on each backend, ``repeats`` times, in one process so every figure has its baseline from
the same run:

* in process, serial (``workers=1``) — the baseline;
* the local spawn pool with 2 processes (``workers=2``);
* a Dask ``LocalCluster`` (single-threaded worker processes on 127.0.0.1) with 1 and with 2
  workers, each warmed first (context and kernels loaded on every worker).

Reported: the task-phase wall time per backend (median over repeats), the 2-vs-1-worker ratio on
Dask and the ratios against serial, whether the records equal the serial ones (seeds → same
numbers), and the Dask round-trip cost of trivial tasks, from which the wall time on a larger
cluster can be estimated as ``runs × task_seconds / workers + runs × overhead``.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path
from statistics import median
from typing import Any

__all__ = ["bench_scaling"]


def _noop(x: int) -> int:
    return x


def _records(out: Path) -> dict[tuple[str, str, int], Any]:
    """The run records without their timing fields (what must not depend on the backend)."""
    from igbt_core.study.reproduce import TIMING_FIELDS, read_records

    recs = read_records(out / "runs.jsonl")
    return {k: {f: v for f, v in r.items() if f not in TIMING_FIELDS} for k, r in recs.items()}


def bench_scaling(
    runs: int = 10, method: str = "M5", n_sim: int = 300, repeats: int = 3, overhead_tasks: int = 200
) -> dict[str, Any]:
    from igbt_core.engine import dask_client, execute
    from igbt_core.study.reproduce import reproduce, warm_workers

    setting = {method: {"n_sim": n_sim}}
    common: dict[str, Any] = {
        "runs": runs, "methods": (method,), "grid": False, "matched_budget": False, "headline": setting,
        "figures": False, "progress": False, "resume": False,
    }
    times: dict[str, list[float]] = {"serial": [], "pool_2": [], "dask_1": [], "dask_2": []}
    identical: dict[str, bool] = {k: True for k in times}
    overhead: list[float] = []
    mean_task: list[float] = []
    with tempfile.TemporaryDirectory(prefix="igbt-scaling-") as tmp:
        root = Path(tmp)
        reproduce(root / "warm", **{**common, "runs": 1}, workers=1)  # kernels compiled / loaded in this process
        clients = {w: dask_client("local", workers=w) for w in (1, 2)}
        try:
            for c in clients.values():
                warm_workers(c)
            for rep in range(repeats):
                base = root / f"serial{rep}"
                times["serial"].append(reproduce(base, **common, workers=1)["task_seconds"])
                ref = _records(base)
                lines = (base / "runs.jsonl").read_text().splitlines()
                mean_task.append(sum(json.loads(ln)["seconds"] for ln in lines) / len(lines))
                runs_by: dict[str, tuple[Path, dict[str, Any]]] = {
                    "pool_2": (root / f"pool{rep}", {"workers": 2}),
                    "dask_1": (root / f"d1{rep}", {"client": clients[1], "workers": 1}),
                    "dask_2": (root / f"d2{rep}", {"client": clients[2], "workers": 2}),
                }
                for name, (out, kw) in runs_by.items():
                    times[name].append(reproduce(out, **common, **kw)["task_seconds"])
                    identical[name] &= _records(out) == ref
                t1 = time.perf_counter()
                dict(execute(_noop, list(range(overhead_tasks)), client=clients[2]))
                overhead.append((time.perf_counter() - t1) / overhead_tasks * 1e3)
        finally:
            for c in clients.values():
                cluster = c.cluster
                c.close()
                cluster.close()
    med = {k: median(v) for k, v in times.items()}
    return {
        "runs": runs,
        "method": method,
        "n_sim": n_sim,
        "repeats": repeats,
        "seconds": times,
        "median_seconds": med,
        "speedup_dask_2_vs_1": med["dask_1"] / med["dask_2"],
        "speedup_vs_serial": {k: med["serial"] / v for k, v in med.items()},
        "identical_to_serial": identical,
        "per_task_overhead_ms": median(overhead),
        "mean_task_seconds": median(mean_task),
    }
