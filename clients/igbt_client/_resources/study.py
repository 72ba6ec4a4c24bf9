"""``client.study`` (the caller's study), ``client.keys`` (issue keys) and ``client.diagnostics``."""

from __future__ import annotations

from .._base_client import parse_response
from .._models import ApiKey, Diagnostics, Study
from ._base import AsyncResource, SyncResource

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


class DiagnosticsResource(SyncResource):
    def get(self) -> Diagnostics:
        """``GET /diagnostics``: is the model adequate, where it fails, ranked candidate effects."""
        return parse_response(Diagnostics, self._client.request("GET", "/diagnostics"))


class AsyncStudyResource(AsyncResource):
    async def get(self) -> Study:
        return parse_response(Study, await self._client.request("GET", "/study"))


class AsyncKeysResource(AsyncResource):
    async def create(self, role: str, label: str = "") -> ApiKey:
        response = await self._client.request("POST", "/keys", json={"role": role, "label": label},
                                              idempotent=False)
        return parse_response(ApiKey, response)


class AsyncDiagnosticsResource(AsyncResource):
    async def get(self) -> Diagnostics:
        return parse_response(Diagnostics, await self._client.request("GET", "/diagnostics"))
