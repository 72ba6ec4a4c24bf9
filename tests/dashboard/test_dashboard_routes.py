"""The dashboard's routes in-process (no browser): the page and its files, Plotly from the installed
package, the events stream (with its summary of the designs) and the effect library — key-scoped
like the rest of the API; ``/docs`` from the installed package under the same CSP; and the page's
scripts never recompute a verdict the API gives."""

from __future__ import annotations

import json
import re
import threading
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")
from fastapi.testclient import TestClient  # noqa: E402

from service import Settings, create_app, create_key, create_study, designs, store  # noqa: E402
from service.api_docs import ASSETS, assets_dir  # noqa: E402
from service.dashboard import CSP, FILES, STATIC, plotly_js_path  # noqa: E402
from service.db import write_session  # noqa: E402

EXPERIMENT = {"id": "AV1", "initial_state": {"c_S": 27.0, "c_X": 3.0, "c_P": 0.0, "V": 1.0},
              "constants": {"c_S_in": 200.0}, "t_end": 48.0}


class App:
    def __init__(self, tmp: Path) -> None:
        settings = Settings(database_url=f"sqlite:///{tmp}/igbt.db", inprocess_worker=False, log_level="WARNING",
                            compute_isolation="thread", long_poll_max_seconds=1.0, long_poll_interval_seconds=0.05)
        self.study = create_study(settings, "mine", {"model": "fedbatch", "n_sim": 50})
        self.other = create_study(settings, "other", {"model": "fedbatch", "n_sim": 50})
        self.keys = {role: create_key(settings, self.study, role) for role in ("read", "write")}
        self.other_key = create_key(settings, self.other, "write")
        self.client = TestClient(create_app(settings))

    def h(self, key: str) -> dict[str, str]:
        return {"Authorization": f"Bearer {key}"}


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[App]:
    a = App(tmp_path_factory.mktemp("dashboard-routes"))
    yield a
    a.client.close()


def _events(app: App, key: str) -> list[dict[str, Any]]:
    """The state events of one stream (it ends after long_poll_max_seconds, 1 s here)."""
    states = []
    with app.client.stream("GET", "/dashboard/events", headers=app.h(key)) as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        event = None
        for line in r.iter_lines():
            if line.startswith("event:"):
                event = line[6:].strip()
            elif line.startswith("data:") and event == "state":
                states.append(json.loads(line[5:]))
    return states


def test_page_is_served_at_root_without_a_key_with_a_strict_csp(app: App) -> None:
    for path in ("/", "/dashboard"):
        r = app.client.get(path)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
        assert r.headers["content-security-policy"] == CSP and "script-src 'self'" in CSP
        assert "frame-ancestors 'none'" in CSP and r.headers["x-frame-options"] == "DENY"
        assert '/dashboard/vendor/plotly.min.js?v=' in r.text and "{{" not in r.text
        assert 'type="module" src="/dashboard/static/js/app.js"' in r.text
    assert "http://" not in app.client.get("/").text.replace("http://www.w3.org", "")  # nothing external


def test_static_files_are_a_fixed_list(app: App) -> None:
    assert {"style.css", "js/app.js", "js/api.js", "js/live.js", "js/plots.js", "js/util.js", "js/design.js",
            "js/design_plots.js"} <= set(FILES)
    r = app.client.get("/dashboard/static/js/app.js")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/javascript")
    assert app.client.get("/dashboard/static/style.css").headers["content-type"].startswith("text/css")
    for bad in ("nope.js", "../__init__.py", "..%2F__init__.py", "index.html", "js/../../__init__.py"):
        r = app.client.get(f"/dashboard/static/{bad}")
        assert r.status_code == 404 and r.json()["error"]["type"] == "not_found", bad


