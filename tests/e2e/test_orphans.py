"""``igbt serve``'s children die with it: after kill -9 of the server no descendant (the compute
children, the multiprocessing resource tracker) lives on holding the database; and a clean stop
(SIGINT, SIGTERM) after a job leaves nothing to the resource tracker ("leaked semaphore")."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from e2e_helpers import ROOT, free_port

pytestmark = pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads /proc (Linux)")

EXPERIMENT = {"id": "AV1", "role": "fit", "initial_state": {"c_S": 27.0, "c_X": 3.0, "c_P": 0.0, "V": 1.0},
              "inputs": {"u_S": [[18.0, 48.0, 0.001]]}, "constants": {"c_S_in": 200.0}, "t_end": 48.0}
POINTS = [(2.0, 24.5, 3.4, 0.4), (4.0, 21.0, 4.6, 1.1), (6.0, 16.2, 6.3, 2.0), (8.0, 10.1, 8.4, 3.1)]


def _children(pid: int) -> set[int]:
    out: set[int] = set()
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except FileNotFoundError:
        return out
    for tid in tasks:
        with contextlib.suppress(FileNotFoundError, ProcessLookupError):
            out |= {int(c) for c in Path(f"/proc/{pid}/task/{tid}/children").read_text().split()}
    return out


def _descendants(pid: int) -> set[int]:
    found: set[int] = set()
    todo = [pid]
    while todo:
        for child in _children(todo.pop()) - found:
            found.add(child)
            todo.append(child)
    return found


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for a reaper is dead)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


def _serve(tmp_path: Path, **extra: str) -> tuple[subprocess.Popen[bytes], str, Path]:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("IGBT_") or k == "IGBT_CACHE_DIR"}
    env.update(PYTHONPATH=str(ROOT), IGBT_LOG_LEVEL="WARNING", **extra)
    log = tmp_path / "serve.stderr"
    proc = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--no-auth", "--port", str(port),
         "--database", f"sqlite:///{tmp_path}/igbt.db"],
        cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=log.open("wb"))
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        assert proc.poll() is None, log.read_text()[-3000:]
        try:
            if httpx.get(f"{url}/readyz", timeout=1.0).status_code == 200:
                return proc, url, log
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    proc.kill()
    raise AssertionError("igbt serve did not become ready:\n" + log.read_text()[-3000:])


def _run_a_job(url: str) -> None:
    """Post an experiment and data, wait for the estimate (so the compute child exists and ran)."""
    with httpx.Client(base_url=url, timeout=300) as c:
        assert c.post("/experiments", json=EXPERIMENT).status_code == 201
        ms = [{"t": t, "output": o, "value": v} for t, *vals in POINTS
              for o, v in zip(("c_S", "c_X", "c_P"), vals, strict=True)]
        r = c.post("/experiments/AV1/measurements", json={"measurements": ms})
        assert r.status_code == 202, r.text
        rev = r.json()["revision"]
        deadline = time.monotonic() + 300  # a cold compute child compiles its kernels first
        while time.monotonic() < deadline:
            est = c.get("/estimate", params={"min_revision": rev, "wait": 30}).json()
            if est["revision"] == rev:
                return
        raise AssertionError(f"no estimate of revision {rev}: {est}")


# screening on a Dask LocalCluster that the compute child starts: its worker processes too
CLUSTERS = [pytest.param({}, id="local"), pytest.param({"IGBT_DASK_SCHEDULER": "local"}, id="dask")]


@pytest.mark.parametrize("extra", CLUSTERS)
def test_kill_9_of_the_server_leaves_no_process_behind(tmp_path: Path, extra: dict[str, str]) -> None:
    proc, url, log = _serve(tmp_path, **extra)
    try:
        _run_a_job(url)
        family = _descendants(proc.pid)
        assert family, "the compute child should be running"
        names = {Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                 for p in family if _alive(p)}
        assert any("resource_tracker" in n for n in names), names  # the tracker is among them
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(_alive(p) for p in family):
            time.sleep(0.1)
        survivors = {p: Path(f"/proc/{p}/cmdline").read_bytes()[:200] for p in family if _alive(p)}
        assert not survivors, survivors
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


@pytest.mark.parametrize(("signum", "extra"), [
    pytest.param(signal.SIGINT, {}, id="SIGINT"), pytest.param(signal.SIGTERM, {}, id="SIGTERM"),
    pytest.param(signal.SIGINT, {"IGBT_DASK_SCHEDULER": "local"}, id="SIGINT-dask"),  # 12 leaked before
])
def test_a_clean_stop_after_a_job_leaks_no_semaphore(tmp_path: Path, signum: int, extra: dict[str, str]) -> None:
    proc, url, log = _serve(tmp_path, **extra)
    try:
        _run_a_job(url)
        family = _descendants(proc.pid)
        proc.send_signal(signum)
        assert proc.wait(60) in (0, -signum)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    deadline = time.monotonic() + 10  # the resource tracker reports (if it must) as it ends
    while time.monotonic() < deadline and any(_alive(p) for p in family):
        time.sleep(0.1)
    stderr = log.read_text()
    assert "leaked semaphore" not in stderr and "resource_tracker" not in stderr, stderr[-3000:]
    assert not any(_alive(p) for p in family)
