"""``igbt bench service``: ingest latency under concurrency and warm vs cold re-identification.

* **ingest**: ``clients`` concurrent HTTP clients over loopback each post ``requests`` small
  measurement batches (3 values) to their own experiment of one study, while the in-process
  worker re-identifies; latency of each ``POST …/measurements`` until its 202 (data durable).
  Open loop (every client posts every ``interval`` s, as instruments do) and closed loop (every
  client posts again as soon as it is answered: the saturation throughput).
* **warm update**: the case study's AV1 and AV2 streamed point by point into a second study;
  for each point the time from the POST to ``GET /estimate?min_revision=R`` returning the
  estimate of that revision (cached screening re-ranked, warm-started multi-start).
* **cold baseline** (same run): a full re-identification per point from scratch (new LHS
  screening, LHS multi-start, no warm start) on the same data, in-process, without HTTP.
"""

from __future__ import annotations

import asyncio
import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from .subprocesses import stop_process

__all__ = ["bench_scale", "bench_service"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _percentiles(values: list[float]) -> dict[str, float]:
    a = np.asarray(values) * 1e3
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p90_ms": float(np.percentile(a, 90)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
        "n": int(a.size),
    }


async def _ingest(
    url: str, key: str, clients: int, requests: int, interval: float | None, tag: str,
    errors: list[str] | None = None,
) -> tuple[list[float], float]:
    """Latencies of every answered post and the wall time. ``interval``: seconds between one
    client's posts (open loop, a lab's instruments); ``None``: each client posts again as soon as
    it is answered (closed loop, saturation). A post that gets no answer (a transport error) is
    appended to ``errors`` and not retried: it is reported, never hidden."""
    headers = {"Authorization": f"Bearer {key}"}
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(base_url=url, headers=headers, timeout=60.0, limits=limits) as http:
        for c in range(clients):
            body = {
                "id": f"{tag}{c}",
                "role": "validate",
                "initial_state": {"c_S": 10.0, "c_X": 1.0, "c_P": 0.0, "V": 1.0},
                "t_end": 1000.0,
            }
            r = await http.post("/experiments", json=body)
            r.raise_for_status()
        latencies: list[float] = []
        rng = np.random.default_rng(0)
        values = rng.uniform(0.1, 10.0, size=(clients, requests, 3))
        offsets = rng.uniform(0.0, interval or 0.0, size=clients)
        t_start = time.perf_counter()

        async def one(c: int) -> None:
            for k in range(requests):
                if interval is not None:
                    due = t_start + offsets[c] + k * interval
                    await asyncio.sleep(max(0.0, due - time.perf_counter()))
                ms = [
                    {"t": float(k + 1), "output": o, "value": float(values[c, k, j])}
                    for j, o in enumerate(("c_S", "c_X", "c_P"))
                ]
                t0 = time.perf_counter()
                try:
                    r = await http.post(f"/experiments/{tag}{c}/measurements", json={"measurements": ms})
                except httpx.TransportError as exc:
                    if errors is None:
                        raise
                    errors.append(f"{type(exc).__name__}: {exc!r}"[:200])
                    continue
                latencies.append(time.perf_counter() - t0)
                if r.status_code != 202:
                    raise RuntimeError(f"ingest failed: {r.status_code} {r.text}")

        await asyncio.gather(*(one(c) for c in range(clients)))
        wall = time.perf_counter() - t_start
    return latencies, wall


@dataclass
class _Server:
    """A service child process on loopback (``python -m service``) with its database and log."""

    url: str
    proc: subprocess.Popen[bytes]
    log: Any
    tmp: Path

    def stop(self) -> None:
        stop_process(self.proc, 20.0)
        self.log.close()


def _start_server(tmp: Path, db: str) -> _Server:
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    env = {
        **os.environ,
        "IGBT_DATABASE_URL": db,
        "IGBT_HOST": "127.0.0.1",
        "IGBT_PORT": str(port),
        "IGBT_LOG_LEVEL": "WARNING",
        "IGBT_LONG_POLL_MAX_SECONDS": "120",
    }
    log = (tmp / "server.log").open("wb")
    proc = subprocess.Popen([sys.executable, "-m", "service"], env=env, stdout=log, stderr=subprocess.STDOUT)
    server = _Server(url, proc, log, tmp)
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                if httpx.get(f"{url}/readyz", timeout=2).status_code == 200:
                    return server
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError(f"service did not start; see {tmp / 'server.log'}")
            time.sleep(0.3)
    except BaseException:
        server.stop()
        raise


def _ingest_latency(url: str, key: str, clients: int, requests: int, interval: float) -> tuple[dict, dict]:
    """Open loop (each client posts every ``interval`` s), then saturation (closed loop)."""
    open_errors: list[str] = []
    latencies, wall = asyncio.run(_ingest(url, key, clients, requests, interval, "open", open_errors))
    ingest = {
        **_percentiles(latencies),
        "interval_s": interval,
        "offered_per_s": clients / interval,
        "achieved_per_s": len(latencies) / wall,
        "transport_errors": len(open_errors),
        "error_examples": open_errors[:3],
    }
    sat_errors: list[str] = []
    latencies, wall = asyncio.run(_ingest(url, key, clients, requests, None, "sat", sat_errors))
    saturation = {**_percentiles(latencies), "throughput_per_s": len(latencies) / wall,
                  "transport_errors": len(sat_errors), "error_examples": sat_errors[:3]}
    return ingest, saturation


