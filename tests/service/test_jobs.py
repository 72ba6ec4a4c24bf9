"""The job queue: coalescing, claims, one running job per study, fencing, stale recovery, retries."""

from __future__ import annotations

import threading
from datetime import timedelta
from typing import Any

import pytest
from service_helpers import Env, make_settings
from sqlalchemy import select, update

from service import create_study, jobs
from service.db import make_engine, make_sessionmaker, run_migrations, write_session
from service.models import Job, utcnow


@pytest.fixture
def db(database_url: str) -> Any:
    settings = make_settings(database_url)
    engine = make_engine(database_url)
    run_migrations(engine)
    studies = [create_study(settings, f"S{i}", None) for i in range(3)]
    _, writer = make_sessionmaker(engine)
    yield writer, studies
    engine.dispose()


def _statuses(writer: Any, study: str) -> list[tuple[str, int]]:
    with write_session(writer) as s:
        return [(j.status, j.requested_revision) for j in
                s.scalars(select(Job).where(Job.study_id == study).order_by(Job.pk))]


def test_enqueue_coalesces_per_study(db: Any) -> None:
    writer, (a, b, _) = db
    with write_session(writer) as s:
        pk1 = jobs.enqueue(s, a, 1)
        assert jobs.enqueue(s, a, 3) == pk1
        assert jobs.enqueue(s, a, 2) == pk1  # never goes back
        jobs.enqueue(s, b, 1)
    assert _statuses(writer, a) == [("queued", 3)]
    assert _statuses(writer, b) == [("queued", 1)]


def test_one_running_job_per_study_and_supersede(db: Any) -> None:
    writer, (a, _, _) = db
    with write_session(writer) as s:
        jobs.enqueue(s, a, 1)
    with write_session(writer) as s:
        first = jobs.claim(s, "w1")
    assert first is not None and first.attempts == 1
    with write_session(writer) as s:
        jobs.enqueue(s, a, 2)  # new data while running: a second, queued job ...
    with write_session(writer) as s:
        assert jobs.claim(s, "w2") is None  # ... not claimable while the first runs
    with write_session(writer) as s:
        assert jobs.complete(s, first, revision=1)
    with write_session(writer) as s:
        second = jobs.claim(s, "w2")
    assert second is not None and second.requested_revision == 2
    with write_session(writer) as s:
        jobs.enqueue(s, a, 3)
    with write_session(writer) as s:
        assert jobs.complete(s, second, revision=3)  # it read revision 3: the queued job is redundant
    assert _statuses(writer, a) == [("done", 1), ("done", 2), ("superseded", 3)]


def test_fencing_lost_claim_cannot_complete(db: Any) -> None:
    writer, (a, _, _) = db
    with write_session(writer) as s:
        jobs.enqueue(s, a, 1)
    with write_session(writer) as s:
        job = jobs.claim(s, "w1")
    assert job is not None
    with write_session(writer) as s:  # no heartbeat for a long time
        s.execute(update(Job).values(heartbeat_at=utcnow() - timedelta(seconds=100)))
    with write_session(writer) as s:
        recovered = jobs.requeue_stale(s, stale_seconds=10, max_attempts=3)
    assert [(r[1], r[2]) for r in recovered] == [(a, "queued")]
    with write_session(writer) as s:
        assert not jobs.heartbeat(s, job)
        assert not jobs.complete(s, job, revision=1)
        assert jobs.fail(s, job, "boom", max_attempts=3, backoff_seconds=0) == "lost"
    with write_session(writer) as s:
        again = jobs.claim(s, "w2")
    assert again is not None and again.pk == job.pk and again.attempts == 2


def test_failures_retry_with_backoff_then_fail(db: Any) -> None:
    writer, (a, _, _) = db
    with write_session(writer) as s:
        jobs.enqueue(s, a, 1)
    for attempt in (1, 2, 3):
        with write_session(writer) as s:
            s.execute(update(Job).values(available_at=utcnow() - timedelta(seconds=1)))
        with write_session(writer) as s:
            job = jobs.claim(s, "w")
        assert job is not None and job.attempts == attempt
        with write_session(writer) as s:
            status = jobs.fail(s, job, "boom", max_attempts=3, backoff_seconds=60)
        assert status == ("failed" if attempt == 3 else "queued")
        with write_session(writer) as s:
            assert jobs.claim(s, "w") is None  # backoff: not available yet (or failed)
    assert _statuses(writer, a) == [("failed", 1)]


