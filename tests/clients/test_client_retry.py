"""The retry rules (pure functions): backoff with jitter, Retry-After, what is retried."""

from __future__ import annotations

import email.utils

import httpx
import pytest
from hypothesis import given
from hypothesis import strategies as st
from igbt_client import RetryPolicy
from igbt_client._retry import backoff_delay, parse_retry_after, retryable_exception, retryable_status


@given(attempt=st.integers(0, 30), u=st.floats(0.0, 1.0, exclude_max=True))
def test_backoff_is_exponential_capped_and_jittered(attempt: int, u: float) -> None:
    p = RetryPolicy(initial_delay=0.5, max_delay=8.0, jitter=0.25)
    base = min(8.0, 0.5 * 2**attempt)
    d = backoff_delay(p, attempt, u)
    assert 0.75 * base - 1e-12 <= d <= base
    assert backoff_delay(p, attempt, 0.0) == base


def test_retry_after_seconds_dates_and_garbage() -> None:
    assert parse_retry_after(httpx.Headers({"Retry-After": "3"})) == 3.0
    assert parse_retry_after(httpx.Headers({"Retry-After": "0.25"})) == 0.25
    assert parse_retry_after(httpx.Headers({"Retry-After": "-4"})) == 0.0
    assert parse_retry_after(httpx.Headers({})) is None
    assert parse_retry_after(httpx.Headers({"Retry-After": "soon"})) is None
    assert parse_retry_after(httpx.Headers({"Retry-After": "nan"})) is None
    date = email.utils.formatdate(1_000_010.0, usegmt=True)
    assert parse_retry_after(httpx.Headers({"Retry-After": date}), now=1_000_000.0) == pytest.approx(10.0)


def test_what_is_retried() -> None:
    req = httpx.Request("POST", "http://127.0.0.1/x")
    assert retryable_exception(httpx.ConnectError("refused", request=req), idempotent=False)
    assert retryable_exception(httpx.ConnectTimeout("slow", request=req), idempotent=False)
    for exc in (httpx.ReadTimeout("t", request=req), httpx.RemoteProtocolError("gone", request=req),
                httpx.ReadError("reset", request=req), httpx.WriteError("pipe", request=req)):
        assert retryable_exception(exc, idempotent=True)
        assert not retryable_exception(exc, idempotent=False)  # it may have reached the server
    assert not retryable_exception(httpx.UnsupportedProtocol("ftp", request=req), idempotent=True)
    assert retryable_status(429, idempotent=False) and retryable_status(503, idempotent=True)
    assert retryable_status(500, idempotent=True) and not retryable_status(500, idempotent=False)
    for code in (400, 401, 403, 404, 405, 409, 413, 422):
        assert not retryable_status(code, idempotent=True)


def test_policy_is_validated() -> None:
    with pytest.raises(ValueError):
        RetryPolicy(max_retries=-1)
    with pytest.raises(ValueError):
        RetryPolicy(jitter=2.0)
