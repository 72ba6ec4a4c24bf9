"""Error bodies everywhere (also for unknown routes and internal errors), health, metrics, OpenAPI."""

from __future__ import annotations

import pytest
from service_helpers import Env, assert_error
from sqlalchemy import create_engine

from service import store


def test_unknown_route_and_method_are_json_errors(env: Env) -> None:
    assert_error(env.client.get("/nope"), 404, "not_found")
    assert_error(env.client.delete("/experiments", headers=env.h()), 405, "method_not_allowed")


def test_internal_error_never_leaks_a_stack_trace(env: Env, monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("secret internals at /srv/db")

    monkeypatch.setattr(store, "list_experiments", broken)
    from fastapi.testclient import TestClient

    client = TestClient(env.app, raise_server_exceptions=False)
    r = client.get("/experiments", headers=env.h("read"))
    err = assert_error(r, 500, "internal_error")
    assert "secret" not in r.text and err["message"] == "internal server error"


def test_a_core_error_leaving_a_route_is_a_422_naming_its_field(env: Env, monkeypatch: pytest.MonkeyPatch) -> None:
    """The one mapping of ``igbt_core.errors`` to HTTP: field and message from the attributes."""
    from igbt_core.errors import SpecError

    def bad(*args: object, **kwargs: object) -> None:
        raise SpecError("unknown symbol: 'q'", field="rates.r_X", token="q")

    monkeypatch.setattr(store, "list_experiments", bad)
    r = env.client.get("/experiments", headers=env.h("read"))
    err = assert_error(r, 422, "validation_error", "rates.r_X")
    assert err["message"] == "unknown symbol: 'q'"


def test_health_ready_metrics(env: Env) -> None:
    assert env.client.get("/healthz").json() == {"status": "ok"}
    ready = env.client.get("/readyz")
    assert ready.status_code == 200 and ready.json()["database"] == "ok"
    text = env.client.get("/metrics").text
    for name in ("igbt_ingest_seconds", "igbt_job_seconds", "igbt_queue_depth", "igbt_http_requests_total"):
        assert name in text
    assert env.client.get("/healthz").headers["x-request-id"]


def test_readyz_reports_unreachable_database(env: Env) -> None:
    env.app.state.read_sessions.configure(bind=create_engine("postgresql+psycopg://nobody@127.0.0.1:1/none"))
    r = env.client.get("/readyz")
    assert r.status_code == 503 and r.json()["database"] == "unreachable"


def test_openapi_has_examples_for_every_route(env: Env) -> None:
    spec = env.client.get("/openapi.json").json()
    schemas = spec["components"]["schemas"]

    def has_example(content: dict) -> bool:
        media = (content.get("application/json") or content.get("text/plain")
                 or content.get("application/octet-stream") or {})
        if "example" in media or "examples" in media:
            return True
        ref = media.get("schema", {}).get("$ref", "")
        return bool(ref) and "examples" in schemas[ref.rsplit("/", 1)[-1]]

    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            ok = op["responses"].get("200") or op["responses"].get("201") or op["responses"].get("202")
            assert ok and has_example(ok["content"]), (method, path)
            if "requestBody" in op:
                assert has_example(op["requestBody"]["content"]), (method, path)
            for code, resp in op["responses"].items():
                if code.startswith(("4", "5")) and code != "422" or code == "422" and "content" in resp:
                    assert has_example(resp["content"]), (method, path, code)
