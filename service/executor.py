"""Where compute runs: :class:`ComputeExecutor`, one child process (default) or one thread, and the
:class:`ComputeContext` of resources it owns there (database sessions, the Dask client).

The child process keeps its context as a local variable of its serving loop and hands it to each
task (``fn(context, *args)``); nothing lives in module globals. A crash of the child fails its
pending futures with ``BrokenProcessPool``; the next submit starts a new child.

The child dies with its parent: on Linux the kernel kills it (``PR_SET_PDEATHSIG``, armed right
after start; the children are started from one thread that lives as long as the process, because
the signal follows the thread that started the child), and everywhere a watchdog thread in the
child ends it once its parent pid is gone. An exception raised in the child comes back with its
traceback as its ``__cause__`` (:class:`RemoteTracebackError`): for the log, never for a client.
"""

from __future__ import annotations

import atexit
import ctypes
import functools
import itertools
import logging
import multiprocessing
import os
import pickle
import queue
import signal
import sys
import threading
import time
import traceback
import weakref
from collections.abc import Callable
from concurrent.futures import Future, InvalidStateError, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from .db import make_engine, make_sessionmaker

__all__ = ["ComputeContext", "ComputeExecutor", "ContextSpec", "RemoteTracebackError", "rss_mb"]

log = logging.getLogger("igbt.compute")

Sessions = tuple[sessionmaker[Session], sessionmaker[Session]]


class ComputeContext:
    """The resources of one place where compute runs: (read, write) session factories (given, or
    made on first use from ``database_url``) and the ``distributed.Client`` of ``dask_scheduler``
    (made on first use; ``None`` without a scheduler)."""

    def __init__(self, database_url: str | None = None, dask_scheduler: str | None = None, *,
                 sessions: Sessions | None = None) -> None:
        self.database_url = database_url
        self.dask_scheduler = dask_scheduler
        self._sessions = sessions
        self._own_engine: Any = None
        self._client: Any = None
        self._lock = threading.Lock()

    @property
    def sessions(self) -> Sessions:
        with self._lock:
            if self._sessions is None:
                if self.database_url is None:
                    raise RuntimeError("this compute context has no database")
                self._own_engine = make_engine(self.database_url)
                self._sessions = make_sessionmaker(self._own_engine)
            return self._sessions

    @property
    def distributed(self) -> Any:
        """The Dask client to screen on, or ``None`` (simulate in this process)."""
        with self._lock:
            if self._client is None and self.dask_scheduler:
                from igbt_core.engine import dask_client

                self._client = dask_client(self.dask_scheduler)
            return self._client

    def close(self) -> None:
        with self._lock:
            client, self._client = self._client, None
            engine, self._own_engine = self._own_engine, None
        if client is not None:
            cluster = getattr(client, "cluster", None)
            client.close()
            if cluster is not None:
                cluster.close()
        if engine is not None:
            engine.dispose()


@dataclass(frozen=True)
class ContextSpec:
    """How a child process builds its :class:`ComputeContext` (picklable)."""

    database_url: str | None = None
    dask_scheduler: str | None = None

    def open(self) -> ComputeContext:
        return ComputeContext(self.database_url, self.dask_scheduler)


# ----------------------------------------------------------------------------- the child process
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_WATCHDOG_SECONDS = 0.5
_STOP = -1  # the task id that asks the child to exit
_GRACE_SECONDS = 5.0  # how long a clean stop waits for the child to end by itself


class RemoteTracebackError(Exception):
    """The traceback of an exception raised in the compute child (set as its ``__cause__``)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def _die_with_parent(parent_pid: int) -> None:
    """End this process when ``parent_pid`` (the process that started it) is gone: the kernel's
    parent-death signal on Linux, and a watchdog thread on the parent pid everywhere (the fallback,
    and for a parent that died before the signal was armed)."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # no libc prctl: the watchdog alone
            log.debug("prctl(PR_SET_PDEATHSIG) unavailable")
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent_pid,), name="igbt-compute-watchdog", daemon=True).start()


def _watch_parent(parent_pid: int) -> None:
    while os.getppid() == parent_pid:  # an orphan is re-parented (to init or a subreaper) at once
        time.sleep(_WATCHDOG_SECONDS)
    os._exit(1)


def _serve(conn: Connection, spec: ContextSpec, nice: int, parent_pid: int | None = None) -> None:
    """The child's loop: receive ``(task id, pickled (fn, args, with_context))``, run it, send back
    ``(task id, ok, pickled result or exception, traceback text)``; ends when the parent closes its
    end of the pipe (a clean stop) or goes away."""
    if parent_pid is not None:
        _die_with_parent(parent_pid)
    if nice > 0 and hasattr(os, "nice"):
        os.nice(nice)  # background compute yields the CPU to the request path
    context = spec.open()
    try:
        while True:
            try:
                task_id, blob = conn.recv()
            except (EOFError, OSError):
                return
            if task_id == _STOP:
                return
            conn.send((task_id, *_run_task(context, blob)))
    finally:
        context.close()
        conn.close()


