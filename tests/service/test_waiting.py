"""Waiting costs nothing: a long-poll (``GET /estimate?min_revision=R&wait=S``, ``GET /dashboard/events``)
runs no query while nothing changes and wakes when a worker in another process stores an
estimate (PostgreSQL NOTIFY, or the SQLite watcher). The served estimate is serialised once per
revision and gzip-compressed when large; the event stream is never compressed.

Real uvicorn on loopback in this process (so the app's SQL statements can be counted)."""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import httpx
import pytest
from service_helpers import make_settings, uvicorn_in_thread
from sqlalchemy import event

from service import create_app, create_key, create_study, store
from service.changes import notify_in_transaction
from service.db import make_engine, make_sessionmaker, write_session


def _body(n_experiments: int, tag: float = 0.0) -> dict[str, Any]:
    grid = [0.5 * i for i in range(100)]
    traj: dict[str, list[float]] = {"t": grid}
    for out in ("c_S", "c_X", "c_P"):
        traj[out] = [1.0 + tag + 1e-3 * i for i in range(len(grid))]
    return {"status": "ok", "parameters": {"mu_maxX": {"value": 0.1 + tag, "ci95": [0.09, 0.11]}},
            "objective": 1.0, "nrmse_total": 0.1, "n_measurements": 5, "seed": 0,
            "trajectories": {f"E{i}": traj for i in range(n_experiments)}}


def _store_estimate(database_url: str, study: str, revision: int, body: dict[str, Any]) -> None:
    """Like a worker in another process: its own engine, NOTIFY on PostgreSQL, nothing in-process."""
    engine = make_engine(database_url)
    try:
        with write_session(make_sessionmaker(engine)[1]) as session:
            store.lock_study(session, study)
            store.put_estimate(session, study, 1, revision, "ok", body, None, None)
            notify_in_transaction(session, study)
    finally:
        engine.dispose()


class _Statements:
    """SQL statements the app's engine runs (all of them, and those reading an estimate body)."""

    def __init__(self, engine: Any) -> None:
        self.all = 0
        self.bodies = 0
        self._lock = threading.Lock()
        event.listen(engine, "before_cursor_execute", self._seen)

    def _seen(self, _conn: Any, _cursor: Any, statement: str, *_args: Any) -> None:
        with self._lock:
            self.all += 1
            self.bodies += "estimates.body" in statement

    def settle(self, quiet: float = 0.5, limit: float = 15.0, *, new: bool = True) -> int:
        """Wait until no statement ran for ``quiet`` seconds (the requests are in and waiting; with
        ``new``, after at least one more statement); the count."""
        deadline = time.monotonic() + limit
        seen = start = self.all
        while time.monotonic() < deadline:
            time.sleep(quiet)
            if self.all == seen and (seen > start or not new):
                return seen
            seen = self.all
        raise AssertionError("statements kept running")


@contextlib.contextmanager
def _served(database_url: str, n_experiments: int = 2) -> Iterator[tuple[str, dict[str, str], Any, str]]:
    """uvicorn on loopback serving a study with an estimate of revision 0: (url, headers, app, study)."""
    # a short fallback interval: the old waiters re-read the store at this rate
    settings = make_settings(database_url, long_poll_interval_seconds=0.05, long_poll_max_seconds=30.0)
    study = create_study(settings, "W", None)
    headers = {"Authorization": f"Bearer {create_key(settings, study, 'read')}"}
    _store_estimate(database_url, study, 0, _body(n_experiments))
    app = create_app(settings)
    try:
        with uvicorn_in_thread(app, log_config=None, lifespan="on") as port:
            listener = app.state.pg_listener
            if listener is not None:
                assert listener.ready.wait(10), "LISTEN connection not up"
            yield f"http://127.0.0.1:{port}", headers, app, study
    finally:
        app.state.engine.dispose()


