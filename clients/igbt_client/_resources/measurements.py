"""``client.measurements``: add (idempotent, retry-safe), list, exclude, correct, add_and_wait, stream."""

from __future__ import annotations

from collections.abc import AsyncIterable, AsyncIterator, Iterable, Iterator

import httpx

from .._base_client import parse_response
from .._models import Estimate, MeasurementAck, MeasurementChange, MeasurementList
from .._streaming import (
    IdempotencyKeyFn,
    MeasurementLike,
    MeasurementSource,
    SourceItem,
    aiter_batches,
    iter_batches,
    measurement_list,
    new_idempotency_key,
)
from ._base import AsyncResource, SyncResource, segment

__all__ = ["AsyncMeasurements", "Measurements"]


def _ack(response: httpx.Response) -> MeasurementAck:
    ack = parse_response(MeasurementAck, response)
    ack.replayed = response.headers.get("idempotent-replayed", "").lower() == "true"
    return ack


def _path(experiment_id: str) -> str:
    return f"/experiments/{segment(experiment_id)}/measurements"


def _one(experiment_id: str, measurement_id: int, action: str) -> str:
    if isinstance(measurement_id, bool) or not isinstance(measurement_id, int) or measurement_id < 1:
        raise ValueError(f"measurement_id must be a positive int (got {measurement_id!r})")
    return f"{_path(experiment_id)}/{measurement_id}/{action}"


def _correction(value: float, sigma: float | None, reason: str) -> dict[str, object]:
    return {"value": value, "sigma": sigma, "reason": reason}


class Measurements(SyncResource):
    """Measured outputs ``{t, output, value, sigma?}`` of an experiment."""

    def add(self, experiment_id: str, measurements: Iterable[MeasurementLike], *,
            idempotency_key: str | None = None) -> MeasurementAck:
        """``POST /experiments/{id}/measurements``. Always sends an ``Idempotency-Key`` (a new uuid4
        unless given) and the same one on every retry, so a retried post is stored once."""
        body = {"measurements": measurement_list(measurements)}
        headers = {"Idempotency-Key": idempotency_key or new_idempotency_key()}
        return _ack(self._client.request("POST", _path(experiment_id), json=body, headers=headers))

    def list(self, experiment_id: str, *, since_revision: int | None = None) -> MeasurementList:
        """``GET /experiments/{id}/measurements``: stored measurements sorted by time (then output)."""
        response = self._client.request("GET", _path(experiment_id), params={"since_revision": since_revision})
        return parse_response(MeasurementList, response)

    def exclude(self, experiment_id: str, measurement_id: int, reason: str) -> MeasurementChange:
        """``POST /experiments/{id}/measurements/{mid}/exclude``: estimation ignores the measurement
        from the new revision on; it stays listed with who, when and ``reason``."""
        response = self._client.request("POST", _one(experiment_id, measurement_id, "exclude"),
                                        json={"reason": reason})
        return parse_response(MeasurementChange, response)

    def correct(self, experiment_id: str, measurement_id: int, value: float, *, reason: str,
                sigma: float | None = None) -> MeasurementChange:
        """``POST /experiments/{id}/measurements/{mid}/correct``: a new measurement with ``value``
        (and ``sigma``) supersedes it; the old one is excluded with ``reason``."""
        response = self._client.request("POST", _one(experiment_id, measurement_id, "correct"),
                                        json=_correction(value, sigma, reason))
        return parse_response(MeasurementChange, response)

    def add_and_wait(self, experiment_id: str, measurements: Iterable[MeasurementLike], *,
                     idempotency_key: str | None = None, timeout: float = 300.0) -> Estimate:
        """:meth:`add`, then the estimate that reflects it (``estimate.wait(ack.revision)``)."""
        ack = self.add(experiment_id, measurements, idempotency_key=idempotency_key)
        return self._client.estimate.wait(ack.revision, timeout)

    def stream(self, source: MeasurementSource, *, idempotency_key: IdempotencyKeyFn | None = None,
               timeout: float = 300.0) -> Iterator[Estimate]:
        """Post each item of ``source`` as it comes — ``(experiment_id, [measurements])`` or a
        measurement mapping with ``experiment_id`` — and yield each new estimate reflecting the
        post's revision (a post of duplicates only yields nothing). ``idempotency_key(experiment_id,
        bodies)`` makes the keys deterministic (a re-run then stores nothing twice)."""
        last: int | None = None
        for experiment_id, batch in iter_batches(source):
            key = idempotency_key(experiment_id, batch) if idempotency_key else None
            ack = self.add(experiment_id, batch, idempotency_key=key)
            estimate = self._client.estimate.wait(ack.revision, timeout)
            if last is None or (estimate.revision is not None and estimate.revision > last):
                last = estimate.revision
                yield estimate


class AsyncMeasurements(AsyncResource):
    """Measured outputs (async): see :class:`Measurements`."""

    async def add(self, experiment_id: str, measurements: Iterable[MeasurementLike], *,
                  idempotency_key: str | None = None) -> MeasurementAck:
        body = {"measurements": measurement_list(measurements)}
        headers = {"Idempotency-Key": idempotency_key or new_idempotency_key()}
        return _ack(await self._client.request("POST", _path(experiment_id), json=body, headers=headers))

    async def list(self, experiment_id: str, *, since_revision: int | None = None) -> MeasurementList:
        response = await self._client.request("GET", _path(experiment_id), params={"since_revision": since_revision})
        return parse_response(MeasurementList, response)

    async def exclude(self, experiment_id: str, measurement_id: int, reason: str) -> MeasurementChange:
        response = await self._client.request("POST", _one(experiment_id, measurement_id, "exclude"),
                                              json={"reason": reason})
        return parse_response(MeasurementChange, response)

    async def correct(self, experiment_id: str, measurement_id: int, value: float, *, reason: str,
                      sigma: float | None = None) -> MeasurementChange:
        response = await self._client.request("POST", _one(experiment_id, measurement_id, "correct"),
                                              json=_correction(value, sigma, reason))
        return parse_response(MeasurementChange, response)

    async def add_and_wait(self, experiment_id: str, measurements: Iterable[MeasurementLike], *,
                           idempotency_key: str | None = None, timeout: float = 300.0) -> Estimate:
        ack = await self.add(experiment_id, measurements, idempotency_key=idempotency_key)
        return await self._client.estimate.wait(ack.revision, timeout)

    async def stream(self, source: MeasurementSource | AsyncIterable[SourceItem], *,
                     idempotency_key: IdempotencyKeyFn | None = None,
                     timeout: float = 300.0) -> AsyncIterator[Estimate]:
        """:meth:`Measurements.stream` for a sync or async source (a source that blocks, e.g. sleeps,
        should be an async iterable so the event loop keeps running)."""
        last: int | None = None
        async for experiment_id, batch in aiter_batches(source):
            key = idempotency_key(experiment_id, batch) if idempotency_key else None
            ack = await self.add(experiment_id, batch, idempotency_key=key)
            estimate = await self._client.estimate.wait(ack.revision, timeout)
            if last is None or (estimate.revision is not None and estimate.revision > last):
                last = estimate.revision
                yield estimate
