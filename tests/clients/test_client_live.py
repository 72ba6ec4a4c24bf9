"""The client against a real uvicorn on loopback, directly and through a fault-injecting TCP proxy
(dropped responses after the server did the work, 429 with Retry-After, a server that never answers)."""

from __future__ import annotations

import time

import igbt_client as ig
import pytest
from client_helpers import FaultyProxy, LiveServer, av1_measurements, by_time, case_study_bodies, drop_fraction

AV1 = case_study_bodies()[0]
FAST = ig.RetryPolicy(max_retries=8, initial_delay=0.02, max_delay=0.2)


def test_dropped_responses_neither_duplicate_nor_lose_measurements(live_server: LiveServer) -> None:
    """AV1 point by point through a proxy that drops 30 % of the responses after the server stored the
    request: with retries and idempotency keys the server holds exactly the 48 measurements, and each
    post's answer is the first one (replayed), never a 'duplicate'."""
    study = live_server.study()
    points = av1_measurements()
    with FaultyProxy(("127.0.0.1", live_server.port), drop_fraction(0.3, seed=7)) as proxy, \
            ig.Client(proxy.url, study.keys["write"], retry=FAST, timeout=30.0) as c:
        c.experiments.create(AV1)
        acks = [c.measurements.add("AV1", [m]) for m in points]
    assert proxy.count("drop") >= 10, proxy.log
    dropped_posts = sum(1 for _, method, path, a in proxy.log if a == "drop" and path.endswith("/measurements"))
    assert dropped_posts >= 5 and sum(a.replayed for a in acks) >= 5
    assert all((a.accepted, a.duplicates) == (1, 0) for a in acks)
    revisions = [a.revision for a in acks]
    assert revisions == list(range(revisions[0], revisions[0] + len(points)))  # one revision per point

    with ig.Client(live_server.url, study.keys["read"]) as direct:
        stored = direct.measurements.list("AV1")
        exps = direct.experiments.list()
    assert stored.count == len(points) == 48 and exps.count == 1
    assert [(m.t, m.output, m.value, m.sigma) for m in stored.data] == [
        (m["t"], m["output"], m["value"], None) for m in points]


def test_retried_create_whose_first_attempt_was_stored_succeeds(live_server: LiveServer) -> None:
    study = live_server.study()
    first_only = lambda n, method, path: "drop" if n == 0 else None  # noqa: E731
    with FaultyProxy(("127.0.0.1", live_server.port), first_only) as proxy, \
            ig.Client(proxy.url, study.keys["write"], retry=FAST) as c:
        exp = c.experiments.create(AV1)  # stored, answer lost; the retry gets 409 already_exists
        assert exp.id == "AV1" and [a for *_, a in proxy.log] == ["drop", None, None]
        with pytest.raises(ig.ConflictError):  # a create that really conflicts still raises
            c.experiments.create(AV1 | {"t_end": 50.0})


def test_non_idempotent_posts_are_not_retried_once_sent(live_server: LiveServer) -> None:
    study = live_server.study()
    with FaultyProxy(("127.0.0.1", live_server.port), lambda n, m, p: "drop") as proxy, \
            ig.Client(proxy.url, study.keys["admin"], retry=FAST) as c:
        with pytest.raises(ig.APIConnectionError) as exc:
            c.keys.create("read")  # may have been issued: a retry could issue a second key
        assert exc.value.attempts == 1 and len(proxy.log) == 1
        with pytest.raises(ig.APIConnectionError) as exc:
            c.study.get()  # a GET is retried, here until the budget is spent
        assert exc.value.attempts == FAST.max_retries + 1


def test_retry_after_is_respected(live_server: LiveServer) -> None:
    study = live_server.study()
    throttle_first = lambda n, method, path: "throttle" if n == 0 else None  # noqa: E731
    with FaultyProxy(("127.0.0.1", live_server.port), throttle_first, throttle_after="1") as proxy, \
            ig.Client(proxy.url, study.keys["write"], retry=FAST) as c:
        t0 = time.monotonic()
        c.experiments.create(AV1)
        assert time.monotonic() - t0 >= 1.0 and [a for *_, a in proxy.log] == ["throttle", None]
    with FaultyProxy(("127.0.0.1", live_server.port), lambda n, m, p: "throttle", throttle_after="3600") as proxy, \
            ig.Client(proxy.url, study.keys["write"], retry=FAST) as c:
        with pytest.raises(ig.RateLimitError) as exc:  # longer than max_retry_after: raised at once
            c.study.get()
        assert (exc.value.status_code, exc.value.attempts, exc.value.type) == (429, 1, None)


def test_connection_refused_and_timeouts(live_server: LiveServer) -> None:
    proxy = FaultyProxy(("127.0.0.1", live_server.port))
    closed = proxy.url
    proxy.close()
    with ig.Client(closed, "k", retry=ig.RetryPolicy(max_retries=2, initial_delay=0.01)) as c, \
            pytest.raises(ig.APIConnectionError) as refused:
        c.study.get()
    assert refused.value.attempts == 3 and not isinstance(refused.value, ig.APITimeoutError)
    with FaultyProxy(("127.0.0.1", live_server.port), lambda n, m, p: "hang") as proxy, \
            ig.Client(proxy.url, "k", timeout=0.3, max_retries=1) as c, pytest.raises(ig.APITimeoutError) as slow:
        c.study.get()
    assert slow.value.attempts == 2 and len(proxy.log) == 2


def test_stream_yields_an_estimate_per_post(live_server: LiveServer) -> None:
    study = live_server.study()
    groups = by_time(av1_measurements())[:3]
    with ig.Client(live_server.url, study.keys["write"]) as c:
        c.experiments.create(AV1)
        source = [("AV1", batch) for _, batch in groups] + [("AV1", groups[0][1])]  # the last: duplicates only
        estimates = list(c.stream(source, timeout=60))
        assert len(estimates) == len(groups)
        revisions = [e.revision for e in estimates]
        assert revisions == sorted(revisions) and revisions[-1] == c.study.get().revision
        assert all(e.status in ("ok", "insufficient_data") for e in estimates) and estimates[-1].ok
        flat = [{"experiment_id": "AV1", **m} for m in by_time(av1_measurements())[4][1]]  # one point per post
        more = list(c.measurements.stream(flat, idempotency_key=lambda e, b: f"s-{e}-{b[0]['t']}-{b[0]['output']}"))
        assert [e.revision for e in more] == [revisions[-1] + 1, revisions[-1] + 2, revisions[-1] + 3]
        est = c.measurements.add_and_wait("AV1", by_time(av1_measurements())[5][1], timeout=60)
        assert est.revision == c.study.get().revision and est.ok


@pytest.mark.anyio
async def test_async_client_retries_through_the_dropping_proxy(live_server: LiveServer) -> None:
    study = live_server.study()
    points = av1_measurements()[:12]
    with FaultyProxy(("127.0.0.1", live_server.port), drop_fraction(0.4, seed=3)) as proxy:
        async with ig.AsyncClient(proxy.url, study.keys["write"], retry=FAST) as c:
            await c.experiments.create(AV1)
            acks = [await c.measurements.add("AV1", [m]) for m in points]
            stored = await c.measurements.list("AV1")
    assert proxy.count("drop") >= 3 and any(a.replayed for a in acks)
    assert all(a.accepted == 1 for a in acks) and stored.count == len(points)
    assert [(m.t, m.output, m.value) for m in stored.data] == [(m["t"], m["output"], m["value"]) for m in points]
