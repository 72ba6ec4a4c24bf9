"""Change notification for long-polls and server-sent events.

A long-poll (``GET /estimate?min_revision=R&wait=S``, ``GET /diagnostics?wait=S``,
``GET /dashboard/events``) re-reads the store when something of its study changed, not on a
timer. :class:`ChangeFeed` is the in-process signal: whatever commits a change — the in-process
worker storing an estimate, an ingest commit, a model change — calls :meth:`ChangeFeed.notify`
(thread-safe, from any thread) and every waiter of that study wakes at once.

Other processes reach it through the database: on PostgreSQL a writer issues
``NOTIFY igbt_changes, '<study id>'`` inside its transaction (delivered on commit) and
:class:`PgListener`, a thread with one ``LISTEN`` connection, forwards it to the feed. On SQLite
(one host, no notification channel) a change made by a separate ``igbt worker`` process is seen
by the poll interval the waiters keep as a fallback (``long_poll_interval_seconds``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading

from sqlalchemy import text
from sqlalchemy.orm import Session

log = logging.getLogger("igbt.changes")

__all__ = ["ChangeFeed", "PgListener", "CHANNEL", "notify_in_transaction"]

CHANNEL = "igbt_changes"


class ChangeFeed:
    """Per-study change counters with asyncio waiters, notified from any thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._versions: dict[str, int] = {}
        self._waiters: dict[str, set[tuple[asyncio.AbstractEventLoop, asyncio.Event]]] = {}

    def notify_waiting(self) -> None:
        """Notify every study that has a waiter now (after a gap in which changes may have been missed)."""
        with self._lock:
            studies = list(self._waiters)
        for study in studies:
            self.notify(study)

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

    async def wait(self, study_id: str, since: int, timeout: float) -> int:
        """Wait until the study's version exceeds ``since`` or ``timeout`` seconds pass; returns
        the version now. Call :meth:`version` *before* reading the store, pass it as ``since``:
        a change committed in between is then never missed."""
        loop = asyncio.get_running_loop()
        event = asyncio.Event()
        key = (loop, event)
        with self._lock:
            if self._versions.get(study_id, 0) > since:
                return self._versions[study_id]
            self._waiters.setdefault(study_id, set()).add(key)
        try:
            await asyncio.wait_for(event.wait(), timeout=max(timeout, 0.0))
        except TimeoutError:
            pass
        finally:
            with self._lock:
                waiters = self._waiters.get(study_id)
                if waiters is not None:
                    waiters.discard(key)
                    if not waiters:
                        del self._waiters[study_id]
        return self.version(study_id)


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
