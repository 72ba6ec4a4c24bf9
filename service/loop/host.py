"""A service for ``igbt loop`` when no ``--url`` is given: the real app (:func:`service.create_app`,
with its in-process worker lanes and their compute child processes) served by uvicorn in a
thread of this process on 127.0.0.1 at a free port, on a SQLite database (a temporary one
unless ``database`` is given), with a study created by :func:`service.create_study` and a write
key by :func:`service.create_key` — the same calls ``igbt serve`` and ``igbt admin`` make.
Stopped (workers, then the server) when the context exits.
"""

from __future__ import annotations

import socket
import tempfile
import threading
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..ready import wait_ready

__all__ = ["LocalService", "local_service"]


@dataclass(frozen=True)
class LocalService:
    """Where the loop's service listens, its study and a write key for it."""

    url: str
    key: str
    study_id: str
    database_url: str


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def local_service(config: Mapping[str, Any], *, database: str | None = None, name: str = "loop",
                  long_poll_seconds: float = 60.0, ready_timeout: float = 120.0) -> Iterator[LocalService]:
    """Serve the app in-process with a study configured by ``config`` (the study-config format of
    ``igbt admin create-study``); yields its URL and a write key."""
    import uvicorn

    from service import Settings, create_app, create_key, create_study

    with tempfile.TemporaryDirectory(prefix="igbt-loop-") as tmp:
        database_url = database or f"sqlite:///{Path(tmp) / 'igbt.db'}"
        port = _free_port()
        settings = Settings(database_url=database_url, host="127.0.0.1", port=port, log_level="WARNING",
                            long_poll_max_seconds=long_poll_seconds)
        study_id = create_study(settings, name, dict(config))
        key = create_key(settings, study_id, "write", "igbt loop")
        app = create_app(settings)
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_config=None, access_log=False,
                                               timeout_graceful_shutdown=10))
        thread = threading.Thread(target=server.run, name="igbt-loop-service", daemon=True)
        thread.start()
        url = f"http://127.0.0.1:{port}"
        try:
            wait_ready(url, lambda: None if thread.is_alive() else
                       "the in-process service stopped while starting (port taken?)", timeout=ready_timeout,
                       interval=0.1)
            yield LocalService(url, key, study_id, database_url)
        finally:
            server.should_exit = True
            thread.join(60.0)