def _run_task(context: ComputeContext, blob: bytes) -> tuple[bool, bytes, str | None]:
    detail = None
    try:
        fn, args, with_context = pickle.loads(blob)  # noqa: S301 - sent by our own parent process
        value = fn(context, *args) if with_context else fn(*args)
        ok = True
    except Exception as exc:  # noqa: BLE001 - every failure goes back to the caller
        value, ok, detail = exc, False, traceback.format_exc()
    try:
        return ok, pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL), detail
    except Exception as exc:  # noqa: BLE001 - an unpicklable result or exception
        error = RuntimeError(f"the compute result could not be sent back: {exc!r} ({value!r})")
        return False, pickle.dumps(error), detail or traceback.format_exc()


# ------------------------------------------------------------------------------ starting children
_spawn_queue: queue.SimpleQueue[tuple[Any, Future[None]]] = queue.SimpleQueue()
_spawner: threading.Thread | None = None
_spawner_lock = threading.Lock()


def _start(process: Any) -> None:
    """Start ``process`` from the one spawner thread (started on first use, alive as long as this
    process): Linux's parent-death signal fires when the *thread* that started a child ends, and
    the threads that submit compute (request threads, lanes) may come and go."""
    global _spawner
    with _spawner_lock:
        if _spawner is None or not _spawner.is_alive():
            _spawner = threading.Thread(target=_spawn_loop, name="igbt-compute-spawner", daemon=True)
            _spawner.start()
    done: Future[None] = Future()
    _spawn_queue.put((process, done))
    done.result()


def _spawn_loop() -> None:
    while True:
        process, done = _spawn_queue.get()
        try:
            process.start()
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            done.set_exception(exc)
        else:
            done.set_result(None)


class _Child:
    """One child process and the two threads that feed it tasks and collect its answers."""

    def __init__(self, spec: ContextSpec, nice: int) -> None:
        mp = multiprocessing.get_context("spawn")
        self._conn, child_end = mp.Pipe()
        # not a daemon: the compute may start processes of its own (a Dask LocalCluster, a pool);
        # stopped at interpreter exit (below), and it ends by itself when this process dies
        self.process = mp.Process(target=_serve, args=(child_end, spec, nice, os.getpid()), name="igbt-compute")
        _start(self.process)
        child_end.close()
        self._at_exit = functools.partial(_stop_at_exit, weakref.ref(self))
        atexit.register(self._at_exit)
        self._ids = itertools.count()
        self._pending: dict[int, Future[Any]] = {}
        self._lock = threading.Lock()
        self._broken: str | None = None
        self._outbox: queue.SimpleQueue[tuple[int, bytes] | None] = queue.SimpleQueue()
        self._sender = threading.Thread(target=self._send_loop, name="igbt-compute-send", daemon=True)
        self._receiver = threading.Thread(target=self._receive_loop, name="igbt-compute-receive", daemon=True)
        self._sender.start()
        self._receiver.start()

    def submit(self, fn: Callable[..., Any], args: tuple[Any, ...], with_context: bool) -> Future[Any]:
        blob = pickle.dumps((fn, args, with_context), protocol=pickle.HIGHEST_PROTOCOL)
        fut: Future[Any] = Future()
        with self._lock:
            if self._broken is not None:
                raise BrokenProcessPool(self._broken)
            task_id = next(self._ids)
            self._pending[task_id] = fut
        self._outbox.put((task_id, blob))  # sent by a thread: a busy child never blocks the caller
        return fut

    def _send_loop(self) -> None:
        while (item := self._outbox.get()) is not None:
            try:
                self._conn.send(item)
            except (OSError, ValueError):
                self._fail_all("the compute process is gone")
                return

    def _receive_loop(self) -> None:
        while True:
            try:
                task_id, ok, blob, detail = self._conn.recv()
            except (EOFError, OSError):
                break
            with self._lock:
                fut = self._pending.pop(task_id, None)
            if fut is None:
                continue
            try:
                value = pickle.loads(blob)  # noqa: S301 - sent by our own child process
            except Exception as exc:  # noqa: BLE001
                ok, value = False, RuntimeError(f"the compute result could not be read: {exc!r}")
            if not ok and detail and isinstance(value, BaseException):
                value.__cause__ = RemoteTracebackError(detail)
            _resolve(fut, ok, value)
        self._fail_all("the compute process died")

    def _fail_all(self, reason: str) -> None:
        with self._lock:
            self._broken = self._broken or reason
            pending, self._pending = list(self._pending.values()), {}
        for fut in pending:
            _resolve(fut, False, BrokenProcessPool(reason))

    def stop(self, graceful: bool = False) -> None:
        """Stop the child; its end of the pipe closes, so the receiving thread ends. ``graceful``
        (at shutdown): the child is asked to exit, closes its context and ends by itself (its
        multiprocessing finalizers run, nothing is left to the resource tracker); it is killed
        if it has not after a few seconds (a task still running), and always without
        ``graceful`` (a crash, a timeout, a lost claim). The pipe is closed only after both
        threads are done with it (a descriptor closed under a reading thread could be reused by
        the next child's pipe)."""
        atexit.unregister(self._at_exit)
        self._fail_all("the compute process was stopped")
        if graceful and self.process.is_alive():
            self._outbox.put((_STOP, b""))
        self._outbox.put(None)
        if graceful:
            self.process.join(timeout=_GRACE_SECONDS)
        if self.process.is_alive():
            self.process.terminate()
        self.process.join(timeout=5)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(timeout=5)
        self._sender.join(timeout=5)
        self._receiver.join(timeout=5)
        if not (self._sender.is_alive() or self._receiver.is_alive()):
            self._conn.close()


