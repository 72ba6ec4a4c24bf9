"""``client.design``: propose the next experiment, wait for it, list, and apply it."""

from __future__ import annotations

import asyncio
import time
from typing import Any

from .._base_client import parse_response
from .._exceptions import WaitTimeoutError
from .._models import Design, DesignList
from ._base import AsyncResource, SyncResource

__all__ = ["AsyncDesignResource", "DesignResource", "design_body"]

MIN_POLL_INTERVAL = 0.25


def design_body(objective: str, criterion: str, options: dict[str, Any]) -> dict[str, Any]:
    """The ``POST /design`` body: ``objective``, ``criterion`` and the given options (``None`` left out)."""
    return {"objective": objective, "criterion": criterion, **{k: v for k, v in options.items() if v is not None}}


def _params(wait: float | None) -> dict[str, float]:
    if wait is None:
        return {}
    if wait < 0:
        raise ValueError("wait must be ≥ 0 seconds")
    return {"wait": round(wait, 3)}


def _timeout(design_id: int, timeout: float, last: Design) -> WaitTimeoutError:
    return WaitTimeoutError(f"design {design_id} still {last.status!r} after {timeout:g} s", min_revision=None,
                            estimate=None)


class DesignResource(SyncResource):
    """Experiment design for precision or model discrimination (computed by the service's workers)."""

    def propose(self, objective: str = "precision", criterion: str = "D", **options: Any) -> Design:
        """``POST /design`` (write key): queue a design; returns it ``queued``. ``options``: any field
        of the request body (``parameters``, ``robust``, ``rivals``, ``pieces``, ``samples``,
        ``t_end``, ``initial_state``, ``inputs``, ``min_spacing``, ``window``, ``constraints``,
        ``budget``, ``seed``, ``experiment_id``, ``id``); bad input raises naming the field."""
        response = self._client.request("POST", "/design", json=design_body(objective, criterion, options),
                                        idempotent=False)
        return parse_response(Design, response)

    def get(self, design_id: int, wait: float | None = None) -> Design:
        """``GET /design/{id}``; with ``wait`` (s, capped by the server) one long-poll."""
        timeout = self._client._timeout_plus(wait) if wait else None
        response = self._client.request("GET", f"/design/{int(design_id)}", params=_params(wait), timeout=timeout)
        return parse_response(Design, response)

    def wait(self, design_id: int, timeout: float = 600.0, *, poll: float = 30.0) -> Design:
        """Long-poll until the design is ``done`` or ``failed``; :class:`WaitTimeoutError` after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            started = time.monotonic()
            d = self.get(design_id, wait=max(0.0, min(poll, deadline - started)))
            if d.done:
                return d
            now = time.monotonic()
            if now >= deadline:
                raise _timeout(design_id, timeout, d)
            if now - started < MIN_POLL_INTERVAL:
                time.sleep(min(MIN_POLL_INTERVAL, deadline - now))

    def list(self) -> DesignList:
        return parse_response(DesignList, self._client.request("GET", "/design"))

    def apply(self, design_id: int) -> Design:
        """``POST /design/{id}/apply`` (write key): create the proposed experiment (or replace the
        future inputs of the redesigned one); a second apply raises :class:`ConflictError`."""
        response = self._client.request("POST", f"/design/{int(design_id)}/apply", json={}, idempotent=False)
        return parse_response(Design, response)


class AsyncDesignResource(AsyncResource):
    """Experiment design (async): see :class:`DesignResource`."""

    async def propose(self, objective: str = "precision", criterion: str = "D", **options: Any) -> Design:
        response = await self._client.request("POST", "/design", json=design_body(objective, criterion, options),
                                              idempotent=False)
        return parse_response(Design, response)

    async def get(self, design_id: int, wait: float | None = None) -> Design:
        timeout = self._client._timeout_plus(wait) if wait else None
        response = await self._client.request("GET", f"/design/{int(design_id)}", params=_params(wait),
                                              timeout=timeout)
        return parse_response(Design, response)

    async def wait(self, design_id: int, timeout: float = 600.0, *, poll: float = 30.0) -> Design:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            started = loop.time()
            d = await self.get(design_id, wait=max(0.0, min(poll, deadline - started)))
            if d.done:
                return d
            now = loop.time()
            if now >= deadline:
                raise _timeout(design_id, timeout, d)
            if now - started < MIN_POLL_INTERVAL:
                await asyncio.sleep(min(MIN_POLL_INTERVAL, deadline - now))

    async def list(self) -> DesignList:
        return parse_response(DesignList, await self._client.request("GET", "/design"))

    async def apply(self, design_id: int) -> Design:
        response = await self._client.request("POST", f"/design/{int(design_id)}/apply", json={}, idempotent=False)
        return parse_response(Design, response)
