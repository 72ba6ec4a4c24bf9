"""``client.study`` (the caller's study), ``client.keys`` (issue and revoke keys) and ``client.diagnostics``."""

from __future__ import annotations

import asyncio
import time

from .._base_client import parse_response
from .._exceptions import WaitTimeoutError
from .._models import ApiKey, Diagnostics, RevokedKey, Study
from ._base import AsyncResource, SyncResource, segment

__all__ = [
    "AsyncDiagnosticsResource", "AsyncKeysResource", "AsyncStudyResource", "DiagnosticsResource", "KeysResource",
    "StudyResource",
]


class StudyResource(SyncResource):
    def get(self) -> Study:
        """``GET /study``: name, data revision, model version, configuration, the key's role."""
        return parse_response(Study, self._client.request("GET", "/study"))


class KeysResource(SyncResource):
    def create(self, role: str, label: str = "") -> ApiKey:
        """``POST /keys`` (admin key): a key for this study; its ``secret`` is shown only here.
        Not retried after the request was sent (a retry could issue two keys)."""
        response = self._client.request("POST", "/keys", json={"role": role, "label": label}, idempotent=False)
        return parse_response(ApiKey, response)

    def revoke(self, key_id: str) -> RevokedKey:
        """``DELETE /keys/{id}`` (admin key): revoke a key of this study; it answers 401 from then
        on. Revoking a revoked key answers the same (safe to retry)."""
        return parse_response(RevokedKey, self._client.request("DELETE", f"/keys/{segment(key_id)}"))


MIN_POLL_INTERVAL = 0.25  # s between polls when the server answers ``pending`` at once


def _wait_params(wait: float | None) -> dict[str, float]:
    if wait is None:
        return {}
    if wait < 0:
        raise ValueError("wait must be ≥ 0 seconds")
    return {"wait": round(wait, 3)}


def _ready(d: Diagnostics, model_version: int | None) -> bool:
    return d.status != "pending" and (model_version is None or d.model_version == model_version)


def _diagnostics_timeout(timeout: float, last: Diagnostics) -> WaitTimeoutError:
    return WaitTimeoutError(f"diagnostics still {last.status!r} after {timeout:g} s (model version "
                            f"{last.model_version}, revision {last.revision})", min_revision=None, estimate=None,
                            diagnostics=last)


class DiagnosticsResource(SyncResource):
    def get(self, wait: float | None = None) -> Diagnostics:
        """``GET /diagnostics``: is the model adequate, where it fails, ranked candidate effects.
        The first request for an estimate queues the diagnosis and answers ``status="pending"``;
        with ``wait`` (s, capped by the server) one long-poll until it is ready."""
        timeout = self._client._timeout_plus(wait) if wait else None
        response = self._client.request("GET", "/diagnostics", params=_wait_params(wait), timeout=timeout)
        return parse_response(Diagnostics, response)

    def wait(self, timeout: float = 600.0, *, model_version: int | None = None, poll: float = 30.0) -> Diagnostics:
        """Long-poll until the diagnosis of the latest ok estimate is computed (``ok`` or ``failed``;
        with ``model_version``, one of that version). Raises :class:`WaitTimeoutError` after
        ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            started = time.monotonic()
            d = self.get(wait=max(0.0, min(poll, deadline - started)))
            if _ready(d, model_version):
                return d
            now = time.monotonic()
            if now >= deadline:
                raise _diagnostics_timeout(timeout, d)
            if now - started < MIN_POLL_INTERVAL:
                time.sleep(min(MIN_POLL_INTERVAL, deadline - now))


class AsyncStudyResource(AsyncResource):
    async def get(self) -> Study:
        return parse_response(Study, await self._client.request("GET", "/study"))


class AsyncKeysResource(AsyncResource):
    async def create(self, role: str, label: str = "") -> ApiKey:
        response = await self._client.request("POST", "/keys", json={"role": role, "label": label},
                                              idempotent=False)
        return parse_response(ApiKey, response)

    async def revoke(self, key_id: str) -> RevokedKey:
        return parse_response(RevokedKey, await self._client.request("DELETE", f"/keys/{segment(key_id)}"))


class AsyncDiagnosticsResource(AsyncResource):
    async def get(self, wait: float | None = None) -> Diagnostics:
        timeout = self._client._timeout_plus(wait) if wait else None
        response = await self._client.request("GET", "/diagnostics", params=_wait_params(wait), timeout=timeout)
        return parse_response(Diagnostics, response)

    async def wait(self, timeout: float = 600.0, *, model_version: int | None = None,
                   poll: float = 30.0) -> Diagnostics:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            started = loop.time()
            d = await self.get(wait=max(0.0, min(poll, deadline - started)))
            if _ready(d, model_version):
                return d
            now = loop.time()
            if now >= deadline:
                raise _diagnostics_timeout(timeout, d)
            if now - started < MIN_POLL_INTERVAL:
                await asyncio.sleep(min(MIN_POLL_INTERVAL, deadline - now))
