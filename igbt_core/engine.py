"""Execution backends: run independent tasks locally or on a Dask cluster, with the same results.

``execute(fn, tasks, scheduler=...)`` maps a pure, picklable function over picklable tasks:

* ``scheduler=None``: in this process (serial);
* ``"processes"``: a local process pool (``workers`` processes);
* ``"local"``: a Dask ``LocalCluster`` of ``workers`` single-threaded worker processes on loopback;
* ``"tcp://host:port"``: an existing Dask scheduler.

Results are yielded as ``(index, result)`` in completion order. Every stochastic task carries its
own seed, so results do not depend on the backend or on which worker ran a task. On Dask, a task
whose worker dies is re-run elsewhere (``retries``); the count of such events is reported in
``ExecutionReport``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["execute", "ExecutionReport", "dask_client", "screen_distributed"]


@dataclass
class ExecutionReport:
    backend: str
    tasks: int = 0
    seconds: float = 0.0
    retried: int = 0  # tasks that had to be re-run (worker lost)
    workers_lost: int = 0
    notes: list[str] = field(default_factory=list)


def dask_client(scheduler: str, workers: int = 2) -> Any:
    """A ``distributed.Client`` for ``"local"`` (a loopback LocalCluster) or a ``tcp://`` address."""
    from distributed import Client, LocalCluster

    if scheduler == "local":
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=40,
        )
        return Client(cluster)
    if scheduler.startswith("tcp://"):
        return Client(scheduler)
    raise ValueError(f"scheduler must be 'local' or 'tcp://host:port', not {scheduler!r}")


def execute(
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    *,
    scheduler: str | None = None,
    workers: int = 2,
    retries: int = 3,
    report: ExecutionReport | None = None,
    client: Any = None,
) -> Iterator[tuple[int, Any]]:
    """Yield ``(i, fn(tasks[i]))`` for every task, in completion order."""
    rep = report if report is not None else ExecutionReport(backend=str(scheduler))
    rep.backend = str(scheduler if client is None else "dask")
    rep.tasks = len(tasks)
    t0 = time.perf_counter()
    try:
        if client is None and scheduler is None:
            for i, task in enumerate(tasks):
                yield i, fn(task)
            return
        if client is None and scheduler == "processes":
            with ProcessPoolExecutor(max_workers=workers) as pool:
                futures = {pool.submit(fn, task): i for i, task in enumerate(tasks)}
                for fut in as_completed(futures):
                    yield futures[fut], fut.result()
            return
        yield from _execute_dask(fn, tasks, scheduler, workers, retries, rep, client)
    finally:
        rep.seconds = time.perf_counter() - t0


def _execute_dask(
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    scheduler: str | None,
    workers: int,
    retries: int,
    rep: ExecutionReport,
    client: Any,
) -> Iterator[tuple[int, Any]]:
    from distributed import as_completed as dask_completed

    own = client is None
    client = client or dask_client(str(scheduler), workers)
    try:
        before = _worker_addresses(client)
        futures = client.map(
            fn, list(tasks), key=[f"igbt-task-{i}-{id(tasks)}" for i in range(len(tasks))], retries=retries, pure=False
        )
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in dask_completed(futures):
            yield index[fut.key], fut.result()
        rep.workers_lost = len(before - _worker_addresses(client))
        rep.retried = _retried(client, futures)
        if rep.workers_lost:
            rep.notes.append(f"{rep.workers_lost} worker(s) lost during the run; their tasks were re-run")
    finally:
        if own:
            cluster = getattr(client, "cluster", None)
            client.close()
            if cluster is not None:
                cluster.close()


def _worker_addresses(client: Any) -> set[str]:
    try:
        return set(client.scheduler_info()["workers"])
    except Exception:  # noqa: BLE001 - informational only
        return set()


def _retried(client: Any, futures: Sequence[Any]) -> int:
    keys = [f.key for f in futures]

    def count(dask_scheduler: Any, keys: list[str] = keys) -> int:
        n = 0
        for k in keys:
            ts = dask_scheduler.tasks.get(k)
            suspicious: Any = getattr(ts, "suspicious", None)
            if suspicious:  # times the task was on a worker that died
                n += 1
        return n

    try:
        return int(client.run_on_scheduler(count))
    except Exception:  # noqa: BLE001 - informational only
        return 0


# ----------------------------------------------------------------------------- chunked screening
def _simulate_chunk(args: tuple[dict[str, Any], list[dict[str, Any]], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Worker side: simulate one chunk of samples on the experiments (outputs, statuses)."""
    from igbt_core.models.spec import ModelSpec
    from igbt_core.simulate.batch import simulate
    from igbt_core.study.dataset import experiment_from_body

    spec_json, bodies, samples = args
    spec = ModelSpec.from_json(spec_json)
    exps = [experiment_from_body(b) for b in bodies]
    res = simulate(spec, samples, exps)
    return res.y, res.status


def screen_distributed(
    spec: Any,
    experiments: Sequence[Any],
    samples: np.ndarray,
    *,
    chunks: int,
    scheduler: str | None = None,
    workers: int = 2,
    client: Any = None,
    report: ExecutionReport | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Simulate ``samples`` in ``chunks`` pieces across workers; (y, status) identical to one batch."""
    bodies = [e.to_json() for e in experiments]
    parts = np.array_split(np.asarray(samples, dtype=float), chunks)
    tasks = [(spec.to_json(), bodies, p) for p in parts if len(p)]
    results: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for i, r in execute(_simulate_chunk, tasks, scheduler=scheduler, workers=workers, client=client, report=report):
        results[i] = r
    maxout = max(r[0].shape[2] for r in results.values())
    ys = []
    for i in range(len(tasks)):
        y = results[i][0]
        if y.shape[2] < maxout:
            pad = np.full((*y.shape[:2], maxout - y.shape[2], y.shape[3]), np.nan)
            y = np.concatenate([y, pad], axis=2)
        ys.append(y)
    return np.concatenate(ys), np.concatenate([results[i][1] for i in range(len(tasks))])
