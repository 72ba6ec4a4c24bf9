"""``igbt bench waiting``: what idle waiting costs everyone else.

The real service (``service.main.run_server``, uvicorn) is started on loopback in a child process
from a source tree, with a study holding one stored estimate of ``experiments`` synthetic
experiments (its trajectories make it large: 200 experiments ≈ 4 MB of JSON). A load process then
holds ``polls`` idle long-polls (``GET /estimate?min_revision=999999999&wait=30``, started spread
over 10 s as independent clients would be, each re-issued when it times out) and ``streams``
dashboard event streams (``GET /dashboard/events``, reconnected when they end) open, while this
process samples ``GET /healthz`` and ``GET /study`` one at a time and reports their latency
percentiles.

With ``baseline_ref`` the same measurement runs first on that commit, checked out in a temporary
``git worktree`` and served from it with the same interpreter: before and after in one sitting.
"""

from __future__ import annotations

import asyncio
import json
import os
import random
import resource
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from service.subprocesses import stop_process

__all__ = ["bench_waiting", "load_main"]

REPO = Path(__file__).resolve().parent.parent
_STAGGER_SECONDS = 10.0  # the long-polls start spread over this long (then re-issue when they time out)

# the child that serves: a study, a read key, one stored estimate, then uvicorn (the source tree
# is the child's PYTHONPATH, so it runs whichever commit is checked out there)
_SERVER = r"""
import json, sys
from service import Settings, create_key, create_study, store
from service.db import make_engine, make_sessionmaker, write_session
from service.main import run_server

url, port, n_exp = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
settings = Settings(database_url=url, port=port, inprocess_worker=False)
study = create_study(settings, "bench", None)
key = create_key(settings, study, "read")
grid = [0.5 * i for i in range(120)]
traj = {"t": grid}
for out in ("c_S", "c_X", "c_P"):
    for suffix in ("", "_lo", "_hi"):
        traj[out + suffix] = [1.0 + 1e-3 * i + 0.123456789 for i in range(len(grid))]
body = {"status": "ok", "parameters": {"mu_maxX": {"value": 0.1, "ci95": [0.09, 0.11], "prior_bounds": [0.01, 1.0]}},
        "objective": 1.0, "n_measurements": 10 * n_exp, "nrmse_total": 0.1,
        "nrmse": {f"E{i}": {"c_S": 0.1, "c_X": 0.1, "c_P": 0.1} for i in range(n_exp)},
        "trajectories": {f"E{i}": traj for i in range(n_exp)}, "seed": 0}
engine = make_engine(url)
with write_session(make_sessionmaker(engine)[1]) as session:
    store.put_estimate(session, study, 1, 0, "ok", body, None, None)
engine.dispose()
print(json.dumps({"key": key, "estimate_bytes": len(json.dumps(body))}), flush=True)
run_server(settings)
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _raise_fd_limit(need: int) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < need:
        target = need if hard == resource.RLIM_INFINITY else min(need, hard)
        resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))  # children inherit it


@contextmanager
def _worktree(ref: str) -> Iterator[Path]:
    """``ref`` checked out (detached) in a temporary ``git worktree``, removed afterwards."""
    path = Path(tempfile.mkdtemp(prefix="igbt-bench-base-")) / "tree"
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(path), ref],
                   check=True, capture_output=True)
    try:
        yield path
    finally:
        subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(path)],
                       check=False, capture_output=True)


@contextmanager
def _server(tree: Path, experiments: int) -> Iterator[tuple[str, str, int]]:
    """The service from ``tree`` on a free loopback port: ``(url, read key, estimate bytes)``."""
    port = _free_port()
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "PYTHONPATH": str(tree)}
        proc = subprocess.Popen([sys.executable, "-c", _SERVER, f"sqlite:///{tmp}/bench.db", str(port),
                                 str(experiments)], cwd=tmp, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)
        try:
            assert proc.stdout is not None
            info = json.loads(proc.stdout.readline())
            url = f"http://127.0.0.1:{port}"
            deadline = time.monotonic() + 60
            while True:
                try:
                    if httpx.get(url + "/healthz", timeout=2).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("the service did not start")
                time.sleep(0.2)
            yield url, info["key"], int(info["estimate_bytes"])
        finally:
            stop_process(proc, 20.0)


# ---------------------------------------------------------------------------------------- the load
async def _load(url: str, key: str, polls: int, streams: int) -> None:
    """Hold ``polls`` long-polls and ``streams`` event streams open until stdin closes; print
    ``ready`` once every stream has had its first event, then counters when done."""
    headers = {"Authorization": f"Bearer {key}"}
    limits = httpx.Limits(max_connections=None, max_keepalive_connections=None)
    counts = {"polls_answered": 0, "stream_events": 0, "errors": 0}
    started = asyncio.Event()
    first: set[int] = set()

    async with httpx.AsyncClient(base_url=url, headers=headers, limits=limits,
                                 timeout=httpx.Timeout(120.0, connect=60.0)) as client:
        async def poll(start: float) -> None:
            await asyncio.sleep(start)  # independent clients: their 30-s cycles are not in step
            while True:
                try:
                    r = await client.get("/estimate", params={"min_revision": 999999999, "wait": 30})
                    counts["polls_answered" if r.status_code == 200 else "errors"] += 1
                except httpx.HTTPError:
                    counts["errors"] += 1
                    await asyncio.sleep(0.5)

        async def stream(i: int) -> None:
            while True:
                try:
                    async with client.stream("GET", "/dashboard/events") as r:
                        async for chunk in r.aiter_text():
                            if "event: state" in chunk:
                                counts["stream_events"] += 1
                                first.add(i)
                                if len(first) == streams:
                                    started.set()
                except httpx.HTTPError:
                    counts["errors"] += 1
                    await asyncio.sleep(0.5)

        rng = random.Random(0)
        tasks = [asyncio.create_task(poll(rng.uniform(0.0, _STAGGER_SECONDS))) for _ in range(polls)]
        tasks += [asyncio.create_task(stream(i)) for i in range(streams)]
        if streams:
            await started.wait()
        await asyncio.sleep(_STAGGER_SECONDS + 3.0)  # the long-polls are in and waiting
        print("ready", flush=True)
        await asyncio.get_running_loop().run_in_executor(None, sys.stdin.read)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    print(json.dumps(counts), flush=True)


def load_main(argv: list[str]) -> None:
    """Entry point of the load process: ``url key polls streams``."""
    _raise_fd_limit(2 * (int(argv[2]) + int(argv[3])) + 256)
    asyncio.run(_load(argv[0], argv[1], int(argv[2]), int(argv[3])))


def _percentiles(values: list[float]) -> dict[str, float]:
    a = np.asarray(values) * 1e3
    return {"p50_ms": float(np.percentile(a, 50)), "p90_ms": float(np.percentile(a, 90)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()), "n": int(a.size)}


def _sample(url: str, key: str, seconds: float, pause: float) -> dict[str, Any]:
    """``/healthz`` and ``/study`` latencies (one request at a time, a new connection each, as a
    health checker makes) over ``seconds``."""
    lat: dict[str, list[float]] = {"healthz": [], "study": []}
    failed = 0
    end = time.monotonic() + seconds
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {key}"}, timeout=30.0,
                      limits=httpx.Limits(max_keepalive_connections=0)) as client:
        while time.monotonic() < end:
            for name, path in (("healthz", "/healthz"), ("study", "/study")):
                t0 = time.perf_counter()
                try:
                    ok = client.get(path).status_code == 200
                except httpx.HTTPError:
                    ok = False
                if ok:
                    lat[name].append(time.perf_counter() - t0)
                else:
                    failed += 1
            time.sleep(pause)
    return {**{k: _percentiles(v) if v else None for k, v in lat.items()}, "failed": failed}


def _measure(tree: Path, polls: int, streams: int, experiments: int, seconds: float) -> dict[str, Any]:
    with _server(tree, experiments) as (url, key, size):
        idle = _sample(url, key, 3.0, 0.02)
        load = subprocess.Popen([sys.executable, "-c", "import sys; from service.bench_waiting import load_main; "
                                 "load_main(sys.argv[1:])", url, key, str(polls), str(streams)],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                env={**os.environ, "PYTHONPATH": str(REPO)})
        assert load.stdout is not None and load.stdin is not None
        t0 = time.monotonic()
        ready = load.stdout.readline().strip() == "ready"
        connect_s = time.monotonic() - t0
        loaded = _sample(url, key, seconds, 0.05)
        load.stdin.close()
        counters = json.loads(load.stdout.readline() or "{}")
        load.wait(60)
    return {"estimate_bytes": size, "idle": idle, "loaded": loaded, "load_ready": ready,
            "load_connect_seconds": round(connect_s, 2), "load": counters}


def bench_waiting(*, polls: int = 1000, streams: int = 100, experiments: int = 3, seconds: float = 20.0,
                  baseline_ref: str | None = None) -> dict[str, Any]:
    """Latency of ``/healthz`` and ``/study`` under idle waiting, this tree and (optionally) ``baseline_ref``."""
    _raise_fd_limit(2 * (polls + streams) + 512)
    out: dict[str, Any] = {"polls": polls, "streams": streams, "experiments": experiments, "seconds": seconds,
                           "fd_limit": resource.getrlimit(resource.RLIMIT_NOFILE)[0]}
    if baseline_ref:
        with _worktree(baseline_ref) as tree:
            out["baseline"] = {"ref": baseline_ref, **_measure(tree, polls, streams, experiments, seconds)}
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    out["current"] = {"ref": head.stdout.strip() + (" + uncommitted changes" if dirty else ""),
                      **_measure(REPO, polls, streams, experiments, seconds)}
    return out
