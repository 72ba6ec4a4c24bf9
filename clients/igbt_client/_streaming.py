"""Measurement bodies and measurement sources for ``measurements.add`` and ``stream``."""

from __future__ import annotations

import numbers
import uuid
from collections.abc import AsyncIterable, AsyncIterator, Callable, Iterable, Iterator, Mapping
from typing import Any, TypeAlias

from pydantic import BaseModel

__all__ = [
    "IdempotencyKeyFn", "MeasurementLike", "MeasurementSource", "SourceItem", "aiter_batches", "iter_batches",
    "measurement_list", "new_idempotency_key",
]

MeasurementLike: TypeAlias = Mapping[str, Any] | BaseModel
#: ``(experiment_id, [measurements])`` or one measurement mapping with an ``experiment_id`` key.
SourceItem: TypeAlias = tuple[str, Iterable[MeasurementLike]] | Mapping[str, Any]
MeasurementSource: TypeAlias = Iterable[SourceItem]
IdempotencyKeyFn: TypeAlias = Callable[[str, list[dict[str, Any]]], str]

_NUMERIC = ("t", "value", "sigma")


def new_idempotency_key() -> str:
    return f"igbt-{uuid.uuid4()}"


def _one(m: MeasurementLike, where: str) -> dict[str, Any]:
    if isinstance(m, BaseModel):
        out = m.model_dump(exclude_none=True)
    elif isinstance(m, Mapping):
        out = dict(m)
    else:
        raise TypeError(f"{where}: a measurement is a mapping {{t, output, value, sigma?}} (got {type(m).__name__})")
    for key in _NUMERIC:  # numpy scalars → float, so the body serialises
        v = out.get(key)
        if isinstance(v, numbers.Real) and not isinstance(v, bool | float):
            out[key] = float(v)
    return out


def measurement_list(measurements: Iterable[MeasurementLike]) -> list[dict[str, Any]]:
    """Request bodies ``[{t, output, value, sigma?}, …]`` from mappings or ``Measurement`` models."""
    if isinstance(measurements, Mapping | BaseModel):
        raise TypeError("pass a list of measurements, not a single one")
    return [_one(m, f"measurements[{i}]") for i, m in enumerate(measurements)]


def _batch(item: Any) -> tuple[str, list[dict[str, Any]]]:
    if isinstance(item, Mapping):
        m = dict(item)
        experiment_id = m.pop("experiment_id", None)
        if not isinstance(experiment_id, str):
            raise TypeError("a measurement in a stream needs an 'experiment_id' string")
        return experiment_id, [_one(m, "measurement")]
    if isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], str):
        return item[0], measurement_list(item[1])
    raise TypeError("a stream yields (experiment_id, [measurements]) or measurement mappings with experiment_id "
                    f"(got {type(item).__name__})")


def iter_batches(source: MeasurementSource) -> Iterator[tuple[str, list[dict[str, Any]]]]:
    """``(experiment_id, [bodies])`` per item, as the items arrive (no look-ahead)."""
    for item in source:
        yield _batch(item)


async def aiter_batches(
        source: MeasurementSource | AsyncIterable[SourceItem]) -> AsyncIterator[tuple[str, list[dict[str, Any]]]]:
    """:func:`iter_batches` for a sync or async source."""
    if isinstance(source, AsyncIterable):
        async for item in source:
            yield _batch(item)
    else:
        for item in source:
            yield _batch(item)