def test_plotly_comes_from_the_installed_package(app: App) -> None:
    path = plotly_js_path()
    assert path is not None, "plotly (a declared dependency) is not installed"
    assert path.parts[-3:] == ("plotly", "package_data", "plotly.min.js")
    r = app.client.get("/dashboard/vendor/plotly.min.js", headers={"Accept-Encoding": "gzip"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/javascript")
    assert "immutable" in r.headers["cache-control"] and r.headers["content-encoding"] == "gzip"
    assert r.content == path.read_bytes()  # httpx decoded the gzip body
    assert int(r.headers["content-length"]) < path.stat().st_size / 2
    raw = app.client.get("/dashboard/vendor/plotly.min.js", headers={"Accept-Encoding": "identity"})
    assert raw.status_code == 200 and "content-encoding" not in raw.headers and raw.content == path.read_bytes()


def test_dashboard_routes_are_not_in_the_openapi_document(app: App) -> None:
    paths = app.client.get("/openapi.json").json()["paths"]
    assert not [p for p in paths if p == "/" or p.startswith("/dashboard")]


@pytest.mark.parametrize("path", ["/dashboard/events", "/dashboard/effects"])
def test_helpers_need_a_key(app: App, path: str) -> None:
    r = app.client.get(path)
    assert r.status_code == 401 and r.json()["error"]["type"] == "unauthorized"
    r = app.client.get(path, headers=app.h("igbt_k_nope_nope"))
    assert r.status_code == 401 and "invalid" in r.json()["error"]["message"]


def test_events_follow_the_keys_own_study_only(app: App) -> None:
    (first,) = _events(app, app.keys["read"])[:1]
    assert first == {"revision": 0, "model_version": 1, "estimate_revision": None, "estimate_status": None,
                     "estimate_created_at": None, "job_status": None, "diagnose_job": None,
                     "model_versions": 1, "design": None}
    # data posted to ANOTHER study changes nothing in this study's stream
    other = app.h(app.other_key)
    assert app.client.post("/experiments", json=EXPERIMENT, headers=other).status_code == 201
    assert _events(app, app.keys["read"])[0]["revision"] == 0
    assert _events(app, app.other_key)[0]["revision"] == 1
    # this study's own data: the stream reports the new revision and the queued job
    assert app.client.post("/experiments", json=EXPERIMENT, headers=app.h(app.keys["write"])).status_code == 201
    state = _events(app, app.keys["read"])[0]
    assert state["revision"] == 1 and state["job_status"] == "queued" and state["estimate_revision"] is None


def test_events_report_a_change_during_the_stream(app: App) -> None:
    write = app.h(app.keys["write"])
    timer = threading.Timer(0.2, lambda: app.client.post(
        "/experiments/AV1/measurements", json={"measurements": [{"t": 3.0, "output": "c_S", "value": 25.6}]},
        headers=write))
    before = app.client.get("/study", headers=write).json()["revision"]
    timer.start()
    states = _events(app, app.keys["read"])
    timer.join()
    assert [s["revision"] for s in states] == [before, before + 1]


def test_effect_library_lists_applicable_targets(app: App) -> None:
    r = app.client.get("/dashboard/effects", headers=app.h(app.keys["read"]))
    assert r.status_code == 200
    body = r.json()
    effects = {e["name"]: e for e in body["data"]}
    assert body["model_version"] == 1 and body["count"] == len(effects)
    assert "r_X" in effects["haldane"]["targets"] and "c_S" not in effects["haldane"]["targets"]
    assert all({"title", "description", "equation", "kind", "nested"} <= set(e) for e in effects.values())


def test_events_summarise_the_designs(app: App) -> None:
    """``design`` = newest id : its status : count : finished : applied, so the page re-reads
    ``GET /design`` when one is proposed, finishes or is applied (rows written as the route and the
    worker write them: the numerics are not what this test is about)."""
    sessions = app.client.app.state.write_sessions  # type: ignore[attr-defined]
    with write_session(sessions) as s:
        study = store.lock_study(s, app.study)
        first = designs.add_design(s, app.study, study.model_version, study.revision, {"objective": "precision"}, 1)
        pk = first.pk
    assert _events(app, app.keys["read"])[0]["design"] == f"{pk}:queued:1:0:0"
    assert _events(app, app.other_key)[0]["design"] is None  # another study's designs are not this one's
    with write_session(sessions) as s:
        designs.store_result(s, pk, "done", {"design": {}}, None, 0.1, None)
    assert _events(app, app.keys["read"])[0]["design"] == f"{pk}:done:1:1:0"
    with write_session(sessions) as s:
        row = designs.get_design(s, app.study, pk)
        assert row is not None
        row.applied_to = "design_1"
        second = designs.add_design(s, app.study, row.model_version, row.revision, {"objective": "precision"}, 2)
        pk2 = second.pk
    assert _events(app, app.keys["read"])[0]["design"] == f"{pk2}:queued:2:1:1"


def test_docs_is_swagger_ui_from_the_installed_package_under_the_dashboards_csp(app: App) -> None:
    folder = assets_dir()
    assert folder is not None, "fastapi-offline (a declared dependency) is not installed"
    r = app.client.get("/docs")
    assert r.status_code == 200 and r.headers["content-security-policy"] == CSP
    assert r.headers["x-frame-options"] == "DENY"
    assert "<script>" not in r.text and "http" not in r.text  # no inline script, nothing from another host
    for src in re.findall(r'(?:src|href)="([^"]+)"', r.text):
        assert src.startswith("/docs/static/"), src
        assert app.client.get(src).status_code == 200, src
    for name in ASSETS:
        got = app.client.get(f"/docs/static/{name}", headers={"Accept-Encoding": "gzip"})
        assert got.status_code == 200 and got.content == (folder / name).read_bytes(), name
    init = app.client.get("/docs/static/swagger-init.js").text
    assert "validatorUrl: null" in init and "dataset.openapiUrl" in init
    for bad in ("nope.js", "../core.py", "redoc.standalone.js"):
        assert app.client.get(f"/docs/static/{bad}").status_code == 404, bad
    assert app.client.get("/redoc").status_code == 404
    paths = app.client.get("/openapi.json").json()["paths"]
    assert not [p for p in paths if p.startswith("/docs")]


# a verdict of GET /diagnostics recomputed from its numbers (a p-value against a threshold, ΔBIC
# against 10, χ² against α) instead of read from "significant", "adequate", "near_equivalent", "verdict"
RECOMPUTED = re.compile(r"(p_value|\.p\b|alpha|delta_bic|margin_bic|expected|reduced_chi2)\s*(<|<=|>|>=)\s*[0-9.]"
                        r"|[0-9.]\s*(<|<=|>|>=)\s*\w*\.(lr_p_value|chi2_p_value|delta_bic|margin_bic|expected)")


def test_the_page_never_recomputes_a_verdict() -> None:
    found = [f"{path.name}:{i}: {line.strip()}" for path in sorted((STATIC / "js").glob("*.js"))
             for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1) if RECOMPUTED.search(line)]
    assert not found, "\n".join(found)
