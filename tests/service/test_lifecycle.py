"""The worker's job lifecycle: a job whose answer reaches the worker after it stored its result is
not "lost" (no compute restart), and a failed job tells clients a type and a short message while
the log keeps the details (paths, generated source, the child's traceback)."""

from __future__ import annotations

import importlib.util
import io
import json
import logging
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn
from service_helpers import EXPERIMENT, Env, make_settings

from service import Worker, create_app, create_key, create_study, jobs
from service.compute import ReidentifyInput, public_error
from service.db import write_session
from service.executor import ComputeExecutor
from service.logs import JsonFormatter
from service.metrics import Metrics

SOURCE_LINE = "return x + 'generated source line'"


def _compute_ok(job: ReidentifyInput) -> tuple[dict[str, Any], bytes]:
    return {"status": "ok", "parameters": {}, "objective": float(len(job.measurements)), "seed": 0}, b"s"


class _LateAnswers(ComputeExecutor):
    """The real executor (a thread) whose answers reach the worker ``delay`` s after the job has
    committed its result, as a child's answer does on a loaded machine (pipe, unpickling, GIL)."""

    def __init__(self, delay: float, sessions: Any) -> None:
        super().__init__("thread", sessions=sessions)
        self.delay = delay
        self.resets = 0

    def submit_with_context(self, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        inner = super().submit_with_context(fn, *args)
        late: Future[Any] = Future()

        def deliver(done: Future[Any]) -> None:
            time.sleep(self.delay)
            exc = done.exception()
            if exc is None:
                late.set_result(done.result())
            else:
                late.set_exception(exc)

        inner.add_done_callback(lambda f: threading.Thread(target=deliver, args=(f,), daemon=True).start())
        return late

    def reset(self, graceful: bool = False) -> None:
        self.resets += 1
        super().reset(graceful)


def _records(logger: str) -> tuple[io.StringIO, logging.Handler]:
    out = io.StringIO()
    handler = logging.StreamHandler(out)
    handler.setFormatter(JsonFormatter())
    logging.getLogger(logger).addHandler(handler)
    return out, handler


def test_a_job_answered_after_its_heartbeat_is_not_lost(env: Env) -> None:
    """The race of issue 14 item 9: the compute stores the estimate and completes the job, the
    worker heartbeats before the answer arrives and found no running claim: "claim lost", the
    compute process was restarted. A claim our own job completed is not lost."""
    env.post("/experiments", EXPERIMENT)
    r = env.post("/experiments/AV1/measurements", {"measurements": [{"t": 1.0, "output": "c_S", "value": 21.0}]})
    rev = int(r.json()["revision"])
    settings = env.settings  # heartbeat every 0.2 s: several beats fall in the 1.5 s the answer takes
    executor = _LateAnswers(1.5, (env.app.state.read_sessions, env.app.state.write_sessions))
    metrics = Metrics()
    log, handler = _records("igbt.worker")
    try:
        worker = Worker(settings, engine=env.app.state.engine, compute=_compute_ok, metrics=metrics,
                        executor=executor, worker_id="w")
        assert worker.run_once() is True
    finally:
        logging.getLogger("igbt.worker").removeHandler(handler)
        executor.shutdown()
    assert "job claim lost" not in log.getvalue()
    assert executor.resets == 1  # only the shutdown above: the compute was never restarted
    outcomes = {s.labels["outcome"] for m in metrics.registry.collect() if m.name == "igbt_job_seconds"
                for s in m.samples if s.name.endswith("_count")}
    assert outcomes == {"ok"}
    body = env.client.get("/estimate", headers=env.h("read")).json()
    assert body["status"] == "ok" and body["revision"] == rev and body["job"]["status"] == "done"


def test_heartbeat_of_a_claim_completed_by_its_own_job_holds(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    env.post("/experiments/AV1/measurements", {"measurements": [{"t": 1.0, "output": "c_S", "value": 21.0}]})
    writer = env.app.state.write_sessions
    with write_session(writer) as s:
        job = jobs.claim(s, "w")
    assert job is not None
    with write_session(writer) as s:
        assert jobs.complete(s, job, job.requested_revision)
    with write_session(writer) as s:
        assert jobs.heartbeat(s, job)  # done under our token: not lost
        forged = jobs.ClaimedJob(job.pk, job.study_id, "not-our-token", job.attempts, job.requested_revision)
        assert not jobs.heartbeat(s, forged)  # someone else's claim is still lost


# ------------------------------------------------------------------------- errors, for clients
def _kernel_fails(job: ReidentifyInput) -> Any:
    """A generated kernel file that numba cannot compile (a real ``TypingError``, whose message
    names the file's path and quotes its source), loaded and run as the compute loads its kernels."""
    from numba import njit

    path = Path(tempfile.mkdtemp(prefix="igbt-kernels-")) / "igbt_kernels_broken_states.py"
    path.write_text(f"def rhs(x):\n    {SOURCE_LINE}\n")
    spec = importlib.util.spec_from_file_location("igbt_kernels_broken_states", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return njit(module.rhs)(1.0)


@pytest.fixture
def served(database_url: str) -> Iterator[tuple[str, dict[str, str], Any]]:
    """The app under uvicorn on loopback (real HTTP) on ``database_url``, study keys, its settings."""
    settings = make_settings(database_url, compute_isolation="process")
    study = create_study(settings, "A", None)
    keys = {role: create_key(settings, study, role) for role in ("read", "write")}
    app = create_app(settings)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_config=None, lifespan="on"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.started
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield f"http://127.0.0.1:{port}", keys, app
    finally:
        server.should_exit = True
        thread.join(10)
        app.state.engine.dispose()


def test_a_failed_job_tells_clients_a_type_and_a_short_message_and_the_log_the_rest(
        served: tuple[str, dict[str, str], Any]) -> None:
    url, keys, app = served
    write = {"Authorization": f"Bearer {keys['write']}"}
    read = {"Authorization": f"Bearer {keys['read']}"}
    with httpx.Client(base_url=url, timeout=60) as c:
        assert c.post("/experiments", json=EXPERIMENT, headers=write).status_code == 201
        r = c.post("/experiments/AV1/measurements", headers=write,
                   json={"measurements": [{"t": 1.0, "output": "c_S", "value": 21.0}]})
        assert r.status_code == 202
        log, handler = _records("igbt.worker")
        worker = Worker(app.state.settings, engine=app.state.engine, compute=_kernel_fails, worker_id="w")
        try:
            for _ in range(app.state.settings.job_max_attempts):  # every attempt fails the same way
                assert worker.run_once() is True
        finally:
            logging.getLogger("igbt.worker").removeHandler(handler)
            worker.executor.shutdown()
        body = c.get("/estimate", headers=read).json()
    assert body["status"] == "failed" and body["job"]["status"] == "failed"
    for text in (body["error"], body["job"]["error"]):
        assert text.startswith("TypingError: ") and len(text) <= 220, text
        assert "/" not in text and "\\" not in text and 'File "' not in text and "Traceback" not in text, text
        assert "generated source line" not in text and "igbt_kernels" not in text, text
    failed = [json.loads(line) for line in log.getvalue().splitlines() if '"job failed"' in line]
    assert len(failed) == 3 and all(rec["error"] == body["error"] for rec in failed)
    detail = failed[-1]["exc"]  # the whole exception, and the child's traceback as its cause
    assert "igbt_kernels_broken_states.py" in detail and SOURCE_LINE in detail
    assert 'File "' in detail and "_kernel_fails" in detail and "RemoteTracebackError" in detail


def test_public_error_keeps_the_type_and_the_first_line_without_paths() -> None:
    class TypingError(Exception):
        pass

    numba_like = TypingError('Failed in nopython mode pipeline (step: nopython frontend)\n'
                             'File "/srv/cache/igbt_kernels_x.py", line 3:\n    y = sqrt(x)\n')
    assert public_error(numba_like) == "TypingError: Failed in nopython mode pipeline (step: nopython frontend)"
    assert public_error(OSError("cannot open /srv/igbt/k.py for g_X/g_S")) == \
        "OSError: cannot open <path> for g_X/g_S"
    assert public_error(RuntimeError('File "/srv/a.py", line 3, in f')) == "RuntimeError"
    assert public_error(KeyError("m_X")) == "KeyError: 'm_X'"
    long = public_error(ValueError("x" * 5000))
    assert len(long) <= 220 and long.endswith("…")


# --------------------------------------------------------------------------- fairness, budgets
def test_claims_go_round_robin_across_studies(env: Env) -> None:
    """Study A was just served and asked again before B asked at all: B goes first (oldest-first
    alone would hand A the worker again, and again while A keeps posting)."""
    writer = env.app.state.write_sessions
    a, b = env.study, env.other_study
    with write_session(writer) as s:
        jobs.enqueue(s, a, 1)
    with write_session(writer) as s:
        first = jobs.claim(s, "w")
    assert first is not None and first.study_id == a
    with write_session(writer) as s:
        jobs.enqueue(s, a, 2)  # A posts again while its job runs ...
    time.sleep(0.01)
    with write_session(writer) as s:
        jobs.enqueue(s, b, 1)  # ... then B asks for the first time
        assert jobs.complete(s, first, 1)
    with write_session(writer) as s:
        second = jobs.claim(s, "w")
        assert second is not None and second.study_id == b
    with write_session(writer) as s:
        third = jobs.claim(s, "w")  # A's job waited one turn, not forever
        assert third is not None and third.study_id == a


def _sleeps(job: ReidentifyInput) -> Any:
    time.sleep(30)
    return _compute_ok(job)


def _hogs_memory(job: ReidentifyInput) -> Any:
    import numpy as np

    block = np.ones(200 * 1024 * 1024 // 8)  # 200 MB, touched
    time.sleep(30)
    return {"status": "ok", "parameters": {}, "objective": float(block[0]), "seed": 0}, b""


@pytest.mark.parametrize(("overrides", "compute", "reason"), [
    ({"job_timeout_seconds": 1.0}, _sleeps, "time budget exceeded: over 1 s (job_timeout_seconds)"),
    ({"compute_isolation": "process"}, _hogs_memory, "memory budget exceeded: "),
], ids=["time", "memory"])
def test_a_job_over_its_budget_fails_at_once_with_the_reason(env: Env, overrides: dict[str, Any],
                                                             compute: Any, reason: str) -> None:
    env.post("/experiments", EXPERIMENT)
    env.post("/experiments/AV1/measurements", {"measurements": [{"t": 1.0, "output": "c_S", "value": 21.0}]})
    settings = make_settings(env.settings.database_url, **overrides)
    worker = Worker(settings, engine=env.app.state.engine, compute=compute, worker_id="w")
    if compute is _hogs_memory:  # the idle child's own memory, and 100 MB: the 200 MB block is over it
        assert worker.executor.submit(int, "1").result(timeout=120) == 1
        idle = worker.executor.child_rss_mb()
        assert idle is not None
        worker.settings = make_settings(env.settings.database_url, job_memory_limit_mb=int(idle) + 100,
                                        **overrides)
    t0 = time.monotonic()
    try:
        assert worker.run_once() is True
    finally:
        worker.executor.shutdown()
    assert time.monotonic() - t0 < 20  # stopped, not run to its end
    body = env.client.get("/estimate", headers=env.h("read")).json()
    assert body["status"] == "failed" and body["job"]["status"] == "failed" and body["job"]["attempts"] == 1
    assert body["error"].startswith("BudgetExceededError: " + reason), body["error"]