Point = tuple[float, str, int]  # (t, experiment id, index of the time point in the data)


def _case_study_points(data: dict[str, Any]) -> list[Point]:
    """The case study's AV1 and AV2 time points in time order."""
    return sorted((float(t), e, i) for e in ("AV1", "AV2") for i, t in enumerate(data[e]["t"]))


def _stream_warm(
    url: str, key: str, exps: list[Any], data: dict[str, Any], points: list[Point]
) -> tuple[list[float], list[float], list[Any]]:
    """Post each point and wait for the estimate of its revision: seconds, compute seconds, Φ."""
    from igbt_core.study import casestudy as cs

    warm, warm_compute, warm_phi = [], [], []
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {key}"}, timeout=150.0) as http:
        for exp in exps:
            body = exp.to_json()
            body.pop("t_out")
            http.post("/experiments", json=body).raise_for_status()
        http.get("/estimate", params={"min_revision": 3, "wait": 120})  # the experiments' revisions
        for t, eid, i in points:
            ms = [{"t": t, "output": o, "value": float(data[eid][o][i])} for o in cs.OUTPUTS]
            t0 = time.perf_counter()
            rev = http.post(f"/experiments/{eid}/measurements", json={"measurements": ms}).json()["revision"]
            est = http.get("/estimate", params={"min_revision": rev, "wait": 120}).json()
            warm.append(time.perf_counter() - t0)
            warm_compute.append(float((est.get("timings") or {}).get("total_s", np.nan)))
            warm_phi.append(est.get("objective"))
    return warm, warm_compute, warm_phi


