"""The "Next experiment" panel in real headless Chromium against a real server whose worker computes
the designs (small budgets): proposing from the form, the proposed inputs and sampling times, the
expected CIs before → after matching the API's JSON, a discrimination design against the
diagnosis's best candidate with the rivals' bands parting, applying (and a 409 in the banner), and
a read-only key that sees no form and no apply button. Screenshots go to artifacts/dashboard/."""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from dashboard_helpers import (
    JS_SHAPES,
    PageLog,
    Stack,
    element_shot,
    need_browser,
    open_dashboard,
    start_stack,
    traces,
)

pytestmark = pytest.mark.slow

SMALL = {"samples": "4", "pieces": "2", "budget": "40"}
NUMBER = r"-?\d+(?:\.\d+)?(?:e[+-]?\d+)?"


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    need_browser()
    yield from start_stack(tmp_path_factory.mktemp("dashboard-design"))


@pytest.fixture(scope="module")
def writer_page(browser: Any, stack: Stack) -> Iterator[tuple[Any, PageLog]]:
    page = browser.new_page()
    log = PageLog(page)
    open_dashboard(page, stack.url, stack.write_key)
    yield page, log
    page.close()


def _api(stack: Stack, path: str) -> Any:
    r = httpx.get(stack.url + path, headers={"Authorization": f"Bearer {stack.read_key}"}, timeout=30.0)
    assert r.status_code == 200, r.text
    return r.json()


def _numbers(text: str) -> list[float]:
    return [float(x) for x in re.findall(NUMBER, text)]


def _close(shown: float, value: float) -> bool:
    """The page shows 3 significant digits (4 for estimates)."""
    return shown == pytest.approx(value, rel=5.1e-3, abs=1e-12)


def _propose(page: Any, objective: str, seed: int) -> tuple[int, dict[str, Any]]:
    """Fill the form and propose; returns the id of the queued design and the body the page sent."""
    page.select_option("#design-objective", objective)
    for name, value in SMALL.items():
        page.fill(f"#design-form-{name}", value)
    page.fill("#design-form-seed", str(seed))
    with page.expect_response(lambda r: r.url.endswith("/design") and r.request.method == "POST") as info:
        page.click("#design-propose")
    response = info.value
    assert response.status == 202, response.text()
    assert response.json()["status"] == "queued"
    return int(response.json()["id"]), response.request.post_data_json


def _wait_shown(page: Any, pk: int, timeout: float = 420_000) -> None:
    """Until the panel shows design ``pk`` done (the first one waits for the diagnosis the page asked
    for: the worker runs diagnoses and designs in one lane)."""
    page.wait_for_function(
        """(pk) => { const c = document.getElementById('design-result');
                     return !c.hidden && c.dataset.designId === String(pk) && c.dataset.status === 'done'; }""",
        arg=pk, timeout=timeout)


def _show(page: Any, pk: int) -> None:
    page.click(f"button[data-action='show-design'][data-design-id='{pk}']")
    page.wait_for_function("(pk) => document.getElementById('design-result').dataset.designId === String(pk)", arg=pk)


