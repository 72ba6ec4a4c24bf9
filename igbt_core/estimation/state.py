"""What online re-identification keeps between updates: :class:`OnlineState` and how it is stored.

Stored as one ``.npz`` container (``igbt_core.estimation.state_format``, version 2): the scalars and
``meta`` in the JSON header, M_id, the previous estimate and the screening cache's arrays as
members (``cache.samples``, ``cache.y.0``, …). A version-1 state (a pickled dict whose ``cache``
was ScreeningCache pickle bytes) is migrated on reading. Bytes that cannot be read raise
:class:`~igbt_core.estimation.state_format.StateFormatError`; :meth:`OnlineState.load` turns that
into a state to rebuild, which the next estimate reports (``Estimate.state_rebuilt``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from igbt_core.estimation.screening import ScreeningCache
from igbt_core.estimation.state_format import (
    STATE_FORMAT,
    StateFormatError,
    is_legacy_pickle,
    load_legacy_pickle,
    pack,
    unpack,
)

__all__ = ["OnlineState", "StateFormatError"]

_CACHE = "cache."


@dataclass
class OnlineState:
    """What is kept between re-identifications (persisted by the service).

    ``rebuild_reason`` is set only on a placeholder for stored bytes that could not be read
    (:meth:`load`); it is never stored."""

    model_key: str
    cache: ScreeningCache | None = None
    m_id: np.ndarray | None = None
    m_id_assumption: str = ""
    previous_x: np.ndarray | None = None  # log10 θ̂ of the last estimate
    updates: int = 0
    meta: dict[str, Any] = field(default_factory=dict)
    rebuild_reason: str | None = None

    # ------------------------------------------------------------------ writing
    def to_bytes(self) -> bytes:
        header: dict[str, Any] = {
            "model_key": self.model_key,
            "m_id_assumption": self.m_id_assumption,
            "updates": int(self.updates),
            "meta": self.meta,
            "cache": None,
        }
        arrays: dict[str, np.ndarray] = {}
        if self.m_id is not None:
            arrays["m_id"] = np.asarray(self.m_id)
        if self.previous_x is not None:
            arrays["previous_x"] = np.asarray(self.previous_x)
        if self.cache is not None:
            header["cache"], cache_arrays = self.cache.to_parts(_CACHE)
            arrays.update(cache_arrays)
        return pack(STATE_FORMAT, header, arrays)

    # ------------------------------------------------------------------ reading
    @classmethod
    def from_bytes(cls, data: bytes) -> OnlineState:
        """Read :meth:`to_bytes` output or migrate a version-1 state; raises ``StateFormatError``."""
        if is_legacy_pickle(data):
            return cls._from_v1(load_legacy_pickle(data, STATE_FORMAT))
        header, arrays = unpack(data, STATE_FORMAT)
        try:
            cache = header["cache"]
            return cls(
                model_key=str(header["model_key"]),
                cache=None if cache is None else ScreeningCache.from_parts(cache, arrays, _CACHE),
                m_id=arrays.get("m_id"),
                m_id_assumption=str(header["m_id_assumption"]),
                previous_x=arrays.get("previous_x"),
                updates=int(header["updates"]),
                meta=dict(header["meta"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, StateFormatError):
                raise
            raise StateFormatError(f"incomplete {STATE_FORMAT}: {type(exc).__name__}: {exc}") from None

    @classmethod
    def _from_v1(cls, payload: dict[str, Any]) -> OnlineState:
        try:
            cache = payload["cache"]
            return cls(
                model_key=payload["model_key"],
                cache=ScreeningCache.from_bytes(cache) if cache is not None else None,
                m_id=payload["m_id"],
                m_id_assumption=payload["m_id_assumption"],
                previous_x=payload["previous_x"],
                updates=int(payload["updates"]),
                meta=dict(payload["meta"]),
            )
        except (KeyError, TypeError) as exc:
            raise StateFormatError(f"incomplete {STATE_FORMAT} (format version 1): {exc!r}") from None

    @classmethod
    def load(cls, data: bytes | None) -> OnlineState | None:
        """The stored state, or ``None`` when nothing is stored. Unreadable bytes give a placeholder
        with ``rebuild_reason`` set: :func:`~igbt_core.estimation.online.reidentify` starts afresh
        and records the reason in the estimate (never silently)."""
        if not data:
            return None
        try:
            return cls.from_bytes(data)
        except StateFormatError as exc:
            return cls(model_key="", rebuild_reason=f"the stored online state could not be read: {exc}")
