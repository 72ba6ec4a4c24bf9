"""When to retry and how long to wait: exponential backoff with jitter, ``Retry-After`` respected.

Retried: connection errors and timeouts, 429 and ≥ 500. Never other 4xx. A request that is not
idempotent (no ``Idempotency-Key``, not a GET/PUT) is retried only when it provably never reached
the server (connect errors) or was refused before processing (429).
"""

from __future__ import annotations

import email.utils
import math
import time
from dataclasses import dataclass

import httpx

__all__ = ["RetryPolicy", "backoff_delay", "parse_retry_after", "retryable_exception", "retryable_status"]


@dataclass(frozen=True)
class RetryPolicy:
    """``max_retries`` retries after the first attempt; delay ``initial_delay·2^n`` capped at
    ``max_delay`` (s), shortened by up to ``jitter`` (fraction). A ``Retry-After`` of at most
    ``max_retry_after`` s is waited exactly; a longer one is not retried (the error is raised)."""

    max_retries: int = 3
    initial_delay: float = 0.5
    max_delay: float = 8.0
    jitter: float = 0.25
    max_retry_after: float = 60.0

    def __post_init__(self) -> None:
        if self.max_retries < 0:
            raise ValueError("max_retries must be ≥ 0")
        if not (0.0 <= self.jitter <= 1.0):
            raise ValueError("jitter must be in [0, 1]")


def backoff_delay(policy: RetryPolicy, attempt: int, u: float) -> float:
    """Seconds to wait before retry ``attempt`` (0-based), for a uniform draw ``u`` in [0, 1)."""
    base = min(policy.max_delay, policy.initial_delay * 2.0 ** attempt)
    return base * (1.0 - policy.jitter * u)


def parse_retry_after(headers: httpx.Headers, now: float | None = None) -> float | None:
    """``Retry-After`` in seconds (delta-seconds, fractional accepted, or an HTTP-date); ``None`` if
    absent or malformed."""
    raw = headers.get("retry-after")
    if raw is None:
        return None
    raw = raw.strip()
    try:
        seconds = float(raw)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(raw)
        except (TypeError, ValueError):
            return None
        seconds = when.timestamp() - (time.time() if now is None else now)
    if not math.isfinite(seconds):
        return None
    return max(seconds, 0.0)


_NOT_SENT = (httpx.ConnectError, httpx.ConnectTimeout)
_RETRYABLE = (httpx.TimeoutException, httpx.NetworkError, httpx.RemoteProtocolError)


def retryable_exception(exc: Exception, idempotent: bool) -> bool:
    """Is a transport error worth another attempt?"""
    if isinstance(exc, _NOT_SENT):
        return True
    return idempotent and isinstance(exc, _RETRYABLE)


def retryable_status(status_code: int, idempotent: bool) -> bool:
    """Is an error status worth another attempt? (429 always; ≥ 500 if idempotent.)"""
    if status_code == 429:
        return True
    return idempotent and status_code >= 500
