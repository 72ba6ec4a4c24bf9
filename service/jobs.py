"""The job queue, stored in the database.

A job asks "re-identify study S" (kind ``reidentify``) or "diagnose the latest estimate of study S"
(kind ``diagnose``, :mod:`igbt_core.discovery.improve`). At most one job per study and kind is *queued* (a
partial unique index); new data update the queued job's ``requested_revision`` instead of adding
another (coalescing), and a job reads the newest revision (estimate) when it starts. A study never
runs two jobs of the same kind at once, and a diagnose job is claimable only while no
re-identification of its study is queued or running (re-identification has priority, and a
diagnosis always reads the freshest estimate). Claims carry a random token (fencing): a worker
whose claim was taken away cannot complete the job. Running jobs heartbeat; a claim without
heartbeat for ``stale_seconds`` is re-queued (or fails after ``max_attempts``). Claims are fair
across studies: the study served least recently goes first (then the oldest job).

States: queued → running → done | failed | superseded (a newer queued job covers it).
"""

from __future__ import annotations

import secrets
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import and_, exists, func, or_, select, text, true, update
from sqlalchemy.orm import Session, aliased

from .models import Job, Study, utcnow

__all__ = [
    "DESIGN", "DIAGNOSE", "KINDS", "REIDENTIFY", "ClaimedJob", "active_jobs", "claim", "complete", "completed_by",
    "enqueue", "fail",
    "heartbeat", "release", "requeue_stale", "set_started_revision",
]

REIDENTIFY = "reidentify"
DIAGNOSE = "diagnose"
DESIGN = "design"  # requested_revision: the pk of the newest queued design (service.designs)
KINDS = (REIDENTIFY, DIAGNOSE, DESIGN)


@dataclass(frozen=True)
class ClaimedJob:
    pk: int
    study_id: str
    token: str
    attempts: int
    requested_revision: int
    kind: str = REIDENTIFY


