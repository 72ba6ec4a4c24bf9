"""Every operation of the served OpenAPI document has a client method, sync and async, and every
client method is one operation (or a documented helper built on them) — checked both ways, and by
calling each method against the real app in-process and recording the request it sends.

A new route fails here until it is placed in ``OPERATIONS`` (with its client method) or in
``NO_CLIENT_METHOD`` (with the reason); a new client method fails until it is placed too."""

from __future__ import annotations

import contextlib
import inspect
import re
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import igbt_client as ig
import pytest
from client_helpers import Study, case_study_bodies, make_study
from igbt_client._models import ModelChange

warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")
from fastapi import FastAPI  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402

from service import Settings, create_app  # noqa: E402

Operation = tuple[str, str]  # (method, OpenAPI path template)

# operation → "resource.method" of ig.Client / ig.AsyncClient
OPERATIONS: dict[Operation, str] = {
    ("GET", "/experiments"): "experiments.list",
    ("POST", "/experiments"): "experiments.create",
    ("GET", "/experiments/{experiment_id}"): "experiments.get",
    ("PUT", "/experiments/{experiment_id}"): "experiments.replace",
    ("GET", "/experiments/{experiment_id}/inputs"): "experiments.input_history",
    ("PUT", "/experiments/{experiment_id}/inputs"): "experiments.update_inputs",
    ("POST", "/experiments/{experiment_id}/predict"): "experiments.predict",
    ("POST", "/experiments/{experiment_id}/measurements"): "measurements.add",
    ("GET", "/experiments/{experiment_id}/measurements"): "measurements.list",
    ("POST", "/experiments/{experiment_id}/measurements/{measurement_id}/exclude"): "measurements.exclude",
    ("POST", "/experiments/{experiment_id}/measurements/{measurement_id}/correct"): "measurements.correct",
    ("GET", "/estimate"): "estimate.get",
    ("GET", "/model"): "model.get",
    ("GET", "/model/schema"): "model.schema",
    ("GET", "/model/versions"): "model.versions",
    ("GET", "/model/versions/{version}"): "model.version",
    ("POST", "/model/effects"): "model.add_effect",
    ("POST", "/model/versions/{version}/activate"): "model.activate",
    ("GET", "/diagnostics"): "diagnostics.get",
    ("GET", "/design"): "design.list",
    ("POST", "/design"): "design.propose",
    ("GET", "/design/{design_id}"): "design.get",
    ("POST", "/design/{design_id}/apply"): "design.apply",
    ("GET", "/study"): "study.get",
    ("POST", "/keys"): "keys.create",
    ("DELETE", "/keys/{key_id}"): "keys.revoke",
}
# operations a study's client has no business calling
NO_CLIENT_METHOD: dict[Operation, str] = {
    ("GET", "/healthz"): "liveness probe for the orchestrator (no key, no study)",
    ("GET", "/readyz"): "readiness probe for the orchestrator (no key, no study)",
    ("GET", "/metrics"): "Prometheus scrape (text format, not JSON)",
    ("POST", "/experiments/import/petab"): "a zip upload of a PEtab problem's files (curl, tools); the client "
                                           "streams datasets with igbt replay",
}
# client methods that are helpers built on the operations above (long-poll loops, streaming)
HELPERS: dict[str, set[Operation]] = {
    "estimate.wait": {("GET", "/estimate")},
    "diagnostics.wait": {("GET", "/diagnostics")},
    "design.wait": {("GET", "/design/{design_id}")},
    "measurements.add_and_wait": {("POST", "/experiments/{experiment_id}/measurements"), ("GET", "/estimate")},
    "measurements.stream": {("POST", "/experiments/{experiment_id}/measurements"), ("GET", "/estimate")},
}

