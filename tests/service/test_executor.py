"""The compute executor: a child process that owns its context (no module globals), passes
results and exceptions back, and fails its futures with ``BrokenProcessPool`` when it dies."""

from __future__ import annotations

import os
import threading
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import pytest

from igbt_core.errors import SpecError
from service.executor import ComputeContext, ComputeExecutor


def _context_facts(context: ComputeContext, tag: str) -> tuple[str, int, str | None, int]:
    return tag, os.getpid(), context.database_url, id(context)


def _raise_spec_error() -> None:
    raise SpecError("unknown symbol: 'q'", field="rates.r", token="q")


def _die() -> None:
    os._exit(3)


def _unpicklable() -> Any:
    return threading.Lock()


def _start_a_process() -> int | None:
    import multiprocessing

    proc = multiprocessing.get_context("spawn").Process(target=os.getpid)
    proc.start()
    proc.join(120)
    return proc.exitcode


@pytest.fixture
def executor() -> Any:
    ex = ComputeExecutor("process", database_url="sqlite:///unused.db")
    yield ex
    ex.shutdown()


def test_tasks_get_the_childs_own_context(executor: ComputeExecutor) -> None:
    first = executor.submit_with_context(_context_facts, "a").result(timeout=120)
    second = executor.submit_with_context(_context_facts, "b").result(timeout=60)
    assert first[0] == "a" and second[0] == "b"
    assert first[1] == second[1] != os.getpid()  # one child process ...
    assert first[2] == "sqlite:///unused.db" and first[3] == second[3]  # ... keeping one context
    assert executor.submit(os.getpid).result(timeout=60) == first[1]


def test_a_core_error_comes_back_with_its_field(executor: ComputeExecutor) -> None:
    with pytest.raises(SpecError) as info:
        executor.submit(_raise_spec_error).result(timeout=120)
    assert info.value.field == "rates.r" and info.value.token == "q" and info.value.message == "unknown symbol: 'q'"


def test_an_unpicklable_result_is_an_error_not_a_hang(executor: ComputeExecutor) -> None:
    with pytest.raises(RuntimeError, match="could not be sent back"):
        executor.submit(_unpicklable).result(timeout=120)
    assert executor.submit(int, "7").result(timeout=60) == 7  # the child lives on


def test_the_compute_may_start_processes_of_its_own(executor: ComputeExecutor) -> None:
    """The child is no daemon: a Dask LocalCluster or a process pool can run inside it."""
    assert executor.submit(_start_a_process).result(timeout=240) == 0


def test_a_dead_child_breaks_its_futures_and_is_replaced_after_reset(executor: ComputeExecutor) -> None:
    pid = executor.submit(os.getpid).result(timeout=120)
    with pytest.raises(BrokenProcessPool):
        executor.submit(_die).result(timeout=60)
    with pytest.raises(BrokenProcessPool):
        executor.submit(os.getpid)
    executor.reset()
    assert executor.submit(os.getpid).result(timeout=120) not in (pid, os.getpid())


def test_thread_isolation_hands_over_the_given_sessions() -> None:
    sessions: Any = ("read", "write")
    ex = ComputeExecutor("thread", sessions=sessions, dask_scheduler=None)
    try:
        context = ex.submit_with_context(lambda c: c).result(timeout=10)
        assert context.sessions == sessions and context.distributed is None
    finally:
        ex.shutdown()
