"""Group commit for measurement ingest: many requests, one durable commit.

Each ``POST …/measurements`` hands its work (a function of a session) to the committer of its
database and waits. The committer thread takes everything queued, runs each item inside its own
SAVEPOINT of one write transaction (an item that fails — a 4xx — is rolled back alone and its
error returned to its request), then commits once: one fsync acknowledges the whole group.
Nothing is acknowledged before that commit, so a 202 still means the data are durable.

The app owns one committer (``app.state.committer``, made by ``create_app``, closed on shutdown).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, TypeVar

from sqlalchemy.orm import Session, sessionmaker

from .db import write_session

__all__ = ["GroupCommitter"]

T = TypeVar("T")
MAX_GROUP = 128
Queue = queue.SimpleQueue[tuple[Callable[[Session], Any], Future[Any]] | None]  # None: stop


class GroupCommitter:
    """A daemon thread committing queued work items in groups (one transaction per group);
    started on the first submit after construction or :meth:`close`."""

    def __init__(self, writer: sessionmaker[Session]) -> None:
        self.writer = writer
        self._queue: Queue = queue.SimpleQueue()  # of the running thread
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.groups = 0
        self.items = 0

    def submit(self, work: Callable[[Session], T], timeout: float = 60.0) -> T:
        """Run ``work(session)`` in the next group; returns its result once committed."""
        fut: Future[T] = Future()
        with self._lock:
            if self._thread is None:
                self._queue = queue.SimpleQueue()
                self._thread = threading.Thread(target=self._run, args=(self._queue,), name="igbt-group-commit",
                                                daemon=True)
                self._thread.start()
            self._queue.put((work, fut))
        return fut.result(timeout=timeout)

    def close(self, timeout: float = 10.0) -> None:
        """Commit what is queued, then end the thread (a later submit starts a new one)."""
        with self._lock:
            thread, self._thread = self._thread, None
            if thread is not None:
                self._queue.put(None)
        if thread is not None:
            thread.join(timeout)

    def _run(self, items: Queue) -> None:
        while (first := items.get()) is not None:
            batch = [first]
            closing = False
            while len(batch) < MAX_GROUP:
                try:
                    item = items.get_nowait()
                except queue.Empty:
                    break
                if item is None:
                    closing = True
                    break
                batch.append(item)
            self._commit(batch)
            if closing:
                return

    def _commit(self, batch: list[tuple[Callable[[Session], Any], Future[Any]]]) -> None:
        results: list[tuple[bool, Any]] = []
        try:
            with write_session(self.writer) as session:
                for work, _ in batch:
                    try:
                        with session.begin_nested():
                            results.append((True, work(session)))
                    except Exception as exc:  # the item's own error (e.g. a 4xx): only it is rolled back
                        results.append((False, exc))
        except Exception as exc:  # the commit itself failed: nothing of the group is stored
            for _, fut in batch:
                fut.set_exception(exc)
            return
        self.groups += 1
        self.items += len(batch)
        for (_, fut), (ok, value) in zip(batch, results, strict=True):
            if ok:
                fut.set_result(value)
            else:
                fut.set_exception(value)
