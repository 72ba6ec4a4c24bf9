"""``client.estimate``: the current estimate (long-poll) and ``wait`` until it reflects a revision."""

from __future__ import annotations

import asyncio
import time

from .._base_client import parse_response
from .._exceptions import WaitTimeoutError
from .._models import Estimate
from ._base import AsyncResource, SyncResource

__all__ = ["AsyncEstimateResource", "EstimateResource", "reached"]

MIN_POLL_INTERVAL = 0.25  # s between polls when the server answers at once without the revision


def reached(estimate: Estimate, min_revision: int) -> bool:
    """Does ``estimate`` reflect data revision ``min_revision`` (and is it computed, not pending)?"""
    return estimate.status != "pending" and estimate.revision is not None and estimate.revision >= min_revision


def _params(min_revision: int | None, wait: float | None) -> dict[str, float | int | None]:
    if wait is not None and wait < 0:
        raise ValueError("wait must be ≥ 0 seconds")
    return {"min_revision": min_revision, "wait": None if wait is None else round(wait, 3)}


def _timeout_error(min_revision: int, timeout: float, last: Estimate | None) -> WaitTimeoutError:
    seen = "none" if last is None else f"revision {last.revision}, status {last.status!r}"
    return WaitTimeoutError(f"no estimate for revision ≥ {min_revision} within {timeout:g} s (last seen: {seen})",
                            min_revision=min_revision, estimate=last)


class EstimateResource(SyncResource):
    """The study's current estimate: parameters, CIs, bounds, NRMSE, trajectories with bands."""

    def get(self, min_revision: int | None = None, wait: float | None = None) -> Estimate:
        """``GET /estimate``; with ``min_revision`` and ``wait`` (s, capped by the server, 30 by
        default) one long-poll, which returns the latest estimate as it is on timeout."""
        timeout = self._client._timeout_plus(wait) if wait else None
        response = self._client.request("GET", "/estimate", params=_params(min_revision, wait), timeout=timeout)
        return parse_response(Estimate, response)

    def wait(self, min_revision: int, timeout: float = 300.0, *, poll: float = 30.0) -> Estimate:
        """Long-poll until the estimate reflects ``min_revision`` and is not ``pending`` (it may be
        ``ok``, ``insufficient_data`` or ``failed``: check ``status``). Raises
        :class:`WaitTimeoutError` after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            started = time.monotonic()
            estimate = self.get(min_revision, wait=max(0.0, min(poll, deadline - started)))
            if reached(estimate, min_revision):
                return estimate
            now = time.monotonic()
            if now >= deadline:
                raise _timeout_error(min_revision, timeout, estimate)
            if now - started < MIN_POLL_INTERVAL:
                time.sleep(min(MIN_POLL_INTERVAL, deadline - now))


class AsyncEstimateResource(AsyncResource):
    """The study's current estimate (async): see :class:`EstimateResource`."""

    async def get(self, min_revision: int | None = None, wait: float | None = None) -> Estimate:
        timeout = self._client._timeout_plus(wait) if wait else None
        response = await self._client.request("GET", "/estimate", params=_params(min_revision, wait),
                                              timeout=timeout)
        return parse_response(Estimate, response)

    async def wait(self, min_revision: int, timeout: float = 300.0, *, poll: float = 30.0) -> Estimate:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            started = loop.time()
            estimate = await self.get(min_revision, wait=max(0.0, min(poll, deadline - started)))
            if reached(estimate, min_revision):
                return estimate
            now = loop.time()
            if now >= deadline:
                raise _timeout_error(min_revision, timeout, estimate)
            if now - started < MIN_POLL_INTERVAL:
                await asyncio.sleep(min(MIN_POLL_INTERVAL, deadline - now))