AV1 = case_study_bodies()[0]
# arguments of each call (the same for the sync and the async client), in the order they run; many
# answer 4xx (no estimate yet, an unknown effect, a read… role too low): the request is what counts
CALLS: dict[str, tuple[tuple[Any, ...], dict[str, Any]]] = {
    "experiments.create": ((AV1,), {}),
    "experiments.list": ((), {}),
    "experiments.get": (("AV1",), {}),
    "experiments.replace": (("AV1", AV1), {}),
    "experiments.update_inputs": (("AV1", {"u_S": [[30.0, 48.0, 0.001]]}), {}),
    "experiments.input_history": (("AV1",), {}),
    "measurements.add": (("AV1", [{"t": 1.0, "output": "c_X", "value": 3.1}]), {}),
    "measurements.list": (("AV1",), {}),
    "measurements.exclude": (("AV1", 1, "outlier"), {}),
    "measurements.correct": (("AV1", 1, 3.2), {"reason": "typo"}),
    "estimate.get": ((), {}),
    "experiments.predict": (("AV1",), {}),
    "model.get": ((), {}),
    "model.schema": ((), {}),
    "model.versions": ((), {}),
    "model.version": ((1,), {}),
    "model.add_effect": (("no_such_effect", "r_X"), {}),
    "model.activate": ((1,), {}),
    "diagnostics.get": ((), {}),
    "design.list": ((), {}),
    "design.propose": (("precision", "no_such_criterion"), {}),
    "design.get": ((1,), {}),
    "design.apply": ((1,), {}),
    "study.get": ((), {}),
    "keys.create": (("read",), {}),
    "keys.revoke": (("k_000000000000",), {}),  # no such key: 403 for the write key, the request is what counts
}


def _openapi(app: FastAPI) -> list[tuple[Operation, str]]:
    spec = app.openapi()
    return [((m.upper(), p), op.get("operationId", "")) for p, ops in spec["paths"].items() for m, op in ops.items()]


def _public_methods(client: ig.Client | ig.AsyncClient) -> dict[str, Any]:
    out = {}
    for name, res in vars(client).items():
        if name.startswith("_") or not hasattr(res, "_client"):
            continue
        for attr, _ in inspect.getmembers(type(res), inspect.isfunction):
            if not attr.startswith("_"):
                out[f"{name}.{attr}"] = getattr(res, attr)
    return out


def _template(path: str, ops: list[Operation], method: str) -> Operation | None:
    for m, template in ops:
        if m == method and re.fullmatch(re.sub(r"\{[^}]+\}", "[^/]+", template), path):
            return (m, template)
    return None


@pytest.fixture
def app(tmp_path: Path) -> Iterator[tuple[FastAPI, Study]]:
    settings = Settings(database_url=f"sqlite:///{tmp_path}/igbt.db", inprocess_worker=False, log_level="WARNING",
                        compute_isolation="thread", long_poll_max_seconds=1.0)
    application = create_app(settings)
    yield application, make_study(settings)
    application.state.engine.dispose()


def test_every_operation_is_placed_and_every_placed_operation_exists(app: tuple[FastAPI, Study]) -> None:
    served = dict(_openapi(app[0]))
    unplaced = {f"{m} {p} (operationId {served[(m, p)]})" for m, p in served} - {
        f"{m} {p} (operationId {served[(m, p)]})" for m, p in {*OPERATIONS, *NO_CLIENT_METHOD}}
    assert not unplaced, f"operations without a client method or a reason in NO_CLIENT_METHOD: {sorted(unplaced)}"
    gone = {*OPERATIONS, *NO_CLIENT_METHOD} - set(served)
    assert not gone, f"placed operations the API no longer serves: {sorted(gone)}"
    assert not set(OPERATIONS) & set(NO_CLIENT_METHOD)
    assert len(set(OPERATIONS.values())) == len(OPERATIONS), "one client method per operation"
    for helper, ops in HELPERS.items():
        assert ops <= set(OPERATIONS), helper


@pytest.mark.parametrize("cls", [ig.Client, ig.AsyncClient])
def test_every_client_method_is_an_operation_or_a_helper(cls: type[ig.Client] | type[ig.AsyncClient]) -> None:
    client = cls("http://igbt.test", "igbt_k_x_y")
    methods = _public_methods(client)
    mapped = set(OPERATIONS.values()) | set(HELPERS)
    assert not set(methods) - mapped, f"{cls.__name__} methods placed nowhere: {sorted(set(methods) - mapped)}"
    assert not mapped - set(methods), f"{cls.__name__} lacks {sorted(mapped - set(methods))}"
    if cls is ig.AsyncClient:  # the async client's methods are coroutines (or async iterators)
        for name, fn in methods.items():
            lazy = name == "measurements.stream"  # returns an async iterator of estimates
            assert inspect.iscoroutinefunction(fn) or inspect.isasyncgenfunction(fn) or lazy, name
    assert set(CALLS) == set(OPERATIONS.values())