def test_precision_design_from_the_form(writer_page: tuple[Any, PageLog], stack: Stack) -> None:
    page, log = writer_page
    page.wait_for_function("() => document.getElementById('design-status').textContent.includes('No design yet')")
    assert page.is_visible("#design-form") and page.is_hidden("#design-result")
    assert page.locator("nav.toc a[href='#design-section']").text_content() == "Next experiment"
    page.evaluate("""() => { window.designStates = new Set();
        const node = document.getElementById('design-status');
        new MutationObserver(() => window.designStates.add(node.dataset.state))
          .observe(node, { attributes: true, attributeFilter: ['data-state'] }); }""")
    started = time.monotonic()
    pk, sent = _propose(page, "precision", seed=5)
    assert sent == {"objective": "precision", "criterion": "D", "samples": 4, "pieces": 2, "budget": 40, "seed": 5}
    _wait_shown(page, pk)
    print(f"precision design {pk}: {time.monotonic() - started:.1f} s from the click to the panel")
    assert "queued" in page.evaluate("() => [...window.designStates]")  # the status was shown live
    page.wait_for_function(f"() => document.getElementById('design-action').textContent.startsWith("
                           f"'Design #{pk} is done')")
    got = _api(stack, f"/design/{pk}")
    res, design = got["result"], got["result"]["design"]
    assert got["status"] == "done" and got["seed"] == 5 and got["request"]["budget"] == 40
    assert page.text_content("#design-text") == res["text"]
    assert page.text_content("#design-head") == f"Design #{pk}: precision"
    meta = page.text_content("#design-meta")
    assert "seed 5" in meta and f"{res['evaluations']} candidates" in meta
    gain = page.text_content("#design-numbers dd[data-key='gain vs baseline']")
    assert _close(_numbers(gain)[0], res["gain"])
    crit = page.text_content("#design-numbers dd[data-key='criterion']")
    assert crit.startswith(res["criterion"]) and _close(_numbers(crit)[0], res["criterion_value"])

    # the inputs as steps over the horizon, the sampling times as markers on the time axis
    (u,) = traces(page, "design-inputs", "design-input")
    pieces = design["inputs"]["u_S"]
    assert len(pieces) == 2 and u["x"][0] == 0.0 and u["x"][-1] == design["t_end"]
    for a, _b, v in pieces:
        assert u["y"][u["x"].index(a)] == pytest.approx(v)
    samples = traces(page, "design-inputs", "samples")
    assert {s["meta"]["output"]: s["x"] for s in samples} == design["t_samples"]
    for o, ts in design["t_samples"].items():
        row = page.text_content(f"#design-samples-table tr[data-output='{o}'] td.times")
        assert len(ts) == 4 and all(_close(a, b) for a, b in zip(_numbers(row), ts, strict=True)), (row, ts)
    initial = page.text_content("#design-initial")
    for name, value in design["initial_state"].items():
        m = re.search(rf"{name}\(0\)({NUMBER})", initial)
        assert m and float(m.group(1)) == pytest.approx(value, rel=5.1e-4, abs=1e-12), (name, initial)

    # the expected CIs before → after: the table and the log-axis chart
    rows = page.locator("#design-ci-table tbody tr")
    assert rows.count() == len(res["ci_before"]) == 8
    for name, before in res["ci_before"].items():
        after = res["ci_after"][name]
        row = page.locator(f"#design-ci-table tr[data-parameter='{name}']")
        cells = row.locator("td")
        ci_now, ci_after = _numbers(cells.nth(1).text_content()), _numbers(cells.nth(3).text_content())
        assert all(_close(a, b) for a, b in zip(ci_now[:2], before["ci95"], strict=True)), (name, ci_now)
        assert all(_close(a, b) for a, b in zip(ci_after[:2], after["ci95"], strict=True)), (name, ci_after)
        assert _close(_numbers(row.locator("td.rse-before").text_content())[0], 100 * before["rse"])
        assert _close(_numbers(row.locator("td.rse-after").text_content())[0], 100 * after["rse"])
        flags = cells.nth(6).text_content()
        assert flags == f"{'yes' if before['identifiable'] else 'no'} → {'yes' if after['identifiable'] else 'no'}"
    (before_bars,) = traces(page, "design-ci-chart", "ci-before")
    (after_bars,) = traces(page, "design-ci-chart", "ci-after")
    assert [x for x in before_bars["x"] if x is not None] == [v for c in res["ci_before"].values() for v in c["ci95"]]
    assert [x for x in after_bars["x"] if x is not None] == [v for c in res["ci_after"].values() for v in c["ci95"]]
    for kind, key in (("rse-before", "ci_before"), ("rse-after", "ci_after")):
        (dots,) = traces(page, "design-ci-chart", kind)
        assert dots["x"] == pytest.approx([100 * c["rse"] for c in res[key].values()], rel=1e-12)
    assert any(res["ci_after"][n]["rse"] < res["ci_before"][n]["rse"] for n in res["ci_before"])  # it shrinks
    assert page.is_hidden("#design-discrimination")

    assert page.locator("#design-apply").is_visible()
    assert page.text_content("#design-apply") == f"Apply: create experiment {design['id']}"
    (listed,) = page.locator("#design-list-table tbody tr").all()
    assert listed.get_attribute("data-status") == "done" and listed.locator("td.applied").text_content() == "—"
    element_shot(page, "#design-section", "design-precision.png")
    assert not log.unexpected_errors(), log.errors


