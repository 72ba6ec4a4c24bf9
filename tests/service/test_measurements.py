"""Ingest: durable 202, idempotency, duplicates, out-of-order times, revisions and job coalescing."""

from __future__ import annotations

from service_helpers import EXPERIMENT, Env
from sqlalchemy import select

from service.db import read_session
from service.models import Job


def _jobs(env: Env) -> list[tuple[str, int]]:
    with read_session(env.app.state.read_sessions) as s:
        return [(j.status, j.requested_revision) for j in s.scalars(select(Job).where(Job.study_id == env.study))]


def _stored(env: Env, exp: str = "AV1", **params: int) -> list[dict]:
    r = env.client.get(f"/experiments/{exp}/measurements", params=params, headers=env.h("read"))
    assert r.status_code == 200
    return r.json()["data"]


def test_same_key_twice_stores_once_and_answers_the_same(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    body = {"measurements": [{"t": 3.0, "output": "c_S", "value": 25.0}, {"t": 3.0, "output": "c_X", "value": 3.5}]}
    first = env.post("/experiments/AV1/measurements", body, **{"Idempotency-Key": "batch-1"})
    before = env.snapshot()
    second = env.post("/experiments/AV1/measurements", body, **{"Idempotency-Key": "batch-1"})
    assert first.status_code == second.status_code == 202
    assert first.json() == second.json() == {"revision": 2, "accepted": 2, "duplicates": 0}
    assert second.headers["Idempotent-Replayed"] == "true"
    assert env.snapshot() == before
    assert len(_stored(env)) == 2


def test_identical_measurement_without_key_is_a_duplicate(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    m = {"t": 3.0, "output": "c_S", "value": 25.0}
    assert env.post("/experiments/AV1/measurements", {"measurements": [m]}).json() == {
        "revision": 2, "accepted": 1, "duplicates": 0}
    before = env.snapshot()
    r = env.post("/experiments/AV1/measurements", {"measurements": [m, m]})
    assert r.status_code == 202
    assert r.json() == {"revision": 2, "accepted": 0, "duplicates": 2}
    assert env.snapshot() == before  # no new revision, no new job
    # same t and output, different value: a replicate, stored
    r = env.post("/experiments/AV1/measurements", {"measurements": [{**m, "value": 25.5}, m]})
    assert r.json() == {"revision": 3, "accepted": 1, "duplicates": 1}
    assert [x["value"] for x in _stored(env)] == [25.0, 25.5]


def test_out_of_order_times_are_served_sorted(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    for t in (9.0, 3.0, 6.0):
        env.post("/experiments/AV1/measurements", {"measurements": [{"t": t, "output": "c_X", "value": t / 3}]})
    env.post("/experiments/AV1/measurements", {"measurements": [{"t": 1.0, "output": "c_S", "value": 26.0,
                                                                 "sigma": 0.4}]})
    data = _stored(env)
    assert [x["t"] for x in data] == [1.0, 3.0, 6.0, 9.0]
    assert data[0]["sigma"] == 0.4 and data[1]["sigma"] is None
    assert [x["t"] for x in _stored(env, since_revision=2)] == [1.0, 3.0, 6.0]


def test_each_accepted_batch_increments_revision_and_coalesces_one_job(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    revisions = []
    for i in range(5):
        r = env.post("/experiments/AV1/measurements", {"measurements": [{"t": float(i), "output": "c_S",
                                                                         "value": 20.0 + i}]})
        revisions.append(r.json()["revision"])
    assert revisions == [2, 3, 4, 5, 6]
    assert _jobs(env) == [("queued", 6)]  # one pending job, asking for the newest revision
    study = env.client.get("/study", headers=env.h("read")).json()
    assert study["revision"] == 6


def test_ingest_latency_is_measured(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    env.post("/experiments/AV1/measurements", {"measurements": [{"t": 1.0, "output": "c_S", "value": 1.0}]})
    text = env.client.get("/metrics").text
    assert "igbt_ingest_seconds_count 1.0" in text


def test_idempotency_records_expire_and_a_late_retry_still_stores_nothing_twice(env: Env) -> None:
    """Workers purge Idempotency-Key records older than ``idempotency_ttl_hours``; a retry with an
    expired key is a new request, and the duplicate rule keeps it from storing anything again."""
    from datetime import timedelta

    from sqlalchemy import func, update

    from service import Worker
    from service.db import write_session
    from service.models import IdempotencyRecord, utcnow

    assert env.post("/experiments", EXPERIMENT).status_code == 201
    body = {"measurements": [{"t": 1.0, "output": "c_S", "value": 26.0}]}
    first = env.post("/experiments/AV1/measurements", body, **{"Idempotency-Key": "old"})
    second = env.post("/experiments/AV1/measurements", {"measurements": [{"t": 2.0, "output": "c_S", "value": 25.0}]},
                      **{"Idempotency-Key": "fresh"})
    assert first.status_code == second.status_code == 202
    with write_session(env.app.state.write_sessions) as s:  # "old" was created 8 days ago
        s.execute(update(IdempotencyRecord).where(IdempotencyRecord.key == "old")
                  .values(created_at=utcnow() - timedelta(days=8)))
    worker = Worker(env.settings, engine=env.app.state.engine, worker_id="w")
    assert worker.maintain() == 1
    with read_session(env.app.state.read_sessions) as s:
        assert [k for (k,) in s.execute(select(IdempotencyRecord.key))] == ["fresh"]
    again = env.post("/experiments/AV1/measurements", body, **{"Idempotency-Key": "old"})
    assert again.status_code == 202 and again.headers.get("Idempotent-Replayed") is None
    assert again.json()["accepted"] == 0 and again.json()["duplicates"] == 1
    assert again.json()["revision"] == second.json()["revision"]  # nothing new: the revision stays
    with read_session(env.app.state.read_sessions) as s:
        assert s.scalar(select(func.count()).select_from(IdempotencyRecord)) == 2  # "old" recorded anew
    assert worker.maintain() == 0
