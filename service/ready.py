"""Waiting for a service this process started to answer ``GET /readyz`` (``igbt demo``, ``igbt loop``)."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_ready(url: str, stopped: Callable[[], str | None], *, timeout: float = 120.0, interval: float = 0.2) -> None:
    """Poll ``{url}/readyz`` until it answers 200. ``stopped()`` says why the server is gone (or
    ``None`` while it runs): then, or after ``timeout`` seconds, a ``RuntimeError`` says so."""
    import httpx

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        why = stopped()
        if why is not None:
            raise RuntimeError(why)
        try:
            if httpx.get(f"{url}/readyz", timeout=2.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(interval)
    raise RuntimeError(f"the service did not become ready within {timeout:.0f} s")