def test_discrimination_design_shows_the_rivals_parting(writer_page: tuple[Any, PageLog], stack: Stack) -> None:
    """Rivals from the real diagnosis the page asked for (GET /diagnostics): the current model and the
    best candidate, computed by the worker."""
    page, log = writer_page
    started = time.monotonic()
    page.wait_for_selector("#candidates-table", timeout=400_000)
    print(f"diagnosis shown after {time.monotonic() - started:.1f} s more")
    page.select_option("#design-objective", "discrimination")
    assert page.is_hidden("#design-criterion-box") and page.is_visible("#design-rivals")
    diag = _api(stack, "/diagnostics")
    best = f"{diag['candidates'][0]['effect']}:{diag['candidates'][0]['target']}"
    ticked = page.evaluate("""() => [...document.querySelectorAll('#design-rival-list input:checked')]
                                      .map((i) => i.value)""")
    assert ticked == ["current", best]
    started = time.monotonic()
    pk, sent = _propose(page, "discrimination", seed=2)
    assert sent["rivals"] == ["current", best] and "criterion" not in sent
    _wait_shown(page, pk)
    print(f"discrimination design {pk}: {time.monotonic() - started:.1f} s from the click to the panel")
    got = _api(stack, f"/design/{pk}")
    res = got["result"]
    assert got["request"]["rivals"] == ["current", best] and len(res["rivals"]) == 2
    assert page.is_visible("#design-discrimination") and page.is_hidden("#design-precision")
    sep = page.text_content("#design-numbers dd[data-key='separation (linearised)']")
    assert _close(_numbers(sep)[0], res["separation_sigma"])
    robust = page.text_content("#design-numbers dd[data-key='separation (refitted, robust)']")
    assert _close(_numbers(robust)[0], res["robust_separation_sigma"])
    assert page.locator("#design-bic-table tbody tr").count() == len(res["expected_delta_bic"]) == 2
    for i, b in enumerate(res["expected_delta_bic"]):
        cells = page.locator("#design-bic-table tbody tr").nth(i).locator("td")
        assert _close(_numbers(cells.nth(2).text_content())[0], b["expected"])
    (part,) = res["part_most"]
    assert page.locator("#design-part-most li").count() == 1
    # one plot per output: each rival's mean and its 95 % band, as the API's predictions
    preds = res["predictions"]
    for o in preds[0]["outputs"]:
        div = f"design-pred-{o}"
        bands, means = traces(page, div, "rival-band"), traces(page, div, "rival-mean")
        assert [b["meta"]["rival"] for b in bands] == [m["meta"]["rival"] for m in means] == res["rivals"]
        for p, band, mean in zip(preds, bands, means, strict=True):
            out = p["outputs"][o]
            assert mean["x"] == p["t"] and mean["y"] == out["mean"]
            assert band["y"] == out["upper"] + out["lower"][::-1]  # the band: upper, then lower backwards
            assert all(lo <= hi for lo, hi in zip(out["lower"], out["upper"], strict=True))
        shapes = page.evaluate(JS_SHAPES, div)
        assert [s["x0"] for s in shapes if s["name"] == "sample"] == res["design"]["t_samples"][o]
        marked = [s["x0"] for s in shapes if s["name"] == "part-most"]
        assert marked == ([part["t"]] if o == part["output"] else [])
    (mark,) = traces(page, f"design-pred-{part['output']}", "part-most")
    assert mark["x"] == [part["t"], part["t"]] and mark["meta"]["sigma"] == part["sigma"]
    element_shot(page, "#design-section", "design-discrimination.png")
    assert not log.unexpected_errors(), log.errors


