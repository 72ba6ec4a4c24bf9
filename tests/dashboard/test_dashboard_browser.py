"""The dashboard in real headless Chromium against a real server: the fit with its data points and
predictions, live updates, the read-only key, and adding an effect (the error falls).
Screenshots go to artifacts/dashboard/."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from dashboard_helpers import (
    AV2_UNTIL,
    JS_SHAPES,
    OUTPUTS,
    PageLog,
    Stack,
    element_shot,
    need_browser,
    open_dashboard,
    sample,
    shot,
    start_stack,
    traces,
)
from e2e_helpers import Server, service_env


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    need_browser()
    yield from start_stack(tmp_path_factory.mktemp("dashboard"))


@pytest.fixture(scope="module")
def writer_page(browser: Any, stack: Stack) -> Iterator[tuple[Any, PageLog]]:
    page = browser.new_page()
    log = PageLog(page)
    yield page, log
    page.close()


def _state(page: Any) -> dict[str, Any]:
    return page.evaluate("""() => ({...document.getElementById('revision').dataset,
                                    text: document.getElementById('revision').textContent})""")


def test_key_form_then_fit_predictions_residuals_and_estimate(writer_page: tuple[Any, PageLog], stack: Stack) -> None:
    page, log = writer_page
    page.goto(stack.url + "/")
    page.wait_for_selector("#key-input", state="visible")
    assert page.is_hidden("#main")
    page.fill("#key-input", "igbt_k_nope_wrong")
    page.click("#key-submit")
    page.wait_for_function("() => document.getElementById('key-error').textContent.includes('unauthorized')")
    assert "invalid or revoked" in page.text_content("#key-error")
    shot(page, "key-form.png", full_page=False)

    open_dashboard(page, stack.url, stack.write_key)
    assert page.evaluate("() => sessionStorage.getItem('igbt.apiKey')") == stack.write_key
    page.wait_for_function(f"() => document.getElementById('revision').dataset.estimateRevision === '{stack.revision}'")
    state = _state(page)
    assert state["dataRevision"] == str(stack.revision) and state["modelVersion"] == "1", state

    for exp in ("AV1", "AV2"):
        for o in OUTPUTS:
            div = f"fit-{exp}-{o}"
            (meas,) = traces(page, div, "measurement")
            assert len(meas["x"]) == stack.posted[(exp, o)], (div, len(meas["x"]))
            (pred,) = traces(page, div, "prediction")
            assert len(pred["x"]) > 50 and all(v is not None for v in pred["y"])
            (band,) = traces(page, div, "band")
            assert len(band["x"]) == 2 * len(pred["x"])
            assert pred["x"][-1] >= (96.0 if exp == "AV2" else 48.0)
    # AV2: the future after the latest measurement (60 h) is shaded up to its t_end (96 h)
    shapes = page.evaluate(JS_SHAPES, "fit-AV2-c_X")
    (future,) = [s for s in shapes if s["name"] == "future"]
    assert future["x0"] == AV2_UNTIL and future["x1"] >= 96.0
    assert not [s for s in page.evaluate(JS_SHAPES, "fit-AV1-c_X") if s["name"] == "future"]  # AV1 ran to its end
    # AV2's feed (u_S from 18 h) as a step function
    (u,) = traces(page, "input-AV2", "input")
    assert 0.001 in u["y"] and u["y"][0] == 0.0

    # residuals: one standardized residual per measurement, |r| small for most
    for exp in ("AV1", "AV2"):
        res = traces(page, f"resid-{exp}", "residual")
        assert {r["meta"]["output"] for r in res} == set(OUTPUTS)
        assert sum(len(r["y"]) for r in res) == sum(stack.posted[(exp, o)] for o in OUTPUTS)
        values = [abs(v) for r in res for v in r["y"]]
        assert sorted(values)[len(values) // 2] < 3.0
    diag = page.text_content("#diag-summary")
    assert any(x in diag for x in ("not available yet", "being computed", "adequate")), diag

    # the estimate: Fig. 1-like bounds chart, the parameter table, M_id
    (est,) = traces(page, "params-chart", "estimate")
    assert len(est["x"]) == 8 and all(v > 0 for v in est["x"])
    assert len(traces(page, "params-chart", "prior")[0]["x"]) == 3 * 8
    assert page.locator("#params-table tbody tr").count() == 8
    assert page.locator("#mid-table tbody tr").count() == 3
    assert page.locator("#mid-table td.on").count() > 0
    # the error history: version 1 with the revisions' NRMSE
    (v1,) = traces(page, "errors-chart", "nrmse")
    assert v1["meta"]["version"] == 1 and len(v1["y"]) >= 1

    assert page.is_enabled("#effect-add")  # write key
    shot(page, "overview.png")
    element_shot(page, "#fit-section", "fit.png")
    element_shot(page, "#resid-section", "residuals.png")
    element_shot(page, "#estimate-section", "estimate.png")
    # responsive: on a phone-sized window nothing overflows sideways (wide tables scroll in their card)
    page.set_viewport_size({"width": 420, "height": 900})
    page.wait_for_timeout(1500)
    assert page.evaluate("() => document.documentElement.scrollWidth") <= 420
    page.evaluate("() => document.getElementById('fit-section').scrollIntoView()")
    shot(page, "narrow.png", full_page=False)
    page.set_viewport_size({"width": 1400, "height": 1000})
    requests = [u for u in log.requests if not u.startswith(stack.url + "/")]
    assert not requests, f"requests outside the service: {requests}"
    assert not log.unexpected_errors(), log.errors


def test_live_update_adds_the_point_and_the_new_estimate(writer_page: tuple[Any, PageLog], stack: Stack) -> None:
    page, log = writer_page
    before = len(traces(page, "fit-AV2-c_X", "measurement")[0]["x"])
    old_revision = stack.revision
    revision = stack.post("AV2", sample("AV2", 10))  # t = 66 h, while the page is open
    assert revision > old_revision
    started = time.monotonic()
    page.wait_for_function(
        """(n) => { const d = document.getElementById('fit-AV2-c_X');
                    const m = d.data.find((t) => t.meta && t.meta.kind === 'measurement');
                    return m && m.x.length === n; }""", arg=before + 1, timeout=30_000)
    data_seen = time.monotonic() - started
    page.wait_for_function(f"() => document.getElementById('revision').dataset.estimateRevision === '{revision}'",
                           timeout=120_000)
    (meas,) = traces(page, "fit-AV2-c_X", "measurement")
    assert 66.0 in meas["x"]
    shapes = page.evaluate(JS_SHAPES, "fit-AV2-c_X")
    assert [s["x0"] for s in shapes if s["name"] == "future"] == [66.0]
    assert _state(page)["dataRevision"] == str(revision)
    assert data_seen < 10.0, f"the point took {data_seen:.1f} s to appear"
    element_shot(page, "article[data-exp='AV2']", "live-update.png")
    assert not log.unexpected_errors(), log.errors


def test_read_only_key_cannot_add_an_effect(browser: Any, stack: Stack) -> None:
    page = browser.new_page()  # a new tab: its own sessionStorage
    log = PageLog(page)
    posts: list[str] = []
    page.on("request", lambda r: posts.append(r.url) if r.method == "POST" else None)
    _mock_diagnostics(page, stack.url)  # ranked candidates with "add" buttons
    try:
        open_dashboard(page, stack.url, stack.read_key)
        page.wait_for_selector("#candidates-table")
        page.wait_for_function("() => document.querySelectorAll('#effect-select option').length > 0")
        assert "key role: read" in page.text_content("#study-line")
        assert page.is_visible("#role-note") and "read role" in page.text_content("#role-note")
        assert page.is_disabled("#effect-add")
        buttons = page.locator("button[data-action='add-effect']")
        assert buttons.count() == len(DIAGNOSTICS["candidates"])
        for i in range(buttons.count()):
            assert buttons.nth(i).is_disabled()
        buttons.first.click(force=True)  # even forced, a disabled button sends nothing
        page.locator("#effect-add").click(force=True)
        page.wait_for_timeout(500)
        assert not [u for u in posts if u.endswith("/model/effects")]
        element_shot(page, "#improve-section", "read-only.png")
        assert not log.unexpected_errors(), log.errors
    finally:
        page.close()


def test_add_effect_new_version_with_lower_error(writer_page: tuple[Any, PageLog], stack: Stack) -> None:
    page, log = writer_page
    # wait for the ranking of GET /diagnostics (a worker's diagnose job) unless the route is missing
    page.wait_for_function("""() => { const s = document.getElementById('diag-summary').textContent;
                                      return !s.includes('Diagnostics:') && !s.includes('being computed'); }""",
                           timeout=240_000)
    buttons = page.locator("button[data-action='add-effect']")
    if buttons.count():  # the badges are the API's "significant", never a p-value rule of the page's own
        diag = httpx.get(f"{stack.url}/diagnostics", headers={"Authorization": f"Bearer {stack.read_key}"}).json()
        rows = page.locator("#candidates-table tbody tr")
        assert rows.count() == len(diag["candidates"])
        for i, c in enumerate(diag["candidates"]):
            assert rows.nth(i).get_attribute("data-effect") == c["effect"]
            assert (rows.nth(i).locator(".tag.sig").count() == 1) == (c["significant"] is True), c
        low_p = [(c["effect"], c["target"], c["lr_p_value"]) for c in diag["candidates"]
                 if not c["significant"] and c["lr_p_value"] is not None and c["lr_p_value"] < 0.01]
        print(f"not significant by the API although p < 0.01 (no badge): {low_p}")
    if buttons.count():  # the best-ranked candidate from GET /diagnostics
        effect = buttons.first.get_attribute("data-effect")
        buttons.first.click()
    else:  # no diagnostics: the library form (substrate inhibition of growth: what the plant has)
        effect = "haldane"
        page.select_option("#effect-select", "haldane")
        page.select_option("#target-select", "r_X")
        page.click("#effect-add")
    page.wait_for_function("() => document.getElementById('revision').dataset.modelVersion === '2'", timeout=30_000)
    page.wait_for_function(
        """() => { const d = document.getElementById('errors-chart');
                   const v = d.data.filter((t) => t.meta && t.meta.kind === 'nrmse');
                   return v.length >= 2 && v[1].y.length >= 1; }""", timeout=300_000)
    v1, v2 = traces(page, "errors-chart", "nrmse")[:2]
    assert v2["meta"]["version"] == 2 and v2["y"][-1] < v1["y"][-1], (effect, v1["y"], v2["y"])
    (bars,) = traces(page, "errors-chart", "objective")
    assert bars["y"][1] < bars["y"][0]
    page.wait_for_function("() => document.getElementById('revision').dataset.estimateRevision !== ''")
    page.wait_for_function("() => document.getElementById('effect-status').textContent.includes('is fitted')")
    shot(page, "after-effect.png")
    element_shot(page, "#improve-section", "improve.png")
    # and back: v1 made current again from the versions table
    back = page.locator("#versions-table button[data-action='activate-version']")
    assert back.count() == 1 and back.get_attribute("data-version") == "1"
    back.click()
    page.wait_for_function("() => document.getElementById('revision').dataset.modelVersion === '1'", timeout=30_000)
    page.wait_for_function("() => document.getElementById('effect-status').textContent.includes('v1 is current')")
    page.wait_for_function("""() => [...document.querySelectorAll('#versions-table tbody th')]
                                     .some((th) => th.textContent === 'v1 (current)')""", timeout=30_000)
    assert httpx.get(f"{stack.url}/model", headers={"Authorization": f"Bearer {stack.read_key}"}).json()["version"] == 1
    assert not log.unexpected_errors(), log.errors


def test_no_auth_dev_mode_needs_no_key(browser: Any, tmp_path: Path) -> None:
    env = service_env(f"sqlite:///{tmp_path}/igbt.db", IGBT_NO_AUTH="true", IGBT_INPROCESS_WORKER="false")
    server = Server(env, tmp_path / "server.log").start()
    page = browser.new_page()
    try:
        page.goto(server.url + "/")
        page.wait_for_selector("#main", state="visible")
        page.wait_for_function("() => document.getElementById('live').dataset.state === 'live'")
        assert page.is_hidden("#key-panel") and page.is_hidden("#key-button")
        assert "no key needed" in page.text_content("#study-line")
        assert page.is_visible("#mode")
        page.wait_for_function("() => document.getElementById('fit').textContent.includes('No experiments yet')")
    finally:
        page.close()
        server.stop()


# GET /diagnostics as docs/api.md describes it (keys as the contract names them, and the variants the
# page also reads: "experiments", "window", "mean_residual", "text")
DIAGNOSTICS = {
    "adequate": False,
    "summary": "The model is not adequate: c_S is under-predicted in AV1 at 6–15 h and c_X in AV2 at 24–48 h.",
    "failures": [
        {"experiment": "AV2", "output": "c_X", "t_start": 24.0, "t_end": 48.0, "mean_sigma": 1.8,
         "description": "c_X under-predicted by 1.8 σ on average in AV2 from 24 h to 48 h"},
        {"experiments": ["AV1"], "output": "c_S", "window": [6.0, 15.0], "mean_residual": 2.1,
         "direction": "under-predicted", "text": "c_S under-predicted in AV1 from 6 h to 15 h"},
    ],
    "candidates": [
        {"effect": "haldane", "target": "r_X", "delta_objective": -30.2, "lr_p_value": 1.2e-7, "delta_aic": -28.2,
         "delta_bic": -25.6, "validation_nrmse_change": -0.12,
         "new_parameters": {"K_I_r_X": {"value": 12.3, "ci95": [5.1, 29.8]}}},
        {"effect": "death", "target": "m_X", "delta_objective": -3.1, "lr_p_value": 0.08, "delta_aic": -1.1,
         "delta_bic": 0.6, "validation_nrmse_change": 0.01, "new_parameters": {"k_d": {"value": 0.002, "ci95": None}}},
    ],
}


def _mock_diagnostics(page: Any, url: str) -> None:
    page.route(f"{url}/diagnostics", lambda route: route.fulfill(status=200, content_type="application/json",
                                                                 body=json.dumps(DIAGNOSTICS)))


def test_diagnostics_failures_candidates_and_api_errors(browser: Any, stack: Stack) -> None:
    """The page against the GET /diagnostics contract (served by the test: the route is new), and an
    error answer of POST /model/effects shown from its error body."""
    page = browser.new_page()
    log = PageLog(page)
    _mock_diagnostics(page, stack.url)
    sent: list[Any] = []

    def effects(route: Any) -> None:
        sent.append(route.request.post_data_json)
        route.fulfill(status=409, content_type="application/json", body=json.dumps(
            {"error": {"type": "conflict", "message": "the model already has this effect", "field": "target"}}))

    page.route(f"{stack.url}/model/effects", effects)
    try:
        open_dashboard(page, stack.url, stack.write_key)
        page.wait_for_selector("#candidates-table")
        assert "not adequate" in page.text_content("#adequacy")
        assert "under-predicted in AV1" in page.text_content("#diag-text")
        assert page.locator("#failure-list li").count() == 2
        failures = {exp: [(s["x0"], s["x1"]) for s in page.evaluate(JS_SHAPES, f"resid-{exp}")
                          if s["name"] == "failure"] for exp in ("AV1", "AV2")}
        assert failures == {"AV1": [(6.0, 15.0)], "AV2": [(24.0, 48.0)]}
        rows = page.locator("#candidates-table tbody tr")
        assert rows.count() == 2 and rows.first.get_attribute("data-effect") == "haldane"
        assert "K_I_r_X = 12.3 [5.1, 29.8]" in rows.first.text_content()
        assert "null" not in page.text_content("#candidates") and page.locator("#candidates-more").count() == 0
        element_shot(page, "#resid-section", "residuals-with-diagnostics.png")
        page.locator("button[data-action='add-effect']").first.click()
        page.wait_for_function("() => document.getElementById('effect-status').textContent.includes('conflict')")
        assert sent == [{"effect": "haldane", "target": "r_X"}]
        status = page.text_content("#effect-status")
        assert "conflict: the model already has this effect (field: target)" in status
        element_shot(page, "#improve-section", "candidates.png")
        assert not log.unexpected_errors(409), log.errors
    finally:
        page.close()


def test_without_the_events_route_the_page_long_polls_the_estimate(browser: Any, stack: Stack) -> None:
    page = browser.new_page()
    log = PageLog(page)
    page.route(f"{stack.url}/dashboard/events", lambda route: route.fulfill(
        status=404, content_type="application/json",
        body=json.dumps({"error": {"type": "not_found", "message": "Not Found", "field": None}})))
    polls: list[str] = []
    page.on("request", lambda r: polls.append(r.url) if "/estimate?min_revision=" in r.url else None)
    try:
        open_dashboard(page, stack.url, stack.read_key)
        page.wait_for_function("() => document.getElementById('live').dataset.state === 'polling'")
        (meas,) = traces(page, "fit-AV2-c_X", "measurement")
        assert len(meas["x"]) == stack.posted[("AV2", "c_X")]
        revision = stack.client.study.get().revision  # (an added effect bumps it too)
        stack.client.estimate.wait(revision, timeout=120.0)
        page.wait_for_function(f"() => document.getElementById('revision').dataset.estimateRevision === "
                               f"'{revision}'", timeout=60_000)
        page.wait_for_timeout(300)
        assert polls and polls[-1].endswith(f"min_revision={revision + 1}&wait=25"), polls
        assert not log.unexpected_errors(), log.errors
    finally:
        page.close()