def enqueue(session: Session, study_id: str, revision: int, kind: str = REIDENTIFY) -> int:
    """Ask for a job of ``kind`` for ``study_id`` at ``revision`` (coalesced per study and kind);
    returns the job pk. For ``diagnose`` the revision is that of the estimate to diagnose.

    Call inside the transaction that holds the study lock (see ``store.lock_study``).
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}")
    job = session.scalars(
        select(Job).where(Job.study_id == study_id, Job.kind == kind, Job.status == "queued").with_for_update()
    ).first()
    if job is not None:
        job.requested_revision = max(job.requested_revision, revision)
        session.flush()
        return job.pk
    job = Job(study_id=study_id, kind=kind, status="queued", requested_revision=revision, attempts=0,
              available_at=utcnow())
    session.add(job)
    session.flush()
    return job.pk


def active_jobs(session: Session, study_id: str, kind: str) -> list[Job]:
    """The queued and running jobs of ``kind`` for the study (at most one of each)."""
    return list(session.scalars(
        select(Job).where(Job.study_id == study_id, Job.kind == kind, Job.status.in_(("queued", "running")))
        .order_by(Job.pk)
    ).all())


def _claimable(now: datetime, kinds: Sequence[str] | None = None):  # type: ignore[no-untyped-def]
    """Due, and its study runs no job of its kind: the study served least recently first (the last
    start of a job of that kind, never-served studies before all), then the oldest. Round robin
    across studies: one that keeps posting cannot keep the worker while another waits."""
    running = aliased(Job)
    reid = aliased(Job)
    served = aliased(Job)
    last_served = (select(func.max(served.started_at))
                   .where(served.study_id == Job.study_id, served.kind == Job.kind, served.pk != Job.pk)
                   .correlate(Job).scalar_subquery())
    return (
        select(Job.pk)
        .where(Job.status == "queued", Job.available_at <= now,
               Job.kind.in_(tuple(kinds)) if kinds else true(),
               ~exists().where(and_(running.study_id == Job.study_id, running.kind == Job.kind,
                                    running.status == "running")),
               or_(Job.kind == REIDENTIFY,
                   ~exists().where(and_(reid.study_id == Job.study_id, reid.kind == REIDENTIFY,
                                        reid.status.in_(("queued", "running"))))))
        .order_by(last_served.nulls_first(), Job.available_at, Job.pk)
        .limit(1)
    )


def claim(session: Session, worker_id: str, *, now: datetime | None = None,
          kinds: Sequence[str] | None = None) -> ClaimedJob | None:
    """Claim an available job (of ``kinds``, default any) whose study runs no job of its kind (and,
    for ``diagnose``, has no re-identification queued or running): of the study served least
    recently, then the oldest; ``None`` if there is none.

    PostgreSQL: ``SELECT … FOR UPDATE SKIP LOCKED``; SQLite: one atomic ``UPDATE … WHERE
    status='queued'`` inside the ``BEGIN IMMEDIATE`` transaction.
    """
    now = now or utcnow()
    token = secrets.token_hex(16)
    values = dict(status="running", claimed_by=worker_id[:128], claim_token=token, heartbeat_at=now,
                  started_at=now, attempts=Job.attempts + 1, error=None)
    if session.get_bind().dialect.name == "postgresql":
        pk = session.scalar(_claimable(now, kinds).with_for_update(skip_locked=True, of=Job))
        if pk is None:
            return None
        session.execute(update(Job).where(Job.pk == pk).values(**values))
    else:
        sub = _claimable(now, kinds).scalar_subquery()
        pk = session.scalar(
            update(Job).where(Job.pk == sub, Job.status == "queued").values(**values).returning(Job.pk)
        )
        if pk is None:
            return None
    row = session.execute(
        select(Job.study_id, Job.attempts, Job.requested_revision, Job.kind).where(Job.pk == pk)).one()
    return ClaimedJob(pk=int(pk), study_id=row[0], token=token, attempts=int(row[1]), requested_revision=int(row[2]),
                      kind=str(row[3]))


def heartbeat(session: Session, job: ClaimedJob, *, now: datetime | None = None) -> bool:
    """Extend the claim; ``False`` when it was lost (re-queued, or taken by someone else).

    A claim that our own compute already completed (``done`` under our token: the compute process
    commits the result before its answer reaches the worker) is not lost: ``True``."""
    res = session.execute(
        update(Job).where(Job.pk == job.pk, Job.claim_token == job.token, Job.status == "running")
        .values(heartbeat_at=now or utcnow())
    )
    if res.rowcount:  # type: ignore[attr-defined]
        return True
    return completed_by(session, job)


def completed_by(session: Session, job: ClaimedJob) -> bool:
    """Did ``job``'s own claim complete it (status ``done``, claim token still ours)?"""
    return session.scalar(
        select(Job.pk).where(Job.pk == job.pk, Job.claim_token == job.token, Job.status == "done")
    ) is not None


def set_started_revision(session: Session, job: ClaimedJob, revision: int) -> None:
    session.execute(update(Job).where(Job.pk == job.pk).values(started_revision=revision))


def complete(session: Session, job: ClaimedJob, revision: int) -> bool:
    """Mark done (fenced by the claim token). A queued job of the same kind that asks for nothing
    newer than ``revision`` is superseded. ``False``: the claim was lost — roll back the caller's writes."""
    now = utcnow()
    res = session.execute(
        update(Job).where(Job.pk == job.pk, Job.claim_token == job.token, Job.status == "running")
        .values(status="done", finished_at=now, started_revision=revision)
    )
    if not res.rowcount:  # type: ignore[attr-defined]
        return False
    session.execute(
        update(Job).where(Job.study_id == job.study_id, Job.kind == job.kind, Job.status == "queued",
                          Job.requested_revision <= revision)
        .values(status="superseded", finished_at=now)
    )
    return True


def _queued_exists(session: Session, study_id: str, kind: str, other_than: int) -> bool:
    return session.scalar(
        select(Job.pk).where(Job.study_id == study_id, Job.kind == kind, Job.status == "queued",
                             Job.pk != other_than).limit(1)
    ) is not None


def _retry_or_fail(session: Session, pk: int, study_id: str, kind: str, attempts: int, error: str, *,
                   max_attempts: int, backoff_seconds: float) -> str:
    now = utcnow()
    values: dict[str, Any]
    if attempts >= max_attempts:
        status, values = "failed", {"finished_at": now}
    elif _queued_exists(session, study_id, kind, pk):
        status, values = "superseded", {"finished_at": now}
    else:
        delay = backoff_seconds * 2 ** max(attempts - 1, 0)
        status, values = "queued", {"available_at": now + timedelta(seconds=delay), "claimed_by": None,
                                    "claim_token": None, "heartbeat_at": None}
    session.execute(update(Job).where(Job.pk == pk).values(status=status, error=error[:4000], **values))
    return status


