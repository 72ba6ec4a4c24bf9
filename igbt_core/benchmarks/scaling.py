"""Scaling on Dask: Monte-Carlo identifications on 1 vs 2 local workers, and the per-task overhead.

The tasks are M5 identifications (N_sim = 300, N_ref = 10) of the case study with seeds
``0 … runs−1`` — a slice of ``igbt reproduce``. Measured in one run: in-process serial, a Dask
``LocalCluster`` with 1 worker and with 2 workers (single-threaded processes on loopback), and
the round-trip cost of trivial tasks on the 2-worker cluster, from which the wall time on a
larger cluster can be estimated as ``runs × task_seconds / workers + runs × overhead``.
"""

from __future__ import annotations

import time
from functools import cache
from typing import Any

import numpy as np

__all__ = ["bench_scaling", "mc_task"]


@cache
def _problem() -> Any:
    from .. import casestudy as cs
    from ..models.builtin import fedbatch
    from ..noise import NoiseModel
    from ..problem import Problem, measurements_from_tables

    data = cs.load_data("noisy")
    meas = measurements_from_tables({k: v for k, v in data.items() if k in ("AV1", "AV2")})
    return Problem(fedbatch(), cs.experiments(), meas, NoiseModel.case_study())


def mc_task(task: tuple[str, int, int]) -> dict[str, Any]:
    """One Monte-Carlo run: (method, N_sim, seed) → objective, N_eval, θ (reproducible by seed)."""
    import numba

    from .. import casestudy as cs
    from ..methods import identify, preset

    numba.set_num_threads(1)  # one core per task: the parallelism is across tasks
    method, n_sim, seed = task
    t0 = time.perf_counter()
    res = identify(
        _problem(),
        preset(method, n_sim=n_sim),
        np.random.default_rng(seed),
        m_id=cs.case_study().m_id_table3,
        seed=seed,
    )
    return {
        "seed": seed,
        "objective": res.objective,
        "n_eval": res.n_eval,
        "theta": res.theta.tolist(),
        "seconds": time.perf_counter() - t0,
    }


def _noop(x: int) -> int:
    return x


def bench_scaling(runs: int = 20, method: str = "M5", n_sim: int = 300, overhead_tasks: int = 200) -> dict[str, Any]:
    from ..engine import ExecutionReport, dask_client, execute

    tasks = [(method, n_sim, s) for s in range(runs)]
    mc_task(tasks[0])  # compile / load kernels in this process
    out: dict[str, Any] = {"runs": runs, "method": method, "n_sim": n_sim}

    t0 = time.perf_counter()
    serial = dict(execute(mc_task, tasks))
    out["serial_seconds"] = time.perf_counter() - t0
    results = {}
    for workers in (1, 2):
        client = dask_client("local", workers=workers)
        try:
            client.run(mc_task, tasks[0])  # warm every worker (kernels from the disk cache)
            rep = ExecutionReport(backend="dask")
            t0 = time.perf_counter()
            res = dict(execute(mc_task, tasks, client=client, report=rep))
            results[workers] = time.perf_counter() - t0
            if workers == 2:
                t1 = time.perf_counter()
                dict(execute(_noop, list(range(overhead_tasks)), client=client))
                out["per_task_overhead_ms"] = (time.perf_counter() - t1) / overhead_tasks * 1e3
            same = all(
                res[i]["objective"] == serial[i]["objective"] and res[i]["theta"] == serial[i]["theta"]
                for i in range(runs)
            )
            out[f"identical_to_serial_{workers}w"] = same
        finally:
            cluster = client.cluster
            client.close()
            cluster.close()
    out["dask_1_worker_seconds"] = results[1]
    out["dask_2_workers_seconds"] = results[2]
    out["speedup_2_vs_1"] = results[1] / results[2]
    out["mean_task_seconds"] = float(np.mean([r["seconds"] for r in serial.values()]))
    return out
