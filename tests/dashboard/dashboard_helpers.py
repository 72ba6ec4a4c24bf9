"""Helpers for the dashboard tests: a real server (uvicorn subprocess on 127.0.0.1, temp SQLite)
with the case study streamed in, and headless Debian Chromium driven by Playwright."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "e2e"))
from e2e_helpers import ROOT, Server, service_env  # noqa: E402
from igbt_client import Client  # noqa: E402

from igbt_core.study.casestudy import experiments, load_data  # noqa: E402
from service import Settings, create_key, create_study  # noqa: E402

CHROMIUM = Path(os.environ.get("IGBT_TEST_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
ARTIFACTS = ROOT / "artifacts" / "dashboard"
CONFIG = {"model": "fedbatch", "n_sim": 200, "n_ref": 3}
OUTPUTS = ("c_S", "c_X", "c_P")
AV2_UNTIL = 60.0  # AV2 is streamed up to here: the rest of its run (to 96 h) is the future


def need_browser() -> None:
    """Skip (fail under CI=true) unless Debian's Chromium and Playwright for Python are installed."""
    missing = []
    if not CHROMIUM.exists():
        missing.append(f"{CHROMIUM} (apt-get install -y chromium)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing.append("playwright (pip install playwright; no 'playwright install' needed)")
    if missing:
        message = "dashboard browser tests need " + " and ".join(missing)
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(reason=message)


def sample(name: str, i: int) -> list[dict[str, Any]]:
    """The case study's i-th sample of experiment ``name``: one measurement per output."""
    data = load_data()[name]
    return [{"t": float(data["t"][i]), "output": o, "value": float(data[o][i])} for o in OUTPUTS]


@dataclass
class Stack:
    """The running service with a study; ``posted[(exp, output)]`` counts what was posted."""

    server: Server
    write_key: str
    read_key: str
    client: Client
    revision: int = 0
    posted: dict[tuple[str, str], int] = field(default_factory=dict)

    @property
    def url(self) -> str:
        return self.server.url

    def post(self, exp: str, bodies: list[dict[str, Any]]) -> int:
        ack = self.client.measurements.add(exp, bodies)
        for b in bodies:
            self.posted[(exp, b["output"])] = self.posted.get((exp, b["output"]), 0) + 1
        self.revision = ack.revision
        return ack.revision


@contextmanager
def _served_study(tmp: Path, name: str) -> Iterator[Stack]:
    """A study with write and read keys, served on loopback with its in-process worker (threads)."""
    database_url = f"sqlite:///{tmp}/igbt.db"
    settings = Settings(database_url=database_url)
    study = create_study(settings, name, CONFIG)
    write_key, read_key = create_key(settings, study, "write"), create_key(settings, study, "read")
    env = service_env(database_url, IGBT_COMPUTE_ISOLATION="thread", IGBT_WORKER_POLL_SECONDS="0.1")
    server = Server(env, tmp / "server.log").start()
    client = Client(server.url, write_key, timeout=120.0)
    try:
        yield Stack(server, write_key, read_key, client)
    finally:
        client.close()
        server.stop()


def start_stack(tmp: Path) -> Iterator[Stack]:
    """A study with AV1 (whole run) and AV2 (up to 60 h) streamed in, and its first estimate."""
    with _served_study(tmp, "dashboard") as stack:
        client = stack.client
        for exp in experiments():
            if exp.id in ("AV1", "AV2"):
                body = exp.to_json()
                body.pop("t_out")
                client.experiments.create(body)
        data = load_data()
        samples = sorted((float(t), name, i) for name in ("AV1", "AV2") for i, t in enumerate(data[name]["t"])
                         if not (name == "AV2" and float(t) > AV2_UNTIL))
        for _, name, i in samples:  # sample by sample in time order, as a plant would
            stack.post(name, sample(name, i))
        estimate = client.estimate.wait(stack.revision, timeout=180.0)
        assert estimate.status == "ok", (estimate.status, estimate.error)
        yield stack


# a plant with hidden Pirt maintenance in two substrate-limited fed-batches: maintenance(m_S) and death(m_X)
# explain the data nearly equally (docs/model-improvement.md §6), so the diagnosis has a near-equivalent
# runner-up and queues the discrimination design of the pair
MAINTENANCE_PLANT = {"Y_SX": 5.0, "mu_maxX": 0.2, "K_SX": 6.0, "K_PX": 0.1, "Y_SP": 1.0, "mu_maxP": 0.01,
                     "k_m": 1.0, "k_i": 0.5, "m_s": 0.05}
MAINTENANCE_RUNS = (("F1", 2.0, 2.0, 0.003, "fit"), ("F2", 2.0, 1.0, 0.002, "fit"), ("V1", 2.0, 3.0, 0.004, "validate"))


def maintenance_data(seed: int) -> tuple[list[dict[str, Any]], dict[str, list[dict[str, Any]]]]:
    """Experiment bodies and noisy measurements (Table II noise, ``seed``) of the maintenance plant."""
    import numpy as np

    from igbt_core.discovery import EFFECTS
    from igbt_core.estimation.noise import NoiseModel
    from igbt_core.models import fedbatch
    from igbt_core.simulate import Experiment, simulate
    from igbt_core.simulate.initial_states import extend_experiments

    plant = EFFECTS["maintenance"].apply(fedbatch(), "m_S")
    exps = [Experiment(name, {"c_S": c_s, "c_X": c_x, "c_P": 0.0, "V": 1.0}, 100.0,
                       tuple(float(t) for t in np.arange(5.0, 100.0 + 1e-9, 5.0)), inputs={"u_S": [[0.0, 100.0, u]]},
                       role=role) for name, c_s, c_x, u, role in MAINTENANCE_RUNS]
    res = simulate(plant, np.array([MAINTENANCE_PLANT[n] for n in plant.parameter_names]),
                   extend_experiments(plant, exps))
    rng = np.random.default_rng(seed)
    bodies, rows = [], {}
    for e, exp in enumerate(exps):
        body = exp.to_json()
        body.pop("t_out")
        bodies.append(body)
        tr = res.trajectory(0, e)
        noisy = NoiseModel.case_study().sample({o: tr[o] for o in OUTPUTS}, rng)
        rows[exp.id] = [{"t": float(t), "output": o, "value": max(float(v), 0.0)}
                        for i, t in enumerate(tr["t"]) for o, v in ((o, noisy[o][i]) for o in OUTPUTS)]
    return bodies, rows


def start_maintenance_stack(tmp: Path, seed: int = 1) -> Iterator[Stack]:
    """A study of the fedbatch model on the maintenance plant's F1, F2 (fit) and V1 (validation), an
    estimate after each experiment's data."""
    with _served_study(tmp, "maintenance") as stack:
        client = stack.client
        bodies, rows = maintenance_data(seed)
        for body in bodies:  # one experiment after the other, each with its estimate: the error history
            client.experiments.create(body)
            stack.post(body["id"], rows[body["id"]])
            estimate = client.estimate.wait(stack.revision, timeout=180.0)
            assert estimate.status == "ok", (estimate.status, estimate.error)
        yield stack


def launch(playwright: Any, profile: Path) -> Any:
    """Debian's Chromium, headless, with a fresh user-data-dir; a context with a desktop viewport."""
    return playwright.chromium.launch_persistent_context(
        str(profile), executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True,
        viewport={"width": 1400, "height": 1000}, device_scale_factor=1)


class PageLog:
    """Console errors, page errors and every request URL of a page."""

    def __init__(self, page: Any) -> None:
        self.errors: list[str] = []
        self.requests: list[str] = []
        page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: self.errors.append(f"pageerror: {e}"))
        page.on("request", lambda r: self.requests.append(r.url))

    def unexpected_errors(self, *statuses: int) -> list[str]:
        # the browser logs every non-2xx answer; 401 (no key yet) and 404 (/diagnostics missing) are expected
        expected = tuple(f"status of {s}" for s in (401, 404, *statuses))
        return [e for e in self.errors if not any(x in e for x in expected)]