def fail(session: Session, job: ClaimedJob, error: str, *, max_attempts: int, backoff_seconds: float) -> str:
    """A run failed: re-queue with exponential backoff, or ``failed`` after ``max_attempts``.
    Returns the new status (``lost`` if the claim was no longer ours)."""
    _lock_study(session, job.study_id)
    owned = session.scalar(
        select(Job.pk).where(Job.pk == job.pk, Job.claim_token == job.token, Job.status == "running").with_for_update()
    )
    if owned is None:
        return "lost"
    return _retry_or_fail(session, job.pk, job.study_id, job.kind, job.attempts, error, max_attempts=max_attempts,
                          backoff_seconds=backoff_seconds)


def release(session: Session, job: ClaimedJob) -> str:
    """Give a claim back without counting the attempt (worker shutting down)."""
    _lock_study(session, job.study_id)
    owned = session.scalar(
        select(Job.pk).where(Job.pk == job.pk, Job.claim_token == job.token, Job.status == "running").with_for_update()
    )
    if owned is None:
        return "lost"
    if _queued_exists(session, job.study_id, job.kind, job.pk):
        session.execute(update(Job).where(Job.pk == job.pk).values(status="superseded", finished_at=utcnow()))
        return "superseded"
    session.execute(update(Job).where(Job.pk == job.pk).values(
        status="queued", attempts=Job.attempts - 1, claimed_by=None, claim_token=None, heartbeat_at=None))
    return "queued"


def work_available(session: Session, *, stale_seconds: float, kinds: Sequence[str] | None = None,
                   now: datetime | None = None) -> tuple[bool, bool]:
    """A read-only look (no write lock): (is a job of ``kinds`` queued and due, is any claim
    stale?). Workers check this before opening a write transaction to claim or recover."""
    now = now or utcnow()
    queued = select(Job.pk).where(Job.status == "queued", Job.available_at <= now)
    if kinds:
        queued = queued.where(Job.kind.in_(tuple(kinds)))
    stale = select(Job.pk).where(Job.status == "running", Job.heartbeat_at < now - timedelta(seconds=stale_seconds))
    return (session.execute(queued.limit(1)).first() is not None,
            session.execute(stale.limit(1)).first() is not None)


def requeue_stale(session: Session, *, stale_seconds: float, max_attempts: int,
                  now: datetime | None = None) -> list[tuple[int, str, str, int | None, str]]:
    """Recover claims whose heartbeat is older than ``stale_seconds`` (a crashed worker).

    Returns ``(job pk, study id, new status, revision, kind)`` for each recovered job.
    """
    cutoff = (now or utcnow()) - timedelta(seconds=stale_seconds)
    stale = (Job.status == "running", Job.heartbeat_at < cutoff)
    out: list[tuple[int, str, str, int | None, str]] = []
    for pk, study_id in session.execute(select(Job.pk, Job.study_id).where(*stale)).all():
        _lock_study(session, study_id)  # lock order everywhere: study, then its jobs
        row = session.execute(
            select(Job.attempts, Job.started_revision, Job.requested_revision, Job.kind).where(Job.pk == pk, *stale)
            .with_for_update()
        ).first()
        if row is None:
            continue
        attempts, started, requested, kind = row
        status = _retry_or_fail(session, pk, study_id, kind, attempts, "worker lost (no heartbeat)",
                                max_attempts=max_attempts, backoff_seconds=0.0)
        out.append((int(pk), study_id, status, started if started is not None else requested, str(kind)))
    return out


def _lock_study(session: Session, study_id: str) -> None:
    session.execute(select(Study.id).where(Study.id == study_id).with_for_update(key_share=True))


def lock_timeout(session: Session, seconds: float) -> None:
    """PostgreSQL: do not wait longer than ``seconds`` for a row lock in this transaction."""
    if session.get_bind().dialect.name == "postgresql":
        session.execute(text(f"SET LOCAL lock_timeout = '{int(seconds * 1000)}ms'"))