def _cold_baseline(
    config: dict[str, Any], exps: list[Any], data: dict[str, Any], points: list[Point], cold_points: int,
    warm_phi: list[Any],
) -> tuple[list[float], list[float]]:
    """A full re-identification from scratch (same config, in process) at ``cold_points`` points:
    seconds per point and Φ's relative gap warm − cold."""
    from igbt_core.estimation.online import StudyConfig, reidentify
    from igbt_core.estimation.problem import Measurement
    from igbt_core.study import casestudy as cs

    cfg = StudyConfig.from_json(config)
    idx = np.unique(np.linspace(len(points) // 4, len(points) - 1, cold_points).astype(int))
    cold, gaps = [], []
    for k in idx:
        meas = []
        for t, eid, i in points[: k + 1]:
            meas += [Measurement(eid, t, o, float(data[eid][o][i])) for o in cs.OUTPUTS]
        t0 = time.perf_counter()
        estimate, _ = reidentify(cfg, exps, meas, None)
        cold.append(time.perf_counter() - t0)
        if estimate.objective is not None and warm_phi[k] is not None:
            gaps.append((warm_phi[k] - estimate.objective) / estimate.objective)
    return cold, gaps


def bench_service(
    clients: int = 50, requests: int = 20, cold_points: int = 8, n_sim: int = 500, interval: float = 1.0
) -> dict[str, Any]:
    from igbt_core.study import casestudy as cs

    from .admin import create_key, create_study
    from .settings import Settings

    tmp = Path(tempfile.mkdtemp(prefix="igbt-bench-"))
    db = f"sqlite:///{tmp}/bench.db"
    settings = Settings(database_url=db)
    config = {"model": "fedbatch", "n_sim": n_sim, "n_ref": 5, "seed": 0}
    ingest_study = create_study(settings, "ingest", config)
    stream_study = create_study(settings, "stream", config)
    ingest_key = create_key(settings, ingest_study, "write")
    stream_key = create_key(settings, stream_study, "write")
    data = cs.load_data("noisy")
    exps = cs.experiments()
    points = _case_study_points(data)
    server = _start_server(tmp, db)
    try:
        ingest, saturation = _ingest_latency(server.url, ingest_key, clients, requests, interval)
        warm, warm_compute, warm_phi = _stream_warm(server.url, stream_key, exps, data, points)
    finally:
        server.stop()
    cold, gaps = _cold_baseline(config, exps, data, points, cold_points, warm_phi)
    warm_med = float(np.median(warm[2:]))  # the first updates include the first screening
    cold_med = float(np.median(cold))
    return {
        "ingest": {"clients": clients, "requests_per_client": requests, **ingest},
        "ingest_saturation": {"clients": clients, "requests_per_client": requests, **saturation},
        "warm_update": {
            "median_s": warm_med,
            "p90_s": float(np.percentile(warm[2:], 90)),
            "compute_median_s": float(np.nanmedian(warm_compute[2:])),
            "points": len(warm),
            "first_update_s": float(warm[0]),
        },
        "cold_reidentification": {"median_s": cold_med, "points": len(cold)},
        "speedup_warm_vs_cold": cold_med / warm_med,
        "objective_relative_gap_warm_minus_cold": {
            "median": float(np.median(gaps)) if gaps else None,
            "max": float(np.max(gaps)) if gaps else None,
        },
        "final_objective": warm_phi[-1],
        "config": config,
        "database": "sqlite (WAL, synchronous=FULL)",
    }


# --------------------------------------------------------------------------------- scale
SCALE_CONFIG = {"model": "fedbatch", "n_sim": 40, "n_best": 5, "n_ref": 1, "max_nfev": 20, "seed": 3}


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (Linux ``/proc``; empty elsewhere)."""
    found: list[int] = []
    todo = [pid]
    while todo:
        parent = todo.pop()
        try:
            tids = os.listdir(f"/proc/{parent}/task")
        except OSError:
            continue
        for tid in tids:
            try:
                children = Path(f"/proc/{parent}/task/{tid}/children").read_text().split()
            except OSError:
                continue
            for c in map(int, children):
                if c not in found:
                    found.append(c)
                    todo.append(c)
    return found


class _RssPeak:
    """Samples the largest resident memory of the server's descendants (the compute children)."""

    def __init__(self, pid: int) -> None:
        import threading

        from .executor import rss_mb

        self.pid, self._rss, self.peak_mb = pid, rss_mb, 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.wait(0.2):
            sizes = [self._rss(p) or 0.0 for p in _descendants(self.pid)]
            self.peak_mb = max([self.peak_mb, *sizes])

    def stop(self) -> float:
        self._stop.set()
        self._thread.join(5)
        return self.peak_mb


def _scale_one(n_experiments: int, updates: int, tmp: Path) -> dict[str, Any]:
    """One study of ``n_experiments`` copies of the case study's AV1/AV2 with all their data
    (48 measurements each): the first estimate, then ``updates`` one-point updates (POST → the
    estimate of that revision), with the compute children's peak RSS during the updates."""
    from igbt_core.study.casestudy import experiments, load_data
    from service.settings import Settings

    from .admin import create_key, create_study

    db = f"sqlite:///{tmp}/scale-{n_experiments}.db"
    settings = Settings(database_url=db, inprocess_worker=False)
    study = create_study(settings, f"scale-{n_experiments}", SCALE_CONFIG)
    key = create_key(settings, study, "write")
    server = _start_server(tmp, db)
    templates = {e.id: e.to_json() for e in experiments() if e.id in ("AV1", "AV2")}
    data = load_data()
    outputs = ("c_S", "c_X", "c_P")
    try:
        c = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {key}"}, timeout=600)
        rev = 0
        for k in range(n_experiments):
            name = ("AV1", "AV2")[k % 2]
            body = dict(templates[name], id=f"E{k:03d}")
            body.pop("t_out")
            c.post("/experiments", json=body).raise_for_status()
            ms = [{"t": float(t), "output": o, "value": float(data[name][o][i])}
                  for i, t in enumerate(data[name]["t"]) for o in outputs]
            r = c.post(f"/experiments/E{k:03d}/measurements", json={"measurements": ms})
            r.raise_for_status()
            rev = int(r.json()["revision"])
        t0 = time.monotonic()
        _wait_estimate(c, rev)
        first = time.monotonic() - t0
        peak = _RssPeak(server.proc.pid)
        seconds = []
        for u in range(updates):  # a repeated measurement of AV1's first point, a little later each time
            m = {"t": 3.0 + 0.01 * (u + 1), "output": "c_X", "value": float(data["AV1"]["c_X"][0])}
            t0 = time.monotonic()
            r = c.post("/experiments/E000/measurements", json={"measurements": [m]})
            r.raise_for_status()
            _wait_estimate(c, int(r.json()["revision"]))
            seconds.append(time.monotonic() - t0)
        rss = peak.stop()
        return {"experiments": n_experiments, "measurements": 48 * n_experiments + updates,
                "first_estimate_s": first, "update_s_median": float(np.median(seconds)),
                "update_s": seconds, "compute_rss_peak_mb": rss}
    finally:
        server.stop()


def _wait_estimate(c: httpx.Client, revision: int, limit: float = 1800.0) -> dict[str, Any]:
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        est = c.get("/estimate", params={"min_revision": revision, "wait": 60}).json()
        if est.get("revision") is not None and est["revision"] >= revision:
            return dict(est)
    raise RuntimeError(f"no estimate of revision {revision} within {limit:g} s")


def bench_scale(sizes: tuple[int, ...] = (3, 50, 200), updates: int = 3) -> dict[str, Any]:
    """``igbt bench scale``: update time and compute memory as a study grows (``sizes``
    experiments of 48 measurements each, a light screening config), each on its own server."""
    with tempfile.TemporaryDirectory(prefix="igbt-bench-scale-") as tmp:
        rows = [_scale_one(n, updates, Path(tmp)) for n in sizes]
    return {"config": SCALE_CONFIG, "updates": updates, "rows": rows}
