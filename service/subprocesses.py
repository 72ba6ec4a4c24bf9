"""Stopping a child process politely: SIGTERM, a grace period, then SIGKILL (one home for the
servers that the demo, the benchmarks and the tests start)."""

from __future__ import annotations

import subprocess
from typing import Any

__all__ = ["stop_process"]


def stop_process(proc: subprocess.Popen[Any], grace_seconds: float = 15.0) -> int:
    """Terminate ``proc`` if it still runs, wait up to ``grace_seconds``, then kill it; returns
    its exit status (negative: the signal that ended it)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(grace_seconds)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait()