def test_read_only_key_sees_no_form_and_no_apply_button(browser: Any, stack: Stack) -> None:
    page = browser.new_page()
    log = PageLog(page)
    posts: list[str] = []
    page.on("request", lambda r: posts.append(r.url) if r.method == "POST" else None)
    try:
        open_dashboard(page, stack.url, stack.read_key)
        newest = _api(stack, "/design")["data"][-1]
        assert newest["status"] == "done" and newest["applied_to"] is None  # the discrimination design
        _wait_shown(page, newest["id"], timeout=30_000)
        assert page.is_hidden("#design-form")
        assert page.locator("#design-apply").count() == 0
        assert "Not applied yet" in page.text_content("#design-apply-box")
        assert page.locator("#design-list-table tbody tr").count() == 2
        _show(page, newest["id"] - 1)  # the precision design, from the list
        assert page.is_visible("#design-precision") and page.locator("#design-apply").count() == 0
        assert page.locator("#design-list-table tr[aria-current='true']").get_attribute("data-design-id") == str(
            newest["id"] - 1)
        element_shot(page, "#design-section", "design-read-only.png")
        assert not posts, posts
        assert not log.unexpected_errors(), log.errors
    finally:
        page.close()


def test_apply_conflict_is_shown_in_the_banner(writer_page: tuple[Any, PageLog], stack: Stack) -> None:
    """The experiment id the discrimination design would create is taken meanwhile (another client):
    the service's 409 is in the banner, naming the field."""
    page, log = writer_page
    newest = _api(stack, "/design")["data"][-1]
    _show(page, newest["id"])
    design = dict(newest["result"]["design"])
    design.pop("t_samples")
    stack.client.experiments.create(design)
    page.click("#design-apply")
    page.wait_for_selector("#banner", state="visible")
    banner = page.text_content("#banner-text")
    assert f"POST /design/{newest['id']}/apply: already_exists:" in banner and "(field: id)" in banner, banner
    assert "already_exists" in page.text_content("#design-action")
    assert _api(stack, f"/design/{newest['id']}")["applied_to"] is None
    page.click("#banner-close")
    assert not log.unexpected_errors(409), log.errors


def test_apply_creates_the_experiment(writer_page: tuple[Any, PageLog], stack: Stack) -> None:
    page, log = writer_page
    first = _api(stack, "/design")["data"][0]
    _show(page, first["id"])
    design = first["result"]["design"]
    page.click("#design-apply")
    page.wait_for_selector("#design-applied")
    assert page.text_content("#design-applied") == f"Applied: experiment {design['id']} was created from this design."
    assert page.locator("#design-apply").count() == 0
    exps = {e["id"]: e for e in _api(stack, "/experiments")["data"]}
    made = exps[design["id"]]
    assert made["t_end"] == design["t_end"] and made["initial_state"] == design["initial_state"]
    assert made["inputs"] == design["inputs"]
    assert sorted(made["t_out"]) == sorted({t for ts in design["t_samples"].values() for t in ts})
    assert _api(stack, f"/design/{first['id']}")["applied_to"] == design["id"]
    row = page.locator(f"#design-list-table tr[data-design-id='{first['id']}'] td.applied")
    assert row.text_content() == design["id"]
    # the new experiment joins the fit section live (the data revision it bumped)
    page.wait_for_selector(f"article[data-exp='{design['id']}']", timeout=30_000)
    element_shot(page, "#design-section", "design-applied.png")
    # on a phone-sized window the panel does not overflow sideways (wide tables scroll in their card)
    page.set_viewport_size({"width": 420, "height": 900})
    page.wait_for_timeout(1500)
    assert page.evaluate("() => document.documentElement.scrollWidth") <= 420
    page.set_viewport_size({"width": 1400, "height": 1000})
    assert not log.unexpected_errors(409), log.errors


