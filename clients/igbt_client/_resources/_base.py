"""What every resource shares: the client it talks through, and safe path segments."""

from __future__ import annotations

from typing import TYPE_CHECKING
from urllib.parse import quote

if TYPE_CHECKING:
    from .._client import AsyncClient, Client

__all__ = ["AsyncResource", "SyncResource", "segment"]


def segment(value: str) -> str:
    """``value`` as one URL path segment (``/`` and the like are escaped)."""
    if not isinstance(value, str) or not value:
        raise ValueError(f"an id must be a non-empty string (got {value!r})")
    return quote(value, safe="")


class SyncResource:
    def __init__(self, client: Client) -> None:
        self._client = client


class AsyncResource:
    def __init__(self, client: AsyncClient) -> None:
        self._client = client
