"""The diagnosis on the dashboard, in real headless Chromium against a real server whose worker
diagnoses for real: a plant with hidden maintenance in two substrate-limited fed-batches, where
maintenance(m_S) and death(m_X) are near-equivalent (docs/model-improvement.md §6), so the service
queues the discrimination design of the pair with the diagnosis.

The verdict, the recommendation, the runner-up with its margin, the ΔBICs (two decimals) and the
significance badges must be what the API says; the runner-up's design link selects that design in
"Next experiment"; the error chart plots the mean NRMSE per experiment × output (and the paper's
sum beside it); the labels of overlapping failure windows do not overlap. Screenshots go to
artifacts/dashboard/."""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from dashboard_helpers import (
    PageLog,
    Stack,
    element_shot,
    need_browser,
    open_dashboard,
    start_maintenance_stack,
    traces,
)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    need_browser()
    yield from start_maintenance_stack(tmp_path_factory.mktemp("dashboard-diagnosis"))


@pytest.fixture(scope="module")
def writer_page(browser: Any, stack: Stack) -> Iterator[tuple[Any, PageLog]]:
    page = browser.new_page()
    log = PageLog(page)
    open_dashboard(page, stack.url, stack.write_key, experiment="F1")
    yield page, log
    page.close()


def _api(stack: Stack, path: str) -> Any:
    r = httpx.get(stack.url + path, headers={"Authorization": f"Bearer {stack.read_key}"}, timeout=60.0)
    assert r.status_code == 200, r.text
    return r.json()


def _diagnosis(page: Any, stack: Stack) -> dict[str, Any]:
    """The diagnosis the page shows, once the worker has made it (the page asked for it)."""
    page.wait_for_selector("#recommendation", timeout=400_000)
    diag = _api(stack, "/diagnostics")
    assert diag["status"] == "ok", diag
    return dict(diag)


def test_verdict_recommendation_and_runner_up_margin_as_the_api_says(writer_page: tuple[Any, PageLog],
                                                                      stack: Stack) -> None:
    page, log = writer_page
    diag = _diagnosis(page, stack)
    assert page.get_attribute("#verdict-card", "data-verdict") == diag["verdict"]
    assert "Verdict: " in page.text_content("#verdict") and diag["verdict"] in page.text_content("#verdict code")
    assert page.text_content("#recommendation") == diag["recommendation"]
    best, runner = diag["candidates"][0], diag["runner_up"]
    print(f"best {best['effect']}({best['target']}) ΔBIC {best['delta_bic']:.3f}; runner-up "
          f"{runner['effect']}({runner['target']}) ΔBIC {runner['delta_bic']:.3f}, margin {runner['margin_bic']:.3f}, "
          f"near-equivalent {runner['near_equivalent']}")
    assert runner["near_equivalent"] is True  # the scenario's pair: maintenance vs death

    def dd(key: str) -> str:
        return str(page.text_content(f"#runner-up dd[data-key='{key}']"))

    assert dd("best") == f"{best['effect']}({best['target']}): ΔBIC {best['delta_bic']:.2f}"
    assert dd("runner-up") == f"{runner['effect']}({runner['target']}): ΔBIC {runner['delta_bic']:.2f}"
    assert dd("margin") == (f"{runner['margin_bic']:.2f} BIC behind the best — near-equivalent: the data do not tell "
                            "the two apart")
    assert runner["discrimination"]["hint"] in diag["recommendation"]  # what separates them: said there
    cur = runner["discrimination"]["current"]
    assert dd("difference").startswith(f"they differ by at most {_fmt3(cur['max_difference_sigma'])} σ")
    link = runner["design"]
    assert f"Design #{link['id']}, discrimination {' vs '.join(link['rivals'])}" in dd("design")

    # the candidates: ΔBIC with two decimals, the margin to the next, the badges exactly the API's "significant"
    cands = diag["candidates"]
    rows = page.locator("#candidates-table tbody tr")
    assert rows.count() == len(cands)
    for i, c in enumerate(cands):
        row = rows.nth(i)
        assert (row.get_attribute("data-effect"), row.get_attribute("data-target")) == (c["effect"], c["target"])
        assert float(row.locator("td.dbic").text_content()) == round(c["delta_bic"], 2)
        assert (row.locator(".tag.sig").count() == 1) == (c["significant"] is True), (c["effect"], c["significant"])
        if i + 1 < len(cands):
            gap = cands[i + 1]["delta_bic"] - c["delta_bic"]
            shown = f"{gap:.2f}" if abs(gap) >= 0.005 else "0.00"
            assert row.locator("td.margin").text_content() == (f"+{shown}" if float(shown) > 0 else shown)
    assert rows.first.locator("td.margin").text_content() == f"+{runner['margin_bic']:.2f}"  # the API's margin
    path = element_shot(page, "#diagnosis", "diagnosis.png")
    print(f"screenshot: {path}")
    assert not log.unexpected_errors(), log.errors


