"""Change notification for long-polls and server-sent events.

A long-poll (``GET /estimate?min_revision=R&wait=S``, ``GET /diagnostics?wait=S``,
``GET /dashboard/events``) re-reads the store when something of its study changed, not on a
timer. :class:`ChangeFeed` is the in-process signal: whatever commits a change — the in-process
worker storing an estimate, an ingest commit, a model change — calls :meth:`ChangeFeed.notify`
(thread-safe, from any thread) and every waiter of that study wakes at once.

Other processes reach it through the database: on PostgreSQL a writer issues
``NOTIFY igbt_changes, '<study id>'`` inside its transaction (delivered on commit) and
:class:`PgListener`, a thread with one ``LISTEN`` connection, forwards it to the feed. On SQLite
(one host, no notification channel) :class:`SqliteWatcher`, one thread for the whole app, checks
``PRAGMA data_version`` every ``long_poll_interval_seconds`` and, when another connection has
committed, compares a few small per-study counters (:func:`study_fingerprints`) of the studies
that have waiters and notifies those that changed: a change made by a separate ``igbt worker``
process wakes its waiters too.

A waiter does no work until it is woken: it sleeps on the feed (and on the client going away,
:class:`DisconnectWatch`) until its deadline. Waiters of one study woken by the same change read
the store once between them (:class:`SingleFlight`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import Awaitable, Callable, Hashable, Iterable
from typing import Any, TypeVar

from sqlalchemy import Engine, func, select, text
from sqlalchemy.orm import Session, sessionmaker

from .models import DesignRow, DiagnosticsRow, Estimate, Job, ModelVersion, Study

log = logging.getLogger("igbt.changes")

__all__ = ["CHANNEL", "ChangeFeed", "DisconnectWatch", "PgListener", "SingleFlight", "SqliteWatcher",
           "notify_in_transaction", "study_fingerprints"]

CHANNEL = "igbt_changes"
T = TypeVar("T")


class ChangeFeed:
    """Per-study change counters with asyncio waiters, notified from any thread.

    ``fallback_interval``: while nothing forwards other processes' changes (no :class:`PgListener`
    or :class:`SqliteWatcher` runs, e.g. an app served without its lifespan), a wait lasts at most
    this long and waiters re-read the store after it; ``None`` (the app's lifespan sets it once a
    listener or watcher runs): a wait lasts until a change, its timeout or ``until``."""

    def __init__(self, fallback_interval: float | None = None) -> None:
        self.fallback_interval = fallback_interval
        self._lock = threading.Lock()
        self._versions: dict[str, int] = {}
        self._waiters: dict[str, set[tuple[asyncio.AbstractEventLoop, asyncio.Event]]] = {}

    def notify_waiting(self) -> None:
        """Notify every study that has a waiter now (after a gap in which changes may have been missed)."""
        with self._lock:
            studies = list(self._waiters)
        for study in studies:
            self.notify(study)

    def waiting(self) -> list[str]:
        """The studies that have a waiter now."""
        with self._lock:
            return list(self._waiters)

    def version(self, study_id: str) -> int:
        with self._lock:
            return self._versions.get(study_id, 0)

    def notify(self, study_id: str) -> None:
        with self._lock:
            self._versions[study_id] = self._versions.get(study_id, 0) + 1
            waiters = list(self._waiters.get(study_id, ()))
        for loop, event in waiters:
            with contextlib.suppress(RuntimeError):  # that loop is closed: its waiter is gone
                loop.call_soon_threadsafe(event.set)

    async def wait(self, study_id: str, since: int, timeout: float, *, until: asyncio.Event | None = None) -> int:
        """Wait until the study's version exceeds ``since``, ``timeout`` seconds pass or ``until``
        (e.g. :attr:`DisconnectWatch.gone`) is set; returns the version now. Call :meth:`version`
        *before* reading the store, pass it as ``since``: a change committed in between is then
        never missed."""
        if self.fallback_interval is not None:
            timeout = min(timeout, self.fallback_interval)
        loop = asyncio.get_running_loop()
        event = asyncio.Event()
        key = (loop, event)
        with self._lock:
            if self._versions.get(study_id, 0) > since:
                return self._versions[study_id]
            self._waiters.setdefault(study_id, set()).add(key)
        try:
            if until is None:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(event.wait(), timeout=max(timeout, 0.0))
            else:
                waits = {asyncio.ensure_future(event.wait()), asyncio.ensure_future(until.wait())}
                _, pending = await asyncio.wait(waits, timeout=max(timeout, 0.0), return_when=asyncio.FIRST_COMPLETED)
                for task in pending:
                    task.cancel()
        finally:
            with self._lock:
                waiters = self._waiters.get(study_id)
                if waiters is not None:
                    waiters.discard(key)
                    if not waiters:
                        del self._waiters[study_id]
        return self.version(study_id)


class DisconnectWatch:
    """Sets :attr:`gone` when the client of this request disconnects (reads the ASGI ``receive``
    channel, which after the request body only yields ``http.disconnect``). Use as an async
    context manager around the waiting; nothing else may read ``receive`` meanwhile."""

    def __init__(self, receive: Callable[[], Awaitable[Any]]) -> None:
        self.gone = asyncio.Event()
        self._receive = receive
        self._task: asyncio.Task[None] | None = None

    async def _watch(self) -> None:
        while True:
            message = await self._receive()
            if message.get("type") == "http.disconnect":
                self.gone.set()
                return

    async def __aenter__(self) -> DisconnectWatch:
        self._task = asyncio.create_task(self._watch())
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task


class SingleFlight:
    """Concurrent calls with one key share one run of a blocking function (in a worker thread):
    the waiters woken by one change read the store once. Nothing is kept once the run ends."""

    def __init__(self) -> None:
        self._running: dict[Hashable, asyncio.Future[Any]] = {}

    async def run(self, key: Hashable, fn: Callable[..., T], *args: Any) -> T:
        from starlette.concurrency import run_in_threadpool

        future = self._running.get(key)
        if future is None:
            future = asyncio.ensure_future(run_in_threadpool(fn, *args))
            self._running[key] = future
            future.add_done_callback(lambda _f: self._running.pop(key, None))
        return await asyncio.shield(future)  # type: ignore[no-any-return]


def study_fingerprints(session: Session, study_ids: Iterable[str]) -> dict[str, tuple[Any, ...]]:
    """Small counters per study that change whenever anything a waiter follows changes: data
    revision, model version and versions, estimates, the newest jobs (status, attempts), diagnoses
    and designs. A few indexed aggregate queries per study."""
    out: dict[str, tuple[Any, ...]] = {}
    for study_id in study_ids:
        study = session.execute(select(Study.revision, Study.model_version).where(Study.id == study_id)).first()
        if study is None:
            continue
        parts: list[Any] = [tuple(study)]
        for model in (Estimate, DiagnosticsRow):
            parts.append(tuple(session.execute(select(func.count(), func.max(model.pk), func.max(model.created_at))
                                               .where(model.study_id == study_id)).one()))
        parts.append(tuple(session.execute(
            select(func.count(), func.max(DesignRow.pk), func.count(DesignRow.finished_at),
                   func.count(DesignRow.applied_to)).where(DesignRow.study_id == study_id)).one()))
        parts.append(session.execute(select(func.count()).select_from(ModelVersion)
                                     .where(ModelVersion.study_id == study_id)).scalar())
        parts.append(tuple(tuple(r) for r in session.execute(
            select(Job.pk, Job.status, Job.attempts).where(Job.study_id == study_id)
            .order_by(Job.pk.desc()).limit(4)).all()))
        out[study_id] = tuple(parts)
    return out


class SqliteWatcher:
    """On SQLite, wakes the waiters of a study that another process changed (a separate ``igbt
    worker``): a daemon thread checks ``PRAGMA data_version`` (changes when another connection
    commits) every ``interval`` seconds and, only then, the :func:`study_fingerprints` of the
    studies with waiters; it notifies those whose fingerprint changed. Idle cost: one pragma per
    interval, however many requests wait."""

    def __init__(self, engine: Engine, sessions: sessionmaker[Session], feed: ChangeFeed, interval: float) -> None:
        self._engine = engine
        self._sessions = sessions
        self._feed = feed
        self._interval = interval
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="igbt-sqlite-watch", daemon=True)
        self._seen: dict[str, tuple[Any, ...]] = {}

    def start(self) -> SqliteWatcher:
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout)

    def check(self, studies: list[str]) -> list[str]:
        """Fingerprint ``studies``; the ones that changed since they were last seen (a study seen
        for the first time counts as changed: it may have changed before it was first seen)."""
        with self._sessions() as session:
            try:
                now = study_fingerprints(session, studies)
            finally:
                session.rollback()
        changed = [s for s, fp in now.items() if self._seen.get(s) != fp]
        self._seen.update(now)
        if len(self._seen) > 10_000:  # forget studies nobody waits for
            self._seen = {s: self._seen[s] for s in studies if s in self._seen}
        return changed

    def _run(self) -> None:
        import sqlite3

        version: int | None = None
        previous: set[str] = set()
        database = self._engine.url.database or ""
        try:
            conn = sqlite3.connect(database, timeout=5.0, check_same_thread=False)
        except sqlite3.Error as exc:
            log.warning("sqlite change watch not started", extra={"error": str(exc)})
            return
        try:
            while not self._stop.wait(self._interval):
                try:
                    studies = self._feed.waiting()
                    now = int(conn.execute("PRAGMA data_version").fetchone()[0])
                    # another connection committed: every waiting study; else only studies that began waiting
                    todo = studies if now != version else [s for s in studies if s not in previous]
                    version, previous = now, set(studies)
                    if todo:
                        for study_id in self.check(todo):
                            self._feed.notify(study_id)
                except Exception as exc:  # noqa: BLE001 - keep watching; the waiters' deadlines still hold
                    log.warning("sqlite change watch failed", extra={"error": str(exc)})
        finally:
            conn.close()


def notify_in_transaction(session: Session, study_id: str) -> None:
    """On PostgreSQL, queue ``NOTIFY igbt_changes`` in this transaction (sent on commit, dropped
    on rollback); a no-op on SQLite."""
    bind = session.get_bind()
    if bind.dialect.name == "postgresql":
        session.execute(text("SELECT pg_notify(:channel, :study)"), {"channel": CHANNEL, "study": study_id})


class PgListener:
    """A daemon thread that ``LISTEN``\\ s on PostgreSQL and forwards notifications to a feed.

    On a lost connection it reconnects after a second and notifies every study once (a change may
    have been missed meanwhile; the waiters re-read the store, which is cheap)."""

    def __init__(self, database_url: str, feed: ChangeFeed) -> None:
        from sqlalchemy.engine import make_url

        url = make_url(database_url)
        self._conninfo = url.set(drivername="postgresql").render_as_string(hide_password=False)
        self._feed = feed
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="igbt-pg-listen", daemon=True)
        self.ready = threading.Event()

    def start(self) -> PgListener:
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout)

    def _run(self) -> None:
        import psycopg

        while not self._stop.is_set():
            try:
                with psycopg.connect(self._conninfo, autocommit=True) as conn:
                    conn.execute(f"LISTEN {CHANNEL}")
                    self.ready.set()
                    while not self._stop.is_set():
                        for note in conn.notifies(timeout=0.5):
                            self._feed.notify(note.payload)
            except Exception as exc:  # noqa: BLE001 - keep listening; waiters fall back to polling
                self.ready.clear()
                log.warning("postgres LISTEN connection lost; reconnecting", extra={"error": str(exc)})
                self._stop.wait(1.0)
                self._feed.notify_waiting()