def _stop_at_exit(ref: weakref.ref[_Child]) -> None:
    child = ref()
    if child is not None and child.process.is_alive():
        child.stop(graceful=True)


def rss_mb(pid: int) -> float | None:
    """The resident memory (MB) of process ``pid`` from ``/proc/<pid>/status``; ``None`` elsewhere."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


def _resolve(fut: Future[Any], ok: bool, value: Any) -> None:
    try:
        if ok:
            fut.set_result(value)
        else:
            fut.set_exception(value)
    except InvalidStateError:  # already resolved or cancelled
        pass


# ------------------------------------------------------------------------------------ executor
class ComputeExecutor:
    """Runs compute off the request and worker threads: in one child process (default, so numba
    never holds the API's GIL and a crash cannot take the service down) or in one thread.

    ``submit(fn, *args)`` runs ``fn(*args)``; ``submit_with_context(fn, *args)`` runs
    ``fn(context, *args)`` with the executor's :class:`ComputeContext` (in the child: one built
    there from ``database_url`` and ``dask_scheduler``; in a thread: one over ``sessions``)."""

    def __init__(self, isolation: str = "process", nice: int = 0, *, database_url: str | None = None,
                 dask_scheduler: str | None = None, sessions: Sessions | None = None) -> None:
        self.isolation = isolation
        self.nice = nice
        self._spec = ContextSpec(database_url, dask_scheduler)
        self._sessions = sessions
        self._lock = threading.Lock()
        self._child: _Child | None = None
        self._threads: ThreadPoolExecutor | None = None
        self._context: ComputeContext | None = None

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        return self._submit(fn, args, with_context=False)

    def submit_with_context(self, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        return self._submit(fn, args, with_context=True)

    def _submit(self, fn: Callable[..., Any], args: tuple[Any, ...], with_context: bool) -> Future[Any]:
        with self._lock:
            if self.isolation == "process":
                if self._child is None:
                    self._child = _Child(self._spec, self.nice)
                return self._child.submit(fn, args, with_context)
            if self._threads is None:
                self._threads = ThreadPoolExecutor(max_workers=1, thread_name_prefix="igbt-compute")
                self._context = ComputeContext(self._spec.database_url, self._spec.dask_scheduler,
                                               sessions=self._sessions)
            call_args = (self._context, *args) if with_context else args
            return self._threads.submit(fn, *call_args)

    def child_rss_mb(self) -> float | None:
        """The compute child's resident memory in MB (Linux ``/proc``); ``None``: no child, or unknown."""
        with self._lock:
            child = self._child
        pid = child.process.pid if child is not None else None
        return None if pid is None else rss_mb(pid)

    def reset(self, graceful: bool = False) -> None:
        """Drop the child process (after a crash or timeout: it is killed; ``graceful``: asked to
        exit first, see :meth:`_Child.stop`) or the thread pool."""
        with self._lock:
            child, self._child = self._child, None
            threads, self._threads = self._threads, None
            context, self._context = self._context, None
        if child is not None:
            child.stop(graceful=graceful)
        if threads is not None:
            threads.shutdown(wait=False, cancel_futures=True)
        if context is not None:
            context.close()

    def shutdown(self) -> None:
        """Stop cleanly: an idle child exits by itself (one still computing is killed after a grace)."""
        self.reset(graceful=True)
