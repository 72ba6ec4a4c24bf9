"""``igbt demo``: the service on embedded SQLite with the case study's cultivations streaming in.

The plant that made the data has a substrate inhibition the served model (``fedbatch``) lacks
— the hidden effect the diagnostics are meant to find. The demo starts ``igbt serve --no-auth``
on loopback in a child process, creates AV1 and AV2 (fit) and CV (validation), posts their
measurements in time order in accelerated time and shows every new estimate as it arrives.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx

from .ready import wait_ready
from .subprocesses import stop_process

__all__ = ["run_demo", "measurement_groups"]


def measurement_groups(dataset_dir: Path | None = None) -> tuple[list[dict[str, Any]], list[tuple[float, str, list]]]:
    """Experiment bodies and ``(t, experiment_id, measurements)`` groups in time order."""
    from igbt_core.study.dataset import case_study_dataset, load_dataset

    ds = load_dataset(dataset_dir) if dataset_dir else case_study_dataset()
    groups: dict[tuple[float, str], list[dict[str, Any]]] = {}
    for m in ds.measurements:
        body: dict[str, Any] = {"t": m.t, "output": m.output, "value": m.value}
        if m.sigma is not None:
            body["sigma"] = m.sigma
        groups.setdefault((m.t, m.experiment_id), []).append(body)
    ordered = [(t, e, ms) for (t, e), ms in sorted(groups.items())]
    return ds.experiment_bodies(), ordered


def _table(est: dict[str, Any], posted: int, total: int) -> Any:
    from rich.table import Table

    title = (
        f"estimate r{est.get('revision')} · {est.get('status')} · model v{est.get('model_version')}"
        f" · data posted {posted}/{total}"
    )
    t = Table(title=title, expand=False)
    t.add_column("parameter")
    t.add_column("value", justify="right")
    t.add_column("95 % CI", justify="right")
    t.add_column("tightened bounds", justify="right")
    t.add_column("from")
    for name, p in (est.get("parameters") or {}).items():
        ci = p.get("ci95")
        tb = p.get("tightened_bounds")
        t.add_row(
            name,
            f"{p['value']:.4g}" if p.get("value") is not None else "—",
            f"[{ci[0]:.3g}, {ci[1]:.3g}]" if ci else "—",
            f"[{tb[0]:.3g}, {tb[1]:.3g}]" if tb else "—",
            ",".join(p.get("identifiable_from") or []),
        )
    obj = est.get("objective")
    nrmse = est.get("nrmse_total")
    timings = est.get("timings") or {}
    t.caption = (
        (f"Φ = {obj:.2f}" if obj is not None else "Φ = —")
        + (f" · NRMSE_total = {nrmse:.3f}" if nrmse is not None else "")
        + (f" · update {timings.get('total_s', 0):.2f} s" if timings else "")
    )
    return t


def _stream(
    url: str, speed: float, groups: list[tuple[float, str, list]], bodies: list[dict[str, Any]]
) -> Iterator[tuple[int, dict[str, Any]]]:
    """Create experiments and post groups in accelerated time; yield (posted, estimate) updates."""
    with httpx.Client(base_url=url, timeout=60.0) as http:
        for body in bodies:
            r = http.post("/experiments", json=body)
            if r.status_code not in (201, 409):
                raise RuntimeError(f"POST /experiments failed: {r.status_code} {r.text}")
        last_t = 0.0
        revision = 0
        for i, (t, exp_id, ms) in enumerate(groups, start=1):
            delay = (t - last_t) * 3600.0 / speed
            if delay > 0:
                time.sleep(min(delay, 30.0))
            last_t = max(last_t, t)
            r = http.post(
                f"/experiments/{exp_id}/measurements",
                json={"measurements": ms},
                headers={"Idempotency-Key": f"demo-{exp_id}-{t!r}"},
            )
            if r.status_code != 202:
                raise RuntimeError(f"POST measurements failed: {r.status_code} {r.text}")
            revision = r.json()["revision"]
            est = http.get("/estimate", params={"wait": 0}).json()
            yield i, est
        # the final estimate: wait until it reflects the last revision
        while True:
            est = http.get("/estimate", params={"min_revision": revision, "wait": 30}).json()
            if est.get("revision") is not None and est["revision"] >= revision and est["status"] != "pending":
                yield len(groups), est
                return


def run_demo(
    *,
    port: int = 8000,
    database: str | None = None,
    speed: float = 3600.0,
    until_done: bool = False,
    dataset: Path | None = None,
) -> int:
    """Run the main job; returns the exit code."""
    from rich.console import Console
    from rich.live import Live

    console = Console()
    db = database or "sqlite:///./igbt-demo.db"
    if db.startswith("sqlite:///") and database is None:
        path = Path(db.removeprefix("sqlite:///"))
        for suffix in ("", "-wal", "-shm"):
            Path(str(path) + suffix).unlink(missing_ok=True)  # a fresh demo each time
    url = f"http://127.0.0.1:{port}"
    env = {
        **os.environ,
        "IGBT_DATABASE_URL": db,
        "IGBT_HOST": "127.0.0.1",
        "IGBT_PORT": str(port),
        "IGBT_NO_AUTH": "true",
    }
    log_path = Path("igbt-demo.log").resolve()
    console.print(f"[bold]igbt demo[/] — starting the service on {url} (database {db}, log {log_path}) …")
    log_file = log_path.open("wb")
    proc = subprocess.Popen([sys.executable, "-m", "service"], env=env, stdout=log_file, stderr=subprocess.STDOUT)
    try:
        wait_ready(url, lambda: None if proc.poll() is None else
                   f"the service exited with code {proc.returncode}; see igbt-demo.log", interval=0.3)
        console.print(f"API docs: {url}/docs · OpenAPI: {url}/openapi.json · estimate: {url}/estimate")
        console.print(f"dashboard: {url}/  (open it in a browser; no API key needed in this loopback demo)")
        bodies, groups = measurement_groups(dataset)
        console.print(
            f"streaming {sum(len(g[2]) for g in groups)} measurements of {len(bodies)} cultivations at"
            f" {speed:g}× real time; the plant has a substrate inhibition the model lacks …"
        )
        final: dict[str, Any] = {}
        with Live(console=console, refresh_per_second=4) as live:
            for posted, est in _stream(url, speed, groups, bodies):
                final = est
                live.update(_table(est, posted, len(groups)))
        console.print(
            f"[green]final estimate[/] r{final.get('revision')}: Φ = {final.get('objective')},"
            f" NRMSE_total = {final.get('nrmse_total')}"
        )
        if until_done:
            return 0
        console.print(f"still serving on {url} — Ctrl-C to stop")
        proc.wait()
        return int(proc.returncode or 0)
    except KeyboardInterrupt:
        return 0
    finally:
        stop_process(proc)
        log_file.close()
