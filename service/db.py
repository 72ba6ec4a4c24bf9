"""Engine, sessions and migrations.

SQLite (embedded default) runs in WAL mode with ``busy_timeout`` and ``synchronous=FULL``;
write transactions begin with ``BEGIN IMMEDIATE`` so concurrent writers queue on the lock
instead of failing on a read→write upgrade. PostgreSQL is used through psycopg 3; write
transactions lock the study row (``SELECT … FOR UPDATE``) to serialise per-study writes.
"""

from __future__ import annotations

import fcntl
import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

__all__ = ["make_engine", "make_sessionmaker", "write_session", "read_session", "run_migrations", "is_sqlite"]

_MIGRATIONS = Path(__file__).with_name("migrations")
_MIGRATION_LOCK = 0x16B7  # PostgreSQL advisory lock id held while migrating


def is_sqlite(engine: Engine) -> bool:
    return engine.dialect.name == "sqlite"


def make_engine(url: str, *, busy_timeout_ms: int = 30_000, echo: bool = False) -> Engine:
    """An engine for ``url``; SQLite gets WAL, busy_timeout, foreign keys and explicit BEGIN."""
    u = make_url(url)
    kwargs: dict[str, Any] = {"echo": echo, "pool_pre_ping": True}
    if u.get_backend_name() == "sqlite":
        if u.database and u.database != ":memory:":
            Path(u.database).expanduser().parent.mkdir(parents=True, exist_ok=True)
        kwargs["connect_args"] = {"check_same_thread": False, "timeout": busy_timeout_ms / 1000}
    engine = create_engine(u, **kwargs)
    if engine.dialect.name == "sqlite":
        _configure_sqlite(engine, busy_timeout_ms)
    return engine


def _configure_sqlite(engine: Engine, busy_timeout_ms: int) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        dbapi_conn.isolation_level = None  # we emit BEGIN ourselves (see _on_begin)
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
        cur.execute("PRAGMA synchronous=FULL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Any) -> None:
        mode = conn.get_execution_options().get("sqlite_begin", "DEFERRED")
        conn.exec_driver_sql(f"BEGIN {mode}")


def make_sessionmaker(engine: Engine) -> tuple[sessionmaker[Session], sessionmaker[Session]]:
    """(read, write) session factories; the write one begins SQLite transactions IMMEDIATE.

    A read session sees one snapshot for all its statements. SQLite's deferred WAL transactions
    already do; PostgreSQL's default READ COMMITTED takes a new snapshot per statement, so a
    reader that looked for an estimate, then for the job computing it, could miss both when the
    job committed in between — read sessions there run REPEATABLE READ (read-only transactions
    never fail serialization at that level)."""
    read_engine = engine if is_sqlite(engine) else engine.execution_options(isolation_level="REPEATABLE READ")
    read = sessionmaker(read_engine, expire_on_commit=False)
    write = sessionmaker(engine.execution_options(sqlite_begin="IMMEDIATE"), expire_on_commit=False)
    return read, write


class _SqliteWriteLock:
    """Writers of one SQLite database queue on this lock in order, instead of polling SQLite's
    file lock (its busy handler sleeps up to 100 ms between tries, which made the ingest latency
    tail long). Threads of this process wait on an ``RLock``; processes (the API, its compute
    child, other ``igbt worker`` processes on the host) on an ``flock`` of ``<database>.writelock``,
    which the kernel hands over at once on release. Re-entrant within a thread."""

    def __init__(self, database: str | None) -> None:
        self._rlock = threading.RLock()
        self._depth = 0
        self._path = f"{database}.writelock" if database and database != ":memory:" else None
        self._fd: int | None = None

    def __enter__(self) -> None:
        self._rlock.acquire()
        try:
            if self._depth == 0 and self._path is not None:
                if self._fd is None:
                    self._fd = os.open(self._path, os.O_RDWR | os.O_CREAT, 0o600)
                fcntl.flock(self._fd, fcntl.LOCK_EX)
        except BaseException:
            self._rlock.release()
            raise
        self._depth += 1

    def __exit__(self, *exc: object) -> None:
        self._depth -= 1
        try:
            if self._depth == 0 and self._fd is not None:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
        finally:
            self._rlock.release()


_SQLITE_WRITE_LOCKS: dict[tuple[int, str], _SqliteWriteLock] = {}
_LOCKS_GUARD = threading.Lock()


def _write_lock(factory: sessionmaker[Session]) -> _SqliteWriteLock | None:
    """The write lock of the SQLite database behind ``factory`` (``None`` for other databases)."""
    bind = factory.kw.get("bind")
    if bind is None or bind.dialect.name != "sqlite":
        return None
    key = (os.getpid(), str(bind.url))  # a lock (and its flock descriptor) per process
    with _LOCKS_GUARD:
        if key not in _SQLITE_WRITE_LOCKS:
            database = bind.url.database
            _SQLITE_WRITE_LOCKS[key] = _SqliteWriteLock(str(Path(database).expanduser()) if database else None)
        return _SQLITE_WRITE_LOCKS[key]


@contextmanager
def write_session(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A session whose transaction commits on success and rolls back on any exception."""
    lock = _write_lock(factory)
    if lock is None:
        with factory() as session, session.begin():
            yield session
        return
    with lock, factory() as session, session.begin():
        yield session


@contextmanager
def read_session(factory: sessionmaker[Session]) -> Iterator[Session]:
    with factory() as session:
        try:
            yield session
        finally:
            session.rollback()


def run_migrations(engine: Engine, revision: str = "head") -> None:
    """``alembic upgrade head`` programmatically; safe when several processes start at once."""
    from alembic import command
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(_MIGRATIONS))
    eng = engine.execution_options(sqlite_begin="IMMEDIATE")
    with eng.connect() as conn:
        if engine.dialect.name == "postgresql":
            conn.execute(text("SELECT pg_advisory_lock(:k)"), {"k": _MIGRATION_LOCK})
            conn.commit()
        try:
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, revision)
            conn.commit()
        finally:
            if engine.dialect.name == "postgresql":
                conn.execute(text("SELECT pg_advisory_unlock(:k)"), {"k": _MIGRATION_LOCK})
                conn.commit()
