"""Long-polls wake on a change, not on a timer: the in-process worker notifies the app's
ChangeFeed, and a worker in another process reaches it through PostgreSQL NOTIFY/LISTEN."""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Any

import pytest
from fastapi.testclient import TestClient
from service_helpers import EXPERIMENT, make_settings

from service import Worker, create_app, create_key, create_study
from service.changes import ChangeFeed
from service.compute import ReidentifyInput

POLL = 30.0  # the fallback poll interval: far longer than any wait asserted below


def _compute(job: ReidentifyInput) -> tuple[dict, bytes]:
    time.sleep(0.3)  # the estimate lands while the GET is already waiting
    names = job.config.model.parameter_names
    params = {n: {"value": 1.0, "ci95": [0.5, 1.5], "prior_bounds": [1e-3, 1e3]} for n in names}
    return {"status": "ok", "parameters": params, "objective": 1.0, "nrmse_total": 0.1, "nrmse": {},
            "n_measurements": len(job.measurements), "seed": 0}, b"state"


def test_feed_wakes_a_waiter_from_another_thread() -> None:
    feed = ChangeFeed()

    async def main() -> tuple[int, float, int]:
        since = feed.version("s")
        threading.Timer(0.2, feed.notify, args=("s",)).start()
        t0 = time.monotonic()
        v = await feed.wait("s", since, timeout=POLL)
        # a change before the wait started is not missed: it returns at once
        feed.notify("s")
        v2 = await asyncio.wait_for(feed.wait("s", v, timeout=POLL), timeout=1.0)
        return v, time.monotonic() - t0, v2

    v, elapsed, v2 = asyncio.run(main())
    assert v == 1 and v2 == 2
    assert elapsed < 5.0
    assert not feed._waiters  # no waiter left behind




def test_other_studies_do_not_wake_a_waiter() -> None:
    feed = ChangeFeed()

    async def main() -> float:
        threading.Timer(0.05, feed.notify, args=("other",)).start()
        t0 = time.monotonic()
        await feed.wait("s", feed.version("s"), timeout=0.5)
        return time.monotonic() - t0

    assert asyncio.run(main()) >= 0.45


def _post_data(client: TestClient, headers: dict[str, str]) -> int:
    assert client.post("/experiments", json=EXPERIMENT, headers=headers).status_code == 201
    r = client.post("/experiments/AV1/measurements", headers=headers,
                    json={"measurements": [{"t": 1.0, "output": "c_S", "value": 26.0}]})
    assert r.status_code == 202, r.text
    return int(r.json()["revision"])


def _long_poll_while_a_worker_stores(database_url: str, in_process: bool) -> tuple[dict[str, Any], int, float]:
    settings = make_settings(database_url, long_poll_interval_seconds=POLL, long_poll_max_seconds=60.0)
    study = create_study(settings, "A", None)
    headers = {"Authorization": f"Bearer {create_key(settings, study, 'write')}"}
    app = create_app(settings)
    with TestClient(app) as client:
        if not in_process:
            assert app.state.pg_listener.ready.wait(10), "LISTEN connection not up"
        # in-process: notifies the app's feed; separate: its own engine and no feed, like `igbt worker`
        worker = Worker(settings, engine=app.state.engine if in_process else None, compute=_compute,
                        worker_id="w", on_change=app.state.changes.notify if in_process else None)
        rev = _post_data(client, headers)
        worker.start()
        try:
            t0 = time.monotonic()
            body = client.get("/estimate", params={"min_revision": rev, "wait": 50}, headers=headers).json()
            elapsed = time.monotonic() - t0
        finally:
            worker.stop()
    return body, rev, elapsed


def test_long_poll_is_woken_by_the_in_process_worker(database_url: str) -> None:
    body, rev, elapsed = _long_poll_while_a_worker_stores(database_url, in_process=True)
    assert body["status"] == "ok" and body["revision"] >= rev
    assert elapsed < 10.0, f"the long-poll waited {elapsed:.1f} s: it was not woken by the change"


@pytest.mark.postgres
def test_long_poll_is_woken_by_a_worker_elsewhere_through_postgres_notify(pg_schema: str) -> None:
    """A worker with its own engine and no link to the app (as ``igbt worker`` in another process)
    stores the estimate; PostgreSQL NOTIFY → the app's LISTEN thread → the waiting GET."""
    body, rev, elapsed = _long_poll_while_a_worker_stores(pg_schema, in_process=False)
    assert body["status"] == "ok" and body["revision"] >= rev
    assert elapsed < 10.0, f"the long-poll waited {elapsed:.1f} s: NOTIFY did not reach it"
