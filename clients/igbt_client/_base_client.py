"""Transport and retries: configuration from arguments or the environment, one ``request`` that
retries with backoff, error responses mapped to exceptions, typed parsing of bodies."""

from __future__ import annotations

import asyncio
import logging
import os
import random
import time
from collections.abc import Mapping
from typing import Any, TypeVar

import httpx
import pydantic

from ._exceptions import APIConnectionError, APIResponseValidationError, APITimeoutError, status_error
from ._retry import RetryPolicy, backoff_delay, parse_retry_after, retryable_exception, retryable_status
from ._version import __version__

__all__ = ["DEFAULT_BASE_URL", "DEFAULT_TIMEOUT", "AsyncAPIClient", "SyncAPIClient", "parse_response"]

log = logging.getLogger("igbt_client")

DEFAULT_BASE_URL = "http://127.0.0.1:8000"
DEFAULT_TIMEOUT = httpx.Timeout(30.0, connect=5.0)
DEFAULT_MAX_RETRIES = 3

T = TypeVar("T", bound=pydantic.BaseModel)
Timeout = float | httpx.Timeout


def _env_float(name: str) -> float | None:
    raw = os.environ.get(name)
    if raw in (None, ""):
        return None
    try:
        return float(raw)
    except ValueError:
        raise ValueError(f"{name}={raw!r} is not a number") from None


def _env_int(name: str) -> int | None:
    raw = os.environ.get(name)
    if raw in (None, ""):
        return None
    try:
        return int(raw)
    except ValueError:
        raise ValueError(f"{name}={raw!r} is not an integer") from None


def parse_response(model: type[T], response: httpx.Response) -> T:
    """``model`` from the JSON body; :class:`APIResponseValidationError` if it does not fit."""
    try:
        return model.model_validate(response.json())
    except (ValueError, pydantic.ValidationError) as exc:
        raise APIResponseValidationError(
            f"{response.request.method} {response.request.url.path}: the {response.status_code} answer is not a "
            f"valid {model.__name__} ({exc})", response=response) from None


class _BaseAPIClient:
    """Configuration shared by the sync and async clients. Precedence: argument, then the
    injected ``http_client``'s base URL, then ``IGBT_URL`` / ``IGBT_API_KEY`` / ``IGBT_TIMEOUT`` /
    ``IGBT_MAX_RETRIES``, then the defaults (``http://127.0.0.1:8000``, 30 s, 3 retries)."""

    def __init__(self, *, base_url: str | httpx.URL | None, api_key: str | None, timeout: Timeout | None,
                 max_retries: int | None, retry: RetryPolicy | None, headers: Mapping[str, str] | None,
                 http_client: httpx.Client | httpx.AsyncClient | None) -> None:
        injected = str(http_client.base_url).rstrip("/") if http_client is not None else ""
        url = str(base_url) if base_url is not None else (injected or os.environ.get("IGBT_URL") or DEFAULT_BASE_URL)
        self.base_url = url.rstrip("/")
        if not self.base_url.startswith(("http://", "https://")):
            raise ValueError(f"base_url must start with http:// or https:// (got {self.base_url!r})")
        self.api_key = api_key if api_key is not None else (os.environ.get("IGBT_API_KEY") or None)
        if timeout is None:
            env_timeout = _env_float("IGBT_TIMEOUT")
            timeout = DEFAULT_TIMEOUT if env_timeout is None else env_timeout
        self.timeout = timeout if isinstance(timeout, httpx.Timeout) else httpx.Timeout(timeout)
        if retry is not None and max_retries is not None:
            raise ValueError("pass max_retries= or retry=RetryPolicy(...), not both")
        if retry is None:
            if max_retries is None:
                max_retries = _env_int("IGBT_MAX_RETRIES")
            retry = RetryPolicy(max_retries=DEFAULT_MAX_RETRIES if max_retries is None else max_retries)
        self.retry = retry
        self.headers = dict(headers or {})
        self._rng = random.Random()

    @property
    def max_retries(self) -> int:
        return self.retry.max_retries

    def _timeout_plus(self, seconds: float) -> httpx.Timeout:
        """The client's timeout with ``seconds`` more to read (a long-poll)."""
        t = self.timeout
        return httpx.Timeout(connect=t.connect, read=None if t.read is None else t.read + seconds, write=t.write,
                             pool=t.pool)

    def _request_headers(self, extra: Mapping[str, str] | None) -> dict[str, str]:
        out = {"Accept": "application/json", "User-Agent": f"igbt-client/{__version__} httpx/{httpx.__version__}"}
        if self.api_key:
            out["Authorization"] = f"Bearer {self.api_key}"
        out.update(self.headers)
        out.update(extra or {})
        return out

    def _build(self, http: httpx.Client | httpx.AsyncClient, method: str, path: str, *,
               params: Mapping[str, Any] | None, json: Any, headers: Mapping[str, str] | None,
               timeout: httpx.Timeout | None) -> httpx.Request:
        query = {k: v for k, v in (params or {}).items() if v is not None}
        return http.build_request(method, self.base_url + path, params=query or None, json=json,
                                  headers=self._request_headers(headers), timeout=timeout or self.timeout)

    def _exception_delay(self, exc: httpx.TransportError, attempt: int, idempotent: bool) -> float | None:
        if attempt >= self.retry.max_retries or not retryable_exception(exc, idempotent):
            return None
        return backoff_delay(self.retry, attempt, self._rng.random())

    def _status_delay(self, response: httpx.Response, attempt: int, idempotent: bool) -> float | None:
        if attempt >= self.retry.max_retries or not retryable_status(response.status_code, idempotent):
            return None
        retry_after = parse_retry_after(response.headers)
        if retry_after is None:
            return backoff_delay(self.retry, attempt, self._rng.random())
        return retry_after if retry_after <= self.retry.max_retry_after else None

    @staticmethod
    def _connection_error(exc: httpx.TransportError, request: httpx.Request, attempts: int) -> APIConnectionError:
        cls = APITimeoutError if isinstance(exc, httpx.TimeoutException) else APIConnectionError
        what = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        return cls(f"{request.method} {request.url}: {what} (after {attempts} attempt(s))", request=request,
                   attempts=attempts)

    @staticmethod
    def _log_retry(request: httpx.Request, why: str, delay: float, attempt: int) -> None:
        log.info("retrying %s %s in %.2f s (%s; retry %d)", request.method, request.url.path, delay, why, attempt + 1)