def test_runner_up_design_link_selects_that_design_in_next_experiment(writer_page: tuple[Any, PageLog],
                                                                      stack: Stack) -> None:
    page, log = writer_page
    link = _diagnosis(page, stack)["runner_up"]["design"]
    assert page.get_attribute("#runner-up-design", "data-design-id") == str(link["id"])
    page.click("#runner-up-design")
    page.wait_for_function("(id) => document.getElementById('design-result').dataset.designId === String(id)",
                           arg=link["id"])
    assert page.evaluate("() => document.activeElement.id") == "design-result"
    assert "(chosen from the list)" in page.text_content("#design-status")
    page.wait_for_function(
        """(id) => { const c = document.getElementById('design-result');
                     return c.dataset.designId === String(id) && c.dataset.status === 'done'; }""",
        arg=link["id"], timeout=400_000)
    got = _api(stack, f"/design/{link['id']}")
    assert got["status"] == "done" and got["objective"] == "discrimination"
    assert got["request"]["rivals"] == link["rivals"]
    assert page.text_content("#design-head") == f"Design #{link['id']}: discrimination"
    assert page.text_content("#design-rivals-line").startswith(f"Rivals: {' vs '.join(got['result']['rivals'])}.")
    current = page.locator("#design-list-table tr[aria-current='true']")
    assert current.get_attribute("data-design-id") == str(link["id"])
    element_shot(page, "#design-section", "runner-up-design.png")
    assert not log.unexpected_errors(), log.errors


def _finite(table: dict[str, dict[str, float | None]]) -> list[float]:
    return [v for row in table.values() for v in row.values() if isinstance(v, float | int) and math.isfinite(v)]


def test_error_chart_plots_the_mean_nrmse_beside_the_papers_sum(writer_page: tuple[Any, PageLog],
                                                                stack: Stack) -> None:
    """F1, then F2, then V1 were added, each with its estimate: NRMSE_total grows with each experiment's
    outputs; the chart plots the mean per experiment × output (the served nrmse_mean)."""
    page, log = writer_page
    (v1,) = [e for e in _api(stack, "/model/versions")["data"] if e["version"] == 1]
    ok = [e for e in v1["errors"] if e["status"] == "ok"]
    assert len(ok) >= 3
    for e in ok:  # the served figures against the served table
        values = _finite(e["nrmse"])
        assert e["nrmse_total"] == pytest.approx(math.fsum(values), rel=1e-12)
        assert e["nrmse_mean"] == pytest.approx(math.fsum(values) / len(values), rel=1e-12)
        print(f"r{e['revision']}: {len(values)} experiment × output, NRMSE_total {e['nrmse_total']:.3f}, "
              f"mean {e['nrmse_mean']:.3f}")
    page.wait_for_function("(n) => { const d = document.getElementById('errors-chart');"
                           " const t = d && d.data && d.data.find((x) => x.meta && x.meta.kind === 'nrmse');"
                           " return t && t.x.length >= n; }", arg=len(ok), timeout=60_000)
    (mean,) = [t for t in traces(page, "errors-chart", "nrmse") if t["meta"]["version"] == 1]
    (total,) = [t for t in traces(page, "errors-chart", "nrmse-sum") if t["meta"]["version"] == 1]
    assert mean["x"] == total["x"] == [e["revision"] for e in ok]
    assert mean["y"] == [e["nrmse_mean"] for e in ok]
    assert total["y"] == [e["nrmse_total"] for e in ok]
    est = _api(stack, "/estimate")
    meta = page.text_content("#estimate-meta")
    assert f"mean NRMSE = {_fmt3(est['nrmse_mean'])} (Σ {_fmt3(est['nrmse_total'])}" in meta, meta
    row = page.locator("#versions-table tr[data-version='1']")
    assert row.locator("td.nrmse-mean").text_content() == _fmt3(ok[-1]["nrmse_mean"])
    assert row.locator("td.nrmse-total").text_content() == _fmt3(ok[-1]["nrmse_total"])
    element_shot(page, "#errors-chart", "errors-mean-nrmse.png")
    assert not log.unexpected_errors(), log.errors


