"""SQLite writers queue on one lock across threads *and* processes (an flock beside the
database), so a writer waits exactly as long as the one holding it — never SQLite's busy-handler
sleeps of up to 100 ms."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

from sqlalchemy import text

from service.db import make_engine, make_sessionmaker, write_session

PROBE = """
import fcntl, os, sys
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o600)
try:
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
except BlockingIOError:
    print("held")
else:
    print("free")
"""


def _probe(lock_file: Path) -> str:
    out = subprocess.run([sys.executable, "-c", PROBE, str(lock_file)], capture_output=True, text=True, timeout=60)
    return out.stdout.strip()


def test_a_write_transaction_holds_the_cross_process_lock(tmp_path: Path) -> None:
    db = tmp_path / "igbt.db"
    engine = make_engine(f"sqlite:///{db}")
    try:
        _, write = make_sessionmaker(engine)
        lock_file = Path(f"{db}.writelock")
        with write_session(write) as s:
            s.execute(text("CREATE TABLE t (v INTEGER)"))
            assert _probe(lock_file) == "held"  # another process cannot write now
        assert _probe(lock_file) == "free"
        with write_session(write) as s:
            s.execute(text("INSERT INTO t VALUES (1)"))
            assert _probe(lock_file) == "held"
        assert _probe(lock_file) == "free"
    finally:
        engine.dispose()


def test_threads_queue_on_the_lock_and_lose_nothing(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path}/igbt.db")
    try:
        read, write = make_sessionmaker(engine)
        with write_session(write) as s:
            s.execute(text("CREATE TABLE t (v INTEGER)"))
        order: list[str] = []

        def holder() -> None:
            with write_session(write) as s:
                order.append("holder in")
                s.execute(text("INSERT INTO t VALUES (1)"))
                time.sleep(0.3)
                order.append("holder out")

        t = threading.Thread(target=holder)
        t.start()
        while not order:
            time.sleep(0.005)
        with write_session(write) as s:  # waits for the holder, then writes
            order.append("second in")
            s.execute(text("INSERT INTO t VALUES (2)"))
        t.join()
        assert order == ["holder in", "holder out", "second in"]
        with read() as s:
            assert s.execute(text("SELECT count(*) FROM t")).scalar() == 2
    finally:
        engine.dispose()
