"""``client.experiments``: create, list, get, replace, update_inputs, input_history, predict."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from .._base_client import parse_response
from .._exceptions import ConflictError
from .._models import Experiment, ExperimentList, InputHistory, Inputs, Prediction
from ._base import AsyncResource, SyncResource, segment

__all__ = ["AsyncExperiments", "Experiments"]


def _body(experiment: Mapping[str, Any] | None, **fields: Any) -> dict[str, Any]:
    """A body from a mapping (e.g. one entry of ``experiments.json``) updated by the given fields."""
    body = dict(experiment or {})
    body.update({k: v for k, v in fields.items() if v is not None})
    return body


def _matches(existing: Experiment, body: Mapping[str, Any]) -> bool:
    """Does the stored experiment hold what ``body`` asked for? (A retried create whose first
    attempt was stored gets 409 ``already_exists``; that is then a success.)"""
    stored = existing.model_dump()
    for key, value in body.items():
        if key == "t_out":
            value = sorted(value)
        if stored.get(key) != value:
            return False
    return True


def _inputs_body(inputs: Mapping[str, Any], t_end: float | None,
                 withdrawals: Sequence[Sequence[float]] | None) -> dict[str, Any]:
    body: dict[str, Any] = {"inputs": dict(inputs)}
    if t_end is not None:
        body["t_end"] = t_end
    if withdrawals is not None:
        body["withdrawals"] = [list(w) for w in withdrawals]
    return body


def _predict_body(inputs: Inputs | None, t_end: float | None, t_grid: Sequence[float] | None) -> dict[str, Any]:
    body: dict[str, Any] = {"inputs": dict(inputs or {})}
    if t_end is not None:
        body["t_end"] = t_end
    if t_grid is not None:
        body["t_grid"] = list(t_grid)
    return body


class Experiments(SyncResource):
    """Cultivations: initial state, piecewise-constant inputs ``[[t_start, t_end, value], …]`` (or feed
    profiles ``{"accumulated": [[t, A], …]}`` / ``{"exponential": {…}}``, stored as pieces), constants,
    sample withdrawals ``[[t, volume], …]``."""

    def create(self, experiment: Mapping[str, Any] | None = None, /, *, id: str | None = None,
               role: str | None = None, initial_state: Mapping[str, float] | None = None,
               inputs: Mapping[str, Any] | None = None, constants: Mapping[str, float] | None = None,
               t0: float | None = None, t_end: float | None = None, t_out: Sequence[float] | None = None,
               description: str | None = None, group: str | None = None,
               withdrawals: Sequence[Sequence[float]] | None = None) -> Experiment:
        """``POST /experiments`` (a body mapping, keyword fields, or both; fields win).
        Raises :class:`ConflictError` (``type="already_exists"``) if the id exists."""
        body = _body(experiment, id=id, role=role, initial_state=initial_state, inputs=inputs, constants=constants,
                     t0=t0, t_end=t_end, t_out=t_out, description=description, group=group,
                     withdrawals=None if withdrawals is None else [list(w) for w in withdrawals])
        try:
            response = self._client.request("POST", "/experiments", json=body)
        except ConflictError as exc:
            if exc.type == "already_exists" and exc.attempts > 1 and isinstance(body.get("id"), str):
                existing = self.get(body["id"])
                if _matches(existing, body):
                    return existing
            raise
        return parse_response(Experiment, response)

    def list(self) -> ExperimentList:
        """``GET /experiments``: ``.data`` (every experiment of the study) and ``.count``."""
        return parse_response(ExperimentList, self._client.request("GET", "/experiments"))

    def get(self, experiment_id: str) -> Experiment:
        return parse_response(Experiment, self._client.request("GET", f"/experiments/{segment(experiment_id)}"))

    def replace(self, experiment_id: str, experiment: Mapping[str, Any] | None = None, /, **fields: Any) -> Experiment:
        """``PUT /experiments/{id}``: full replacement. Once measured, ``initial_state``,
        ``constants`` and ``t0`` are fixed and past inputs cannot change (409 ``immutable_past``)."""
        body = _body(experiment, **fields)
        body.setdefault("id", experiment_id)
        response = self._client.request("PUT", f"/experiments/{segment(experiment_id)}", json=body)
        return parse_response(Experiment, response)

    def update_inputs(self, experiment_id: str, inputs: Mapping[str, Any], *, t_end: float | None = None,
                      withdrawals: Sequence[Sequence[float]] | None = None) -> Experiment:
        """``PUT /experiments/{id}/inputs``: replace the named inputs from ``t_latest`` on (others kept);
        ``withdrawals`` replace the stored ones (those up to ``t_latest`` must stay)."""
        body = _inputs_body(inputs, t_end, withdrawals)
        response = self._client.request("PUT", f"/experiments/{segment(experiment_id)}/inputs", json=body)
        return parse_response(Experiment, response)

    def input_history(self, experiment_id: str) -> InputHistory:
        """``GET /experiments/{id}/inputs``: the current inputs and every earlier version."""
        response = self._client.request("GET", f"/experiments/{segment(experiment_id)}/inputs")
        return parse_response(InputHistory, response)

    def predict(self, experiment_id: str, inputs: Inputs | None = None, *, t_end: float | None = None,
                t_grid: Sequence[float] | None = None) -> Prediction:
        """``POST /experiments/{id}/predict``: trajectories with bands for hypothetical future inputs,
        from the latest ``ok`` estimate (409 ``no_estimate`` before one exists)."""
        response = self._client.request("POST", f"/experiments/{segment(experiment_id)}/predict",
                                        json=_predict_body(inputs, t_end, t_grid), idempotent=True)
        return parse_response(Prediction, response)


class AsyncExperiments(AsyncResource):
    """Cultivations (async): see :class:`Experiments`."""

    async def create(self, experiment: Mapping[str, Any] | None = None, /, *, id: str | None = None,
                     role: str | None = None, initial_state: Mapping[str, float] | None = None,
                     inputs: Mapping[str, Any] | None = None, constants: Mapping[str, float] | None = None,
                     t0: float | None = None, t_end: float | None = None, t_out: Sequence[float] | None = None,
                     description: str | None = None, group: str | None = None,
                     withdrawals: Sequence[Sequence[float]] | None = None) -> Experiment:
        body = _body(experiment, id=id, role=role, initial_state=initial_state, inputs=inputs, constants=constants,
                     t0=t0, t_end=t_end, t_out=t_out, description=description, group=group,
                     withdrawals=None if withdrawals is None else [list(w) for w in withdrawals])
        try:
            response = await self._client.request("POST", "/experiments", json=body)
        except ConflictError as exc:
            if exc.type == "already_exists" and exc.attempts > 1 and isinstance(body.get("id"), str):
                existing = await self.get(body["id"])
                if _matches(existing, body):
                    return existing
            raise
        return parse_response(Experiment, response)

    async def list(self) -> ExperimentList:
        return parse_response(ExperimentList, await self._client.request("GET", "/experiments"))

    async def get(self, experiment_id: str) -> Experiment:
        response = await self._client.request("GET", f"/experiments/{segment(experiment_id)}")
        return parse_response(Experiment, response)

    async def replace(self, experiment_id: str, experiment: Mapping[str, Any] | None = None, /,
                      **fields: Any) -> Experiment:
        body = _body(experiment, **fields)
        body.setdefault("id", experiment_id)
        response = await self._client.request("PUT", f"/experiments/{segment(experiment_id)}", json=body)
        return parse_response(Experiment, response)

    async def update_inputs(self, experiment_id: str, inputs: Mapping[str, Any], *, t_end: float | None = None,
                            withdrawals: Sequence[Sequence[float]] | None = None) -> Experiment:
        body = _inputs_body(inputs, t_end, withdrawals)
        response = await self._client.request("PUT", f"/experiments/{segment(experiment_id)}/inputs", json=body)
        return parse_response(Experiment, response)

    async def input_history(self, experiment_id: str) -> InputHistory:
        response = await self._client.request("GET", f"/experiments/{segment(experiment_id)}/inputs")
        return parse_response(InputHistory, response)

    async def predict(self, experiment_id: str, inputs: Inputs | None = None, *, t_end: float | None = None,
                      t_grid: Sequence[float] | None = None) -> Prediction:
        response = await self._client.request("POST", f"/experiments/{segment(experiment_id)}/predict",
                                              json=_predict_body(inputs, t_end, t_grid), idempotent=True)
        return parse_response(Prediction, response)
