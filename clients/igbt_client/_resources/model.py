"""``client.model``: the current model, its versions with their error history, adding an effect,
making a version current again, and the model format's JSON Schema."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import httpx

from .._base_client import parse_response
from .._exceptions import APIResponseValidationError
from .._models import Model, ModelChange, ModelVersionList
from ._base import AsyncResource, SyncResource

__all__ = ["AsyncModelResource", "ModelResource"]


def _version_path(version: int) -> str:
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ValueError(f"a model version is an integer >= 1 (got {version!r})")
    return f"/model/versions/{version}"


def _schema(response: httpx.Response) -> dict[str, Any]:
    try:
        body = response.json()
    except ValueError:
        body = None
    if not isinstance(body, dict):
        raise APIResponseValidationError(f"GET /model/schema: the {response.status_code} answer is not a JSON object",
                                         response=response)
    return body


def _effect_body(effect: str | None, target: str | None, options: Mapping[str, Any] | None,
                 custom: Mapping[str, Any] | None) -> dict[str, Any]:
    if custom is not None:
        if effect is not None or target is not None or options is not None:
            raise ValueError("pass either effect=/target=/options= or custom=, not both")
        return {"custom": dict(custom)}
    if effect is None or target is None:
        raise ValueError("add_effect needs effect= and target= (or custom={target, expression, parameters?, mode?})")
    body: dict[str, Any] = {"effect": effect, "target": target}
    if options is not None:
        body["options"] = dict(options)
    return body


class ModelResource(SyncResource):
    """The study's model (a ModelSpec) and its versions."""

    def get(self) -> Model:
        """``GET /model``: the current version with its spec."""
        return parse_response(Model, self._client.request("GET", "/model"))

    def versions(self) -> ModelVersionList:
        """``GET /model/versions``: every version, each with its error history."""
        return parse_response(ModelVersionList, self._client.request("GET", "/model/versions"))

    def version(self, version: int) -> Model:
        """``GET /model/versions/{version}``: one version with its spec."""
        return parse_response(Model, self._client.request("GET", _version_path(version)))

    def activate(self, version: int) -> ModelChange:
        """``POST /model/versions/{version}/activate`` (write key): make ``version`` the current model
        again; it is refit on all data (wait for the estimate of the returned ``data_revision``).
        Activating the current version changes nothing, so a retry is safe."""
        return parse_response(ModelChange, self._client.request("POST", _version_path(version) + "/activate"))

    def schema(self) -> dict[str, Any]:
        """``GET /model/schema``: the JSON Schema (draft 2020-12) of the model format (a ModelSpec)."""
        return _schema(self._client.request("GET", "/model/schema"))

    def add_effect(self, effect: str | None = None, target: str | None = None,
                   options: Mapping[str, Any] | None = None, *, custom: Mapping[str, Any] | None = None
                   ) -> ModelChange:
        """``POST /model/effects``: a named effect on a target (``"haldane"``, ``"r_X"``) or a custom
        term (``custom={"target", "expression", "parameters"?, "mode"?}``) → a new model version,
        re-screened and refit (its ``data_revision``: wait for the estimate of that revision). Not
        retried after the request was sent (a retry could add it twice)."""
        body = _effect_body(effect, target, options, custom)
        response = self._client.request("POST", "/model/effects", json=body, idempotent=False)
        return parse_response(ModelChange, response)


class AsyncModelResource(AsyncResource):
    """The study's model (async): see :class:`ModelResource`."""

    async def get(self) -> Model:
        return parse_response(Model, await self._client.request("GET", "/model"))

    async def versions(self) -> ModelVersionList:
        return parse_response(ModelVersionList, await self._client.request("GET", "/model/versions"))

    async def version(self, version: int) -> Model:
        return parse_response(Model, await self._client.request("GET", _version_path(version)))

    async def activate(self, version: int) -> ModelChange:
        return parse_response(ModelChange, await self._client.request("POST", _version_path(version) + "/activate"))

    async def schema(self) -> dict[str, Any]:
        return _schema(await self._client.request("GET", "/model/schema"))

    async def add_effect(self, effect: str | None = None, target: str | None = None,
                         options: Mapping[str, Any] | None = None, *,
                         custom: Mapping[str, Any] | None = None) -> ModelChange:
        body = _effect_body(effect, target, options, custom)
        response = await self._client.request("POST", "/model/effects", json=body, idempotent=False)
        return parse_response(ModelChange, response)