class SyncAPIClient(_BaseAPIClient):
    """Sends requests with a ``httpx.Client`` (its own, or injected: ``http_client=`` / ``transport=``)."""

    def __init__(self, base_url: str | httpx.URL | None = None, api_key: str | None = None, *,
                 timeout: Timeout | None = None, max_retries: int | None = None, retry: RetryPolicy | None = None,
                 headers: Mapping[str, str] | None = None, http_client: httpx.Client | None = None,
                 transport: httpx.BaseTransport | None = None) -> None:
        if http_client is not None and transport is not None:
            raise ValueError("pass http_client= or transport=, not both")
        super().__init__(base_url=base_url, api_key=api_key, timeout=timeout, max_retries=max_retries, retry=retry,
                         headers=headers, http_client=http_client)
        self._owns_http = http_client is None
        self._http = http_client or httpx.Client(transport=transport, timeout=self.timeout)

    def request(self, method: str, path: str, *, params: Mapping[str, Any] | None = None, json: Any = None,
                headers: Mapping[str, str] | None = None, timeout: httpx.Timeout | None = None,
                idempotent: bool = True) -> httpx.Response:
        """One call with retries; returns the < 400 response or raises an :class:`IgbtError`."""
        attempt = 0
        while True:
            request = self._build(self._http, method, path, params=params, json=json, headers=headers,
                                  timeout=timeout)
            try:
                response = self._http.send(request)
            except httpx.TransportError as exc:
                delay = self._exception_delay(exc, attempt, idempotent)
                if delay is None:
                    raise self._connection_error(exc, request, attempt + 1) from exc
                self._log_retry(request, type(exc).__name__, delay, attempt)
            else:
                if response.status_code < 400:
                    return response
                delay = self._status_delay(response, attempt, idempotent)
                if delay is None:
                    raise status_error(response, attempts=attempt + 1)
                response.close()
                self._log_retry(request, str(response.status_code), delay, attempt)
            time.sleep(delay)
            attempt += 1

    def close(self) -> None:
        """Close the connection pool (an injected ``http_client`` is left open)."""
        if self._owns_http:
            self._http.close()


class AsyncAPIClient(_BaseAPIClient):
    """Sends requests with a ``httpx.AsyncClient`` (its own, or injected: ``http_client=`` /
    ``transport=``, e.g. ``httpx.ASGITransport(app=app)``)."""

    def __init__(self, base_url: str | httpx.URL | None = None, api_key: str | None = None, *,
                 timeout: Timeout | None = None, max_retries: int | None = None, retry: RetryPolicy | None = None,
                 headers: Mapping[str, str] | None = None, http_client: httpx.AsyncClient | None = None,
                 transport: httpx.AsyncBaseTransport | None = None) -> None:
        if http_client is not None and transport is not None:
            raise ValueError("pass http_client= or transport=, not both")
        super().__init__(base_url=base_url, api_key=api_key, timeout=timeout, max_retries=max_retries, retry=retry,
                         headers=headers, http_client=http_client)
        self._owns_http = http_client is None
        self._http = http_client or httpx.AsyncClient(transport=transport, timeout=self.timeout)

    async def request(self, method: str, path: str, *, params: Mapping[str, Any] | None = None, json: Any = None,
                      headers: Mapping[str, str] | None = None, timeout: httpx.Timeout | None = None,
                      idempotent: bool = True) -> httpx.Response:
        """One call with retries; returns the < 400 response or raises an :class:`IgbtError`."""
        attempt = 0
        while True:
            request = self._build(self._http, method, path, params=params, json=json, headers=headers,
                                  timeout=timeout)
            try:
                response = await self._http.send(request)
            except httpx.TransportError as exc:
                delay = self._exception_delay(exc, attempt, idempotent)
                if delay is None:
                    raise self._connection_error(exc, request, attempt + 1) from exc
                self._log_retry(request, type(exc).__name__, delay, attempt)
            else:
                if response.status_code < 400:
                    return response
                delay = self._status_delay(response, attempt, idempotent)
                if delay is None:
                    raise status_error(response, attempts=attempt + 1)
                await response.aclose()
                self._log_retry(request, str(response.status_code), delay, attempt)
            await asyncio.sleep(delay)
            attempt += 1

    async def close(self) -> None:
        """Close the connection pool (an injected ``http_client`` is left open)."""
        if self._owns_http:
            await self._http.aclose()