JS_TRACES = """([id, kind]) => {
  const d = document.getElementById(id);
  if (!d || !d.data) return null;
  return d.data.filter((t) => t.meta && t.meta.kind === kind).map((t) => ({x: Array.from(t.x || []),
    y: Array.from(t.y || []), meta: t.meta, name: t.name}));
}"""

JS_SHAPES = """(id) => {
  const d = document.getElementById(id);
  return d && d.layout ? (d.layout.shapes || []).map((s) => ({name: s.name || null, x0: s.x0, x1: s.x1})) : null;
}"""


def traces(page: Any, div_id: str, kind: str) -> list[dict[str, Any]]:
    return page.evaluate(JS_TRACES, [div_id, kind]) or []


def open_dashboard(page: Any, url: str, key: str | None, experiment: str = "AV1") -> None:
    """Open the page (typing the key in) and wait until ``experiment``'s c_X plot has a prediction."""
    page.goto(url + "/")
    if key is not None:
        page.wait_for_selector("#key-input", state="visible")
        page.fill("#key-input", key)
        page.click("#key-submit")
    page.wait_for_function(
        """(id) => { const d = document.getElementById(id);
                     return d && d.data && d.data.some((t) => t.meta && t.meta.kind === 'prediction'); }""",
        arg=f"fit-{experiment}-c_X", timeout=60_000)


def shot(page: Any, name: str, full_page: bool = True) -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / name
    page.mouse.move(0, 0)  # no hover labels or plot toolbars in the picture
    page.screenshot(path=str(path), full_page=full_page)
    return path


def element_shot(page: Any, selector: str, name: str) -> Path:
    """A screenshot of one section (the sticky header is made static so it covers nothing)."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / name
    page.evaluate("() => { document.querySelector('header.top').style.position = 'static'; }")
    page.mouse.move(0, 0)
    page.locator(selector).screenshot(path=str(path))
    return path
