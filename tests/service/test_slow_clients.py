"""Slow clients cannot hold connections: raw sockets over loopback sending 1 byte/s get 408 and
are closed once the body (or the headers) are overdue; a long-poll that asked to wait, and a normal
request, are untouched. The service runs under uvicorn with ``service.main.server_options``."""

from __future__ import annotations

import contextlib
import json
import socket
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
from service_helpers import EXPERIMENT, make_settings, uvicorn_in_thread

from service import create_app, create_key, create_study
from service.main import server_options

BODY_TIMEOUT, HEADER_TIMEOUT = 2.0, 2.0


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[int, str]]:
    settings = make_settings(f"sqlite:///{tmp_path}/igbt.db", port=0, request_body_timeout_seconds=BODY_TIMEOUT,
                             request_header_timeout_seconds=HEADER_TIMEOUT, long_poll_max_seconds=10.0)
    study = create_study(settings, "slow", None)
    key = create_key(settings, study, "write")
    app = create_app(settings)
    try:
        with uvicorn_in_thread(app, **server_options(settings)) as port:
            yield port, key
    finally:
        app.state.engine.dispose()


def _trickle(port: int, head: bytes, rest: bytes, seconds: float) -> tuple[bytes, float, int]:
    """Send ``head`` at once, then ``rest`` 1 byte/s; what the server answered, when the server
    closed (s after the first byte) and how many bytes of ``rest`` were sent by then."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=seconds + 5)
    sock.setblocking(True)
    t0 = time.monotonic()
    got = b""
    sent = 0
    with contextlib.closing(sock):
        sock.sendall(head)
        sock.settimeout(1.0)
        while time.monotonic() - t0 < seconds:
            try:
                chunk = sock.recv(65536)
                if not chunk:
                    break  # closed by the server
                got += chunk
                continue
            except TimeoutError:
                pass
            except ConnectionResetError:  # closed while a byte of ours was unread (the answer may be lost)
                break
            if sent < len(rest):
                try:
                    sock.sendall(rest[sent:sent + 1])
                    sent += 1
                except OSError:
                    break
    return got, time.monotonic() - t0, sent


def _status_and_body(raw: bytes) -> tuple[int, dict]:
    head, _, body = raw.partition(b"\r\n\r\n")
    return int(head.split(b" ")[1]), json.loads(body)


def test_a_body_sent_at_one_byte_per_second_gets_408_and_the_connection_closes(served: tuple[int, str]) -> None:
    port, key = served
    body = json.dumps(EXPERIMENT).encode()
    head = (f"POST /experiments HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {key}\r\n"
            f"Content-Type: application/json\r\nContent-Length: {len(body)}\r\n\r\n").encode()
    got, closed_after, sent = _trickle(port, head, body, seconds=BODY_TIMEOUT + 15)
    status, err = _status_and_body(got)
    assert status == 408 and err["error"]["type"] == "request_timeout" and "body" in err["error"]["message"]
    assert BODY_TIMEOUT - 0.5 <= closed_after < BODY_TIMEOUT + 5, closed_after
    assert sent < len(body)
    # nothing was stored, and the service still answers
    r = httpx.get(f"http://127.0.0.1:{port}/experiments", headers={"Authorization": f"Bearer {key}"}, timeout=10)
    assert r.status_code == 200 and r.json()["data"] == []


def test_headers_sent_at_one_byte_per_second_get_408_and_the_connection_closes(served: tuple[int, str]) -> None:
    port, key = served
    head = f"GET /study HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {key}\r\n".encode()
    got, closed_after, sent = _trickle(port, head[:10], head[10:] + b"\r\n", seconds=HEADER_TIMEOUT + 15)
    status, err = _status_and_body(got)
    assert status == 408 and err["error"]["type"] == "request_timeout" and "headers" in err["error"]["message"]
    assert closed_after < HEADER_TIMEOUT + 5, closed_after


def test_many_slow_bodies_at_once_are_all_closed(served: tuple[int, str]) -> None:
    port, key = served
    body = json.dumps(EXPERIMENT).encode()
    head = (f"POST /experiments HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {key}\r\n"
            f"Content-Length: {len(body)}\r\n\r\n").encode()
    with ThreadPoolExecutor(100) as pool:
        results = list(pool.map(lambda _: _trickle(port, head, body, seconds=BODY_TIMEOUT + 20), range(100)))
    # every one closed by the server in time (a reset may swallow the 408 itself)
    assert min(after for _, after, _ in results) >= BODY_TIMEOUT - 0.5
    assert max(after for _, after, _ in results) < BODY_TIMEOUT + 10
    answered = [_status_and_body(got)[0] for got, _, _ in results if got]
    assert answered and set(answered) == {408}


def test_a_long_poll_and_a_kept_alive_connection_are_not_cut(served: tuple[int, str]) -> None:
    port, key = served
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers={"Authorization": f"Bearer {key}"},
                      timeout=30) as client:
        assert client.post("/experiments", json=EXPERIMENT).status_code == 201
        t0 = time.monotonic()
        r = client.get("/estimate", params={"min_revision": 5, "wait": HEADER_TIMEOUT + 2})
        waited = time.monotonic() - t0
        assert r.status_code == 200 and waited >= HEADER_TIMEOUT + 1.5  # it waited as asked
        time.sleep(0.5)
        assert client.get("/study").status_code == 200  # the same kept-alive connection still serves