def test_stale_job_with_newer_queued_job_is_superseded(db: Any) -> None:
    writer, (a, _, _) = db
    with write_session(writer) as s:
        jobs.enqueue(s, a, 1)
    with write_session(writer) as s:
        assert jobs.claim(s, "dead") is not None
    with write_session(writer) as s:
        jobs.enqueue(s, a, 2)
        s.execute(update(Job).where(Job.status == "running").values(heartbeat_at=utcnow() - timedelta(seconds=99)))
    with write_session(writer) as s:
        jobs.requeue_stale(s, stale_seconds=10, max_attempts=3)
    assert _statuses(writer, a) == [("superseded", 1), ("queued", 2)]


@pytest.mark.postgres
def test_two_workers_never_claim_the_same_job(pg_schema: str) -> None:
    """Two threads claim concurrently on PostgreSQL (SKIP LOCKED): every job is claimed once and
    a study never has two running jobs."""
    settings = make_settings(pg_schema)
    engine = make_engine(pg_schema)
    run_migrations(engine)
    studies = [create_study(settings, f"P{i}", None) for i in range(8)]
    _, writer = make_sessionmaker(engine)
    claimed: dict[str, list[int]] = {"w1": [], "w2": []}
    errors: list[BaseException] = []
    stop = threading.Event()

    def producer() -> None:
        for rev in range(1, 16):
            for sid in studies:
                with write_session(writer) as s:
                    jobs.enqueue(s, sid, rev)
        stop.set()

    def worker(name: str) -> None:
        try:
            while True:
                with write_session(writer) as s:
                    job = jobs.claim(s, name)
                    if job is not None:
                        running = s.scalars(select(Job).where(Job.study_id == job.study_id,
                                                              Job.status == "running")).all()
                        assert [j.pk for j in running] == [job.pk]
                if job is None:
                    if stop.is_set():
                        with write_session(writer) as s:
                            if s.scalar(select(Job.pk).where(Job.status == "queued").limit(1)) is None:
                                return
                    continue
                claimed[name].append(job.pk)
                with write_session(writer) as s:
                    assert jobs.complete(s, job, job.requested_revision)
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=producer)] + [threading.Thread(target=worker, args=(n,)) for n in claimed]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    engine.dispose()
    assert not errors, errors
    all_claims = claimed["w1"] + claimed["w2"]
    assert len(all_claims) == len(set(all_claims)) > len(studies)
    assert claimed["w1"] and claimed["w2"]


def test_claim_by_kind(env: Env) -> None:
    """A worker lane claims only its kinds; the per-study rule (a diagnosis waits for its study's
    re-identification) still holds."""
    with write_session(env.app.state.write_sessions) as s:
        jobs.enqueue(s, env.study, 1)  # study A: a re-identification
        jobs.enqueue(s, env.other_study, 1, kind=jobs.DIAGNOSE)  # study B: a diagnosis only
        jobs.enqueue(s, env.study, 1, kind=jobs.DIAGNOSE)  # A's diagnosis waits for A's re-identification
    with write_session(env.app.state.write_sessions) as s:
        d = jobs.claim(s, "d", kinds=(jobs.DIAGNOSE,))
        assert d is not None and (d.kind, d.study_id) == ("diagnose", env.other_study)
    with write_session(env.app.state.write_sessions) as s:
        assert jobs.claim(s, "d", kinds=(jobs.DIAGNOSE,)) is None  # A's waits
        r = jobs.claim(s, "r", kinds=(jobs.REIDENTIFY,))
        assert r is not None and (r.kind, r.study_id) == ("reidentify", env.study)
    with write_session(env.app.state.write_sessions) as s:
        assert jobs.claim(s, "r", kinds=(jobs.REIDENTIFY,)) is None


def test_work_available_is_a_read_only_look(env: Env) -> None:
    """Workers look (a read session, no write lock) before they claim or recover."""
    from service.db import read_session

    def look(kinds: tuple[str, ...] | None = None) -> tuple[bool, bool]:
        with read_session(env.app.state.read_sessions) as s:
            return jobs.work_available(s, stale_seconds=60.0, kinds=kinds)

    assert look() == (False, False)
    with write_session(env.app.state.write_sessions) as s:
        jobs.enqueue(s, env.study, 1, kind=jobs.DIAGNOSE)
    assert look() == (True, False) and look((jobs.REIDENTIFY,)) == (False, False)
    with write_session(env.app.state.write_sessions) as s:
        job = jobs.claim(s, "w")
        assert job is not None
        s.execute(update(Job).where(Job.pk == job.pk).values(heartbeat_at=utcnow() - timedelta(seconds=120)))
    assert look() == (False, True)
