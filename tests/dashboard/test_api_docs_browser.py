"""``/docs`` (Swagger UI) in real headless Chromium against a real server, with every request that is
not to the service refused and recorded: the page renders every operation of the OpenAPI document
from the installed package's files, under the dashboard's CSP, with no CSP violation, and "Try it
out" reaches the service. Screenshots go to artifacts/docs/."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
import pytest
from dashboard_helpers import need_browser
from e2e_helpers import ROOT, Server, service_env

pytestmark = pytest.mark.slow

ARTIFACTS = ROOT / "artifacts" / "docs"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    need_browser()
    tmp = tmp_path_factory.mktemp("api-docs")
    env = service_env(f"sqlite:///{tmp}/igbt.db", IGBT_INPROCESS_WORKER="false")
    server = Server(env, tmp / "server.log").start()
    try:
        yield server
    finally:
        server.stop()


class Offline:
    """Refuses every request that leaves the service's origin and records it; records console
    errors (a CSP violation is one) and page errors."""

    def __init__(self, page: Any, origin: str) -> None:
        self.outside: list[str] = []
        self.inside: list[str] = []
        self.errors: list[str] = []
        self.origin = origin

        def route(r: Any) -> None:
            url = r.request.url
            if url.startswith(origin + "/") or url.startswith("data:") or url.startswith("blob:"):
                self.inside.append(url)
                r.continue_()
            else:
                self.outside.append(url)
                r.abort("internetdisconnected")

        page.route("**/*", route)
        page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: self.errors.append(f"pageerror: {e}"))
        page.on("websocket", lambda w: self.outside.append(w.url))


def _operations(server: Server) -> list[tuple[str, str]]:
    spec = httpx.get(server.url + "/openapi.json").json()
    return [(m.upper(), p) for p, ops in spec["paths"].items() for m in ops]


def _shot(page: Any, name: str) -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / name
    page.mouse.move(0, 0)
    page.screenshot(path=str(path), full_page=False)
    return path


def test_swagger_ui_renders_every_operation_offline(browser: Any, server: Server) -> None:
    page = browser.new_page()
    net = Offline(page, server.url)
    try:
        response = page.goto(server.url + "/docs")
        assert response is not None and response.status == 200
        assert "script-src 'self'" in response.headers["content-security-policy"]
        ops = _operations(server)
        page.wait_for_function("(n) => document.querySelectorAll('.opblock').length === n", arg=len(ops),
                               timeout=60_000)
        shown = page.evaluate("""() => [...document.querySelectorAll('.opblock')].map((b) => [
            b.querySelector('.opblock-summary-method').textContent.trim(),
            b.querySelector('.opblock-summary-path').getAttribute('data-path')])""")
        assert sorted(map(tuple, shown)) == sorted(ops)
        assert page.text_content(".info .title").startswith("igbt")
        _shot(page, "swagger-offline.png")

        # "Try it out" on GET /healthz: the request goes to this service (connect-src 'self')
        block = page.locator(".opblock", has=page.locator("[data-path='/healthz']"))
        block.locator(".opblock-summary").click()
        block.locator("button.try-out__btn").click()
        block.locator("button.execute").click()
        live = block.locator(".live-responses-table tbody .response-col_status")
        live.first.wait_for(timeout=30_000)
        status = live.first.text_content().strip()
        assert status == "200", status
        assert '"status": "ok"' in block.locator(".live-responses-table tbody .microlight").first.text_content()
        _shot(page, "swagger-try-it-out.png")

        assert not net.outside, f"requests outside the service: {net.outside}"
        assert any(urlsplit(u).path == "/docs/static/swagger-ui-bundle.js" for u in net.inside)
        assert not net.errors, "\n".join(net.errors)
    finally:
        page.close()


def test_redoc_is_not_served(server: Server) -> None:
    """ReDoc would load its logo from another host and its search worker from a blob: URL."""
    assert httpx.get(server.url + "/redoc").status_code == 404
