"""``IGBT_NO_AUTH=true`` works as docs/api.md says: ``igbt serve`` then serves one ``default``
study without keys (it used to pass ``no_auth=False`` for an absent ``--no-auth`` flag, silently
overriding the environment), and is still refused unless the host is a loopback address."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx

CLI = [sys.executable, "-c", "import sys; from service.cli import main; sys.exit(main())"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("IGBT_") or k == "IGBT_CACHE_DIR"}
    return env | {"IGBT_LOG_LEVEL": "WARNING"} | extra


@contextmanager
def _serve(tmp: Path, **env: str) -> Iterator[str]:
    port = _free_port()
    proc = subprocess.Popen([*CLI, "serve", "--port", str(port), "--database", f"sqlite:///{tmp}/igbt.db",
                             "--no-worker"], env=_env(**env), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120  # a cold numba cache on a loaded machine
        while True:
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            try:
                if httpx.get(url + "/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "igbt serve did not start"
            time.sleep(0.1)
        yield url
    finally:
        proc.terminate()
        proc.wait(20)


def test_igbt_no_auth_env_serves_the_default_study_without_keys(tmp_path: Path) -> None:
    with _serve(tmp_path, IGBT_NO_AUTH="true") as url:
        study = httpx.get(url + "/study", timeout=10)
        assert study.status_code == 200, study.text
        assert study.json()["name"] == "default" and study.json()["role"] == "admin"
        r = httpx.post(url + "/experiments", timeout=30, json={
            "id": "AV1", "role": "fit", "initial_state": {"c_S": 27.0, "c_X": 3.0, "c_P": 0.0, "V": 1.0},
            "inputs": {"u_S": [[18.0, 48.0, 0.001]]}, "constants": {"c_S_in": 200.0}, "t_end": 48.0})
        assert r.status_code == 201, r.text


def test_without_igbt_no_auth_a_key_is_needed(tmp_path: Path) -> None:
    with _serve(tmp_path, IGBT_NO_AUTH="false") as url:
        r = httpx.get(url + "/study", timeout=10)
        assert r.status_code == 401 and r.json()["error"]["type"] == "unauthorized"


def test_igbt_no_auth_env_refused_off_loopback() -> None:
    out = subprocess.run([*CLI, "serve", "--host", "0.0.0.0", "--port", "1"], env=_env(IGBT_NO_AUTH="true"),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    assert "loopback" in out.stderr
