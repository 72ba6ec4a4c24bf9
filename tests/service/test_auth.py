"""Keys: bound to one study with a role; other studies' resources are 404; no key is 401."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from service_helpers import EXPERIMENT, Env, assert_error, make_settings
from sqlalchemy import select

from service import create_app, create_key
from service.db import read_session
from service.errors import InputValidationError, NotFoundError
from service.models import ApiKey


def test_no_key_and_bad_key_are_401(env: Env) -> None:
    r = env.client.get("/experiments")
    assert_error(r, 401, "unauthorized")
    assert r.headers["WWW-Authenticate"] == "Bearer"
    assert_error(env.client.get("/experiments", headers={"Authorization": "Bearer igbt_k_000000000000_nope"}),
                 401, "unauthorized")
    assert_error(env.client.get("/estimate", headers={"X-API-Key": "garbage"}), 401, "unauthorized")


def test_x_api_key_header_works(env: Env) -> None:
    r = env.client.get("/experiments", headers={"X-API-Key": env.keys["read"]})
    assert r.status_code == 200


def test_read_key_cannot_write(env: Env) -> None:
    before = env.snapshot()
    assert_error(env.post("/experiments", EXPERIMENT, role="read"), 403, "forbidden")
    env.post("/experiments", EXPERIMENT)
    before = env.snapshot()
    r = env.post("/experiments/AV1/measurements", {"measurements": [{"t": 1, "output": "c_S", "value": 1}]},
                 role="read")
    assert_error(r, 403, "forbidden")
    assert_error(env.post("/keys", {"role": "read"}, role="write"), 403, "forbidden")
    assert env.snapshot() == before


def test_key_never_sees_another_study(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    env.post("/experiments/AV1/measurements", {"measurements": [{"t": 1, "output": "c_S", "value": 1}]})
    other = {"Authorization": f"Bearer {env.other_key}"}
    before = env.snapshot()
    for path in ("/experiments/AV1", "/experiments/AV1/measurements", "/experiments/AV1/inputs"):
        assert_error(env.client.get(path, headers=other), 404, "not_found")
    assert_error(env.client.post("/experiments/AV1/measurements", headers=other,
                                 json={"measurements": [{"t": 2, "output": "c_S", "value": 1}]}), 404, "not_found")
    assert_error(env.client.put("/experiments/AV1/inputs", headers=other, json={"inputs": {}}), 404, "not_found")
    assert_error(env.client.post("/experiments/AV1/predict", headers=other, json={}), 404, "not_found")
    assert env.client.get("/experiments", headers=other).json()["count"] == 0
    est = env.client.get("/estimate", headers=other).json()
    assert est["data_revision"] == 0 and est["status"] == "pending"
    # B may use the same experiment id independently
    assert env.client.post("/experiments", headers=other, json=EXPERIMENT).status_code == 201
    assert env.snapshot()["measurements"] == before["measurements"]


def test_admin_issues_keys_and_only_hashes_are_stored(env: Env) -> None:
    r = env.post("/keys", {"role": "read", "label": "dashboard"}, role="admin")
    assert r.status_code == 201
    secret = r.json()["secret"]
    assert env.client.get("/experiments", headers={"Authorization": f"Bearer {secret}"}).status_code == 200
    with read_session(env.app.state.read_sessions) as s:
        rows = s.scalars(select(ApiKey)).all()
        assert len(rows) == 5
        assert all(len(k.secret_sha256) == 64 for k in rows)
        stored = {getattr(k, c.key) for k in rows for c in ApiKey.__table__.columns}
    for key in [*env.keys.values(), env.other_key, secret]:
        assert key not in stored


def test_create_key_errors(env: Env) -> None:
    with pytest.raises(NotFoundError):
        create_key(env.settings, "st_missing", "read")
    with pytest.raises(InputValidationError):
        create_key(env.settings, env.study, "owner")


def test_no_auth_mode_serves_the_default_study(tmp_path) -> None:  # type: ignore[no-untyped-def]
    settings = make_settings(f"sqlite:///{tmp_path}/dev.db", no_auth=True, host="127.0.0.1")
    app = create_app(settings)
    with TestClient(app) as client:
        assert client.post("/experiments", json=EXPERIMENT).status_code == 201
        study = client.get("/study").json()
        assert study["name"] == "default" and study["role"] == "admin"
    again = create_app(settings)  # restarts reuse the same default study
    assert again.state.default_study_id == app.state.default_study_id