def _fmt3(x: float) -> str:
    """The page's fmt(x): three significant digits."""
    return f"{float(f'{x:.3g}'):g}" if 1e-3 <= abs(x) < 1e5 else str(x)


JS_LABEL_BOXES = """(id) => [...document.querySelectorAll(`#${id} g.annotation`)]
  .map((g) => ({ text: g.textContent, box: g.getBoundingClientRect().toJSON() }))
  .filter((a) => /^\\d+ /.test(a.text))"""


def _overlap(a: dict[str, float], b: dict[str, float]) -> bool:
    return a["left"] < b["right"] and b["left"] < a["right"] and a["top"] < b["bottom"] and b["top"] < a["bottom"]


def test_labels_of_overlapping_failure_windows_do_not_overlap(browser: Any, stack: Stack) -> None:
    """The real diagnosis with its failures replaced by five windows of F1 that overlap in time (as in
    the user's yeast study): each window's number is readable, and the list names them."""
    page = browser.new_page()
    log = PageLog(page)
    body = copy.deepcopy(_api(stack, "/diagnostics"))
    windows = [(5.0, 60.0, "c_X"), (10.0, 40.0, "c_S"), (12.0, 30.0, "c_P"), (20.0, 70.0, "c_S"), (55.0, 95.0, "c_X")]
    body["failures"] = [{"id": f"fit:{o}@F1:{a}-{b}h", "kind": "time_window", "data": "fit", "output": o,
                         "experiments": ["F1"], "direction": "under-predicted", "mean_residual": 2.0 + 0.1 * i,
                         "t_start": a, "t_end": b, "text": f"{o} under-predicted in F1 from {a:g} h to {b:g} h"}
                        for i, (a, b, o) in enumerate(windows)]
    page.route(f"{stack.url}/diagnostics*", lambda route: route.fulfill(status=200, content_type="application/json",
                                                                        body=json.dumps(body)))
    try:
        open_dashboard(page, stack.url, stack.read_key, experiment="F1")
        page.wait_for_function("() => document.querySelectorAll('#failure-list li').length === 5")
        page.wait_for_function(f"(n) => ({JS_LABEL_BOXES})('resid-F1').length === n", arg=len(windows))
        labels = page.evaluate(JS_LABEL_BOXES, "resid-F1")
        assert sorted(a["text"].split()[0] for a in labels) == ["1", "2", "3", "4", "5"]
        clashes = [(a["text"], b["text"]) for i, a in enumerate(labels) for b in labels[i + 1:]
                   if _overlap(a["box"], b["box"])]
        assert not clashes, clashes
        items = page.locator("#failure-list li")
        for i, (a, b, o) in enumerate(windows):
            assert items.nth(i).get_attribute("data-n") == str(i + 1)
            assert f"{o} under-predicted in F1 from {a:g} h to {b:g} h" in items.nth(i).text_content()
        element_shot(page, "#resid-section", "failure-labels.png")
        assert not log.unexpected_errors(), log.errors
    finally:
        page.close()