def test_a_waiting_long_poll_reads_nothing_until_a_new_revision_wakes_it(database_url: str) -> None:
    with _served(database_url) as (url, headers, app, study):
        stmts = _Statements(app.state.engine)
        with ThreadPoolExecutor(3) as pool:
            polls = [pool.submit(httpx.get, f"{url}/estimate", params={"min_revision": 1, "wait": 20},
                                 headers=headers, timeout=30) for _ in range(3)]
            quiet_all = stmts.settle()  # the three are in: authenticated, read, waiting
            assert stmts.bodies == 1, "the three waiters share one read of the stored estimate"
            time.sleep(1.5)  # 30 fallback intervals of the old loop: each re-read the estimate
            assert not any(p.done() for p in polls)
            assert stmts.all == quiet_all, "a waiting request runs no query while nothing changes"
            assert app.state.estimate_cache.loads == 1

            t0 = time.monotonic()
            _store_estimate(database_url, study, 1, _body(2, tag=1.0))
            answers = [p.result(timeout=15) for p in polls]
            woke = time.monotonic() - t0
        assert woke < 5.0, woke
        for r in answers:
            assert r.status_code == 200, r.text
            body = r.json()
            assert body["revision"] == 1 and body["parameters"]["mu_maxX"]["value"] == pytest.approx(1.1)
            assert body["trajectories"]["E0"]["c_S"][0] == pytest.approx(2.0)
        assert stmts.bodies == 2 and app.state.estimate_cache.loads == 2  # once per revision, not per waiter


def test_the_estimate_is_served_from_one_serialisation_gzip_when_accepted(database_url: str) -> None:
    with _served(database_url, n_experiments=40) as (url, headers, app, study):
        plain = httpx.get(f"{url}/estimate", headers=headers | {"Accept-Encoding": "identity"}, timeout=30)
        raw = httpx.get(f"{url}/estimate", headers=headers | {"Accept-Encoding": "gzip"}, timeout=30)
        assert plain.status_code == raw.status_code == 200
        assert "content-encoding" not in plain.headers
        assert raw.headers["content-encoding"] == "gzip"
        sent = int(raw.headers["content-length"])
        assert sent < len(plain.content) / 5
        assert raw.json() == plain.json()
        body = plain.json()
        assert body["revision"] == 0 and body["data_revision"] == 0 and body["stale"] is False
        assert body["job"] is None and body["status"] == "ok" and len(body["trajectories"]) == 40
        assert app.state.estimate_cache.loads == 1  # both answers from one serialisation

        _store_estimate(database_url, study, 1, _body(40, tag=1.0))  # a new revision replaces it
        again = httpx.get(f"{url}/estimate", headers=headers, timeout=30).json()
        assert again["revision"] == 1 and again["parameters"]["mu_maxX"]["value"] == pytest.approx(1.1)
        assert app.state.estimate_cache.loads == 2


def test_event_stream_is_not_compressed_idles_without_queries_and_wakes_on_a_change(database_url: str) -> None:
    with _served(database_url) as (url, headers, app, study), httpx.Client(timeout=30) as client:
        stmts = _Statements(app.state.engine)
        with client.stream("GET", f"{url}/dashboard/events", headers=headers | {"Accept-Encoding": "gzip"}) as r:
            assert r.status_code == 200
            assert r.headers["content-type"].startswith("text/event-stream")
            assert "content-encoding" not in r.headers
            lines = r.iter_lines()
            events: list[dict[str, Any]] = []

            def next_state() -> dict[str, Any]:
                for line in lines:
                    if line.startswith("data: "):
                        return dict(json.loads(line[6:]))
                raise AssertionError("stream ended")

            events.append(next_state())
            assert events[0]["estimate_revision"] == 0
            quiet = stmts.settle(new=False)  # (the SQLite watcher's first look at a newly waiting study)
            time.sleep(2.0)
            assert stmts.all == quiet, "an idle event stream runs no query"
            _store_estimate(database_url, study, 1, _body(2, tag=1.0))
            t0 = time.monotonic()
            events.append(next_state())
            assert time.monotonic() - t0 < 5.0
            assert events[1]["estimate_revision"] == 1