def _u(inputs: dict[str, Any], t: float) -> float:
    return sum(v for a, b, v in inputs.get("u_S", []) if a < t < b)


def test_redesign_replaces_only_the_future_of_the_running_experiment(writer_page: tuple[Any, PageLog],
                                                                     stack: Stack) -> None:
    """AV2 is measured up to 60 h of its 96: the form offers its rest; applying replaces only the
    inputs after its latest measurement."""
    page, log = writer_page
    av2 = _api(stack, "/experiments/AV2")
    assert av2["t_latest"] < av2["t_end"]
    page.select_option("#design-form-experiment", "AV2")
    pk, sent = _propose(page, "precision", seed=7)
    assert sent["experiment_id"] == "AV2"
    _wait_shown(page, pk)
    got = _api(stack, f"/design/{pk}")
    assert got["request"]["experiment_id"] == "AV2"
    assert page.text_content("#design-apply") == "Apply: replace the future inputs of AV2"
    page.click("#design-apply")
    page.wait_for_selector("#design-applied")
    assert page.text_content("#design-applied") == "Applied: the future inputs of experiment AV2 were replaced."
    after = _api(stack, "/experiments/AV2")
    designed = got["result"]["design"]["inputs"]
    t_lock = av2["t_latest"]
    for i in range(40):
        t = t_lock * (i + 0.5) / 40  # the past: as it was run
        assert _u(after["inputs"], t) == pytest.approx(_u(av2["inputs"], t)), t
        t = t_lock + (after["t_end"] - t_lock) * (i + 0.5) / 40  # the future: as designed
        assert _u(after["inputs"], t) == pytest.approx(_u(designed, t)), t
    # the fit section draws AV2's new future feed (the page follows the data revision)
    page.wait_for_function(
        """([t, v]) => { const d = document.getElementById('input-AV2');
                         const u = d && d.data && d.data.find((x) => x.meta && x.meta.kind === 'input');
                         if (!u) return false;
                         let y = null;
                         u.x.forEach((x, i) => { if (x <= t) y = u.y[i]; });
                         return y !== null && Math.abs(y - v) <= 1e-12 + 1e-9 * Math.abs(v); }""",
        arg=[t_lock + 1.0, _u(designed, t_lock + 1.0)], timeout=30_000)
    assert not log.unexpected_errors(409), log.errors


def test_a_failed_design_shows_the_field(writer_page: tuple[Any, PageLog], stack: Stack) -> None:
    """What only the numerics find (no candidate keeps c_X within its bound) is the design's failed
    status with the field, in the status line and when it is chosen from the list."""
    page, log = writer_page
    body = {"objective": "precision", "initial_state": {"c_X": [3.0, 3.0]},
            "constraints": {"bounds": {"c_X": [0.0, 3.05]}}, "samples": 4, "pieces": 2, "budget": 40, "seed": 1}
    r = httpx.post(stack.url + "/design", json=body, headers={"Authorization": f"Bearer {stack.write_key}"})
    assert r.status_code == 202, r.text
    pk = r.json()["id"]
    page.wait_for_function(f"() => document.getElementById('design-status').textContent"
                           f".includes('Design #{pk} failed')", timeout=120_000)
    got = _api(stack, f"/design/{pk}")
    assert got["status"] == "failed" and got["error"]["field"] == "constraints"
    assert f"(field: {got['error']['field']})" in page.text_content("#design-status")
    assert page.get_attribute("#design-status", "data-state") == "failed"
    _show(page, pk)
    assert page.text_content("#design-text") == f"No design: {got['error']['message']} (field: constraints)"
    assert page.is_hidden("#design-setup") and page.locator("#design-apply").count() == 0
    row = page.locator(f"#design-list-table tr[data-design-id='{pk}']")
    assert row.get_attribute("data-status") == "failed"
    assert not log.unexpected_errors(409), log.errors
