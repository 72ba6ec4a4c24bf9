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

This module imports nothing from the rest of ``igbt_core`` (it sits below every layer); chunked
screening on a cluster is ``igbt_core.estimation.screening.screen_distributed``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any

__all__ = ["execute", "ExecutionReport", "dask_client"]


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
    mp_context: Any = None,
) -> Iterator[tuple[int, Any]]:
    """Yield ``(i, fn(tasks[i]))`` for every task, in completion order.

    ``mp_context``: the ``multiprocessing`` context of the ``"processes"`` pool (e.g. spawn, for
    callers whose process already runs threads); tasks not yet started are cancelled when the
    caller stops iterating or a task fails."""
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
            with ProcessPoolExecutor(max_workers=workers, mp_context=mp_context) as pool:
                futures = {pool.submit(fn, task): i for i, task in enumerate(tasks)}
                try:
                    for fut in as_completed(futures):
                        yield futures[fut], fut.result()
                except BaseException:
                    for fut in futures:
                        fut.cancel()
                    raise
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