def _calls(client: ig.Client, seen: list[httpx.Request]) -> dict[str, list[httpx.Request]]:
    sent = {}
    methods = _public_methods(client)
    for name, (args, kwargs) in CALLS.items():
        start = len(seen)
        with contextlib.suppress(ig.IgbtError):
            methods[name](*args, **kwargs)
        sent[name] = seen[start:]
    return sent


async def _acalls(client: ig.AsyncClient, seen: list[httpx.Request]) -> dict[str, list[httpx.Request]]:
    sent = {}
    methods = _public_methods(client)
    for name, (args, kwargs) in CALLS.items():
        start = len(seen)
        with contextlib.suppress(ig.IgbtError):
            await methods[name](*args, **kwargs)
        sent[name] = seen[start:]
    return sent


def _check(sent: dict[str, list[httpx.Request]], app: FastAPI) -> None:
    ops = [op for op, _ in _openapi(app)]
    wrong = {}
    for name, requests in sent.items():
        got = {_template(r.url.path, ops, r.method) for r in requests}
        want = next(op for op, method in OPERATIONS.items() if method == name)
        if got != {want}:
            wrong[name] = (sorted(map(str, got)), want)
    assert not wrong, f"methods that do not send their operation (sent, expected): {wrong}"


def test_each_sync_method_sends_its_operation(app: tuple[FastAPI, Study]) -> None:
    application, study = app
    seen: list[httpx.Request] = []
    http = TestClient(application)
    http.event_hooks = {"request": [seen.append], "response": []}
    with ig.Client(api_key=study.keys["write"], http_client=http, max_retries=0) as client:
        _check(_calls(client, seen), application)
    assert {r.url.path for r in seen} >= {"/model/versions/1/activate", "/model/versions/1", "/model/schema"}


@pytest.mark.anyio
async def test_each_async_method_sends_its_operation(app: tuple[FastAPI, Study]) -> None:
    application, study = app
    seen: list[httpx.Request] = []

    async def record(request: httpx.Request) -> None:
        seen.append(request)

    http = httpx.AsyncClient(transport=httpx.ASGITransport(app=application), base_url="http://igbt.test",
                             event_hooks={"request": [record]})
    async with ig.AsyncClient(api_key=study.keys["write"], http_client=http, max_retries=0) as client:
        _check(await _acalls(client, seen), application)


def test_activate_makes_an_earlier_version_current_and_types_aic_and_bic(app: tuple[FastAPI, Study]) -> None:
    """model.activate against the real app: v2 from an effect, then v1 current again; the versions'
    error entries carry AIC/BIC as typed fields (not extras)."""
    application, study = app
    with ig.Client(api_key=study.keys["write"], http_client=TestClient(application)) as client:
        client.experiments.create(AV1)
        added = client.model.add_effect("haldane", "r_X")
        assert added.version == 2 and client.model.get().version == 2
        back = client.model.activate(1)
        assert isinstance(back, ModelChange) and back.version == 1 and back.data_revision > added.data_revision
        assert client.model.get().version == 1 and client.model.version(2).spec["effects"] == ["haldane(r_X)"]
        assert client.model.schema()["$schema"].startswith("https://json-schema.org/")
        with pytest.raises(ig.NotFoundError) as missing:
            client.model.activate(9)
        assert missing.value.field == "version"
        with pytest.raises(ValueError, match="version"):
            client.model.activate(0)
    for field in ("aic", "bic", "nrmse_total", "nrmse_mean", "objective"):
        assert field in ig.VersionError.model_fields, field
    entry = ig.VersionError.model_validate({"revision": 3, "status": "ok", "objective": 10.0, "nrmse_total": 1.2,
                                            "nrmse_mean": 0.4, "aic": 26.0, "bic": 30.5})
    assert (entry.aic, entry.bic, entry.nrmse_mean) == (26.0, 30.5, 0.4) and not entry.model_extra
