"""Revoking API keys: ``DELETE /keys/{id}`` (admin of the key's study only), ``igbt admin
revoke-key`` and ``client.keys.revoke``. A revoked key answers 401 from the next request on; the
row stays with when and by whom it was revoked."""

from __future__ import annotations

import json
import subprocess
import sys

import igbt_client as ig
from service_helpers import EXPERIMENT, Env, assert_error
from sqlalchemy import func, select

from service import create_key
from service.db import read_session
from service.models import ApiKey

CLI = [sys.executable, "-c", "import sys; from service.cli import main; sys.exit(main())"]


def _key_id(secret: str) -> str:
    return "k_" + secret.split("_")[2]


def _row(env: Env, key_id: str) -> ApiKey:
    with read_session(env.app.state.read_sessions) as s:
        row = s.get(ApiKey, key_id)
        assert row is not None
        s.expunge(row)
        return row


def _count(env: Env) -> int:
    with read_session(env.app.state.read_sessions) as s:
        return int(s.scalar(select(func.count()).select_from(ApiKey)) or 0)


def test_an_admin_revokes_a_key_of_its_study_and_the_key_gets_401_at_once(env: Env) -> None:
    issued = env.post("/keys", {"role": "write", "label": "lab PC"}, role="admin")
    assert issued.status_code == 201
    key_id, secret = issued.json()["id"], issued.json()["secret"]
    mine = {"Authorization": f"Bearer {secret}"}
    assert env.client.get("/study", headers=mine).status_code == 200
    keys_before = _count(env)

    r = env.client.delete(f"/keys/{key_id}", headers=env.h("admin"))
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["id"] == key_id and body["study_id"] == env.study and body["role"] == "write"
    assert body["label"] == "lab PC" and body["revoked_by"] == _key_id(env.keys["admin"])
    assert body["revoked_at"] and body["created_at"]

    assert_error(env.client.get("/study", headers=mine), 401, "unauthorized")
    assert_error(env.client.post("/experiments", json=EXPERIMENT, headers=mine), 401, "unauthorized")
    # nothing deleted: the row stays, with who and when
    assert _count(env) == keys_before
    row = _row(env, key_id)
    assert row.revoked_at is not None and row.revoked_by == _key_id(env.keys["admin"])
    # again: the same answer, nothing changes
    again = env.client.delete(f"/keys/{key_id}", headers=env.h("admin"))
    assert again.status_code == 200 and again.json() == body
    # the other keys still work
    assert env.client.get("/study", headers=env.h("write")).status_code == 200


def test_only_an_admin_of_the_keys_study_revokes_it(env: Env) -> None:
    victim = _key_id(env.keys["read"])
    other_admin = {"Authorization": f"Bearer {create_key(env.settings, env.other_study, 'admin')}"}
    before = env.snapshot()
    assert_error(env.client.delete(f"/keys/{victim}", headers=env.h("write")), 403, "forbidden")
    assert_error(env.client.delete(f"/keys/{victim}", headers=env.h("read")), 403, "forbidden")
    assert_error(env.client.delete(f"/keys/{victim}"), 401, "unauthorized")
    # another study's admin cannot tell the key exists
    assert_error(env.client.delete(f"/keys/{victim}", headers=other_admin), 404, "not_found", "key_id")
    assert_error(env.client.delete("/keys/k_000000000000", headers=env.h("admin")), 404, "not_found", "key_id")
    assert env.client.get("/study", headers=env.h("read")).status_code == 200
    assert _row(env, victim).revoked_at is None
    assert env.snapshot() == before


def test_an_admin_may_revoke_its_own_key(env: Env) -> None:
    own = _key_id(env.keys["admin"])
    assert env.client.delete(f"/keys/{own}", headers=env.h("admin")).json()["revoked_by"] == own
    assert_error(env.client.post("/keys", json={"role": "read"}, headers=env.h("admin")), 401, "unauthorized")


def test_client_keys_revoke(env: Env) -> None:
    with ig.Client(api_key=env.keys["admin"], http_client=env.client, max_retries=0) as client:
        new = client.keys.create("read", "tmp")
        revoked = client.keys.revoke(new.id)
        assert revoked.id == new.id and revoked.revoked_by == _key_id(env.keys["admin"])
        assert revoked.revoked_at is not None
    with ig.Client(api_key=new.secret, http_client=env.client, max_retries=0) as gone:
        try:
            gone.study.get()
        except ig.AuthenticationError:
            pass
        else:
            raise AssertionError("a revoked key was accepted")


def test_igbt_admin_revoke_key(env: Env) -> None:
    key_id = _key_id(env.keys["write"])
    url = env.settings.database_url
    out = subprocess.run([*CLI, "admin", "revoke-key", "--database", url, "--key", key_id, "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert got["id"] == key_id and got["revoked_by"] == "cli" and got["revoked_at"]
    assert_error(env.client.get("/study", headers=env.h("write")), 401, "unauthorized")
    assert _row(env, key_id).revoked_by == "cli"

    missing = subprocess.run([*CLI, "admin", "revoke-key", "--database", url, "--key", "k_000000000000"],
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode == 2 and "key_id" in missing.stderr, missing.stderr
    # with --study, a key of another study is not found
    other = subprocess.run([*CLI, "admin", "revoke-key", "--database", url, "--key", _key_id(env.keys["read"]),
                            "--study", env.other_study], capture_output=True, text=True, timeout=120)
    assert other.returncode == 2 and "key_id" in other.stderr
    assert env.client.get("/study", headers=env.h("read")).status_code == 200
