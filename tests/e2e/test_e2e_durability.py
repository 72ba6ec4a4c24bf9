"""kill -9 the server while clients post: every acknowledged (202) measurement survives."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import httpx
from e2e_helpers import Server, service_env

from service import Settings, create_key, create_study

EXPERIMENT = {"id": "AV1", "initial_state": {"c_S": 27.0, "c_X": 3.0, "c_P": 0.0, "V": 1.0},
              "constants": {"c_S_in": 200.0}, "t_end": 48.0}


def test_acknowledged_measurements_survive_kill_9(database_url: str, tmp_path: Path) -> None:
    settings = Settings(database_url=database_url, inprocess_worker=False)
    study = create_study(settings, "durable", None)
    headers = {"Authorization": f"Bearer {create_key(settings, study, 'write')}"}
    env = service_env(database_url, IGBT_INPROCESS_WORKER="false")
    server = Server(env, tmp_path / "server.log").start()
    acked: list[tuple[float, float]] = []
    errors: list[str] = []
    stop = threading.Event()
    try:
        assert httpx.post(f"{server.url}/experiments", json=EXPERIMENT, headers=headers).status_code == 201

        def client(k: int) -> None:
            with httpx.Client(base_url=server.url, headers=headers, timeout=5.0) as c:
                i = 0
                while not stop.is_set():
                    t = k * 10_000 + i
                    m = {"t": float(t), "output": "c_S", "value": float(i)}
                    try:
                        r = c.post("/experiments/AV1/measurements", json={"measurements": [m]},
                                   headers={"Idempotency-Key": f"c{k}-{i}"})
                    except httpx.HTTPError:
                        return  # the server died mid-request: not acknowledged
                    if r.status_code == 202:
                        acked.append((float(t), float(i)))
                    else:
                        errors.append(r.text)
                    i += 1

        threads = [threading.Thread(target=client, args=(k,)) for k in range(4)]
        for th in threads:
            th.start()
        deadline = time.monotonic() + 30
        while len(acked) < 60 and time.monotonic() < deadline:
            time.sleep(0.01)
        server.kill9()  # mid-way: clients are still posting
        stop.set()
        for th in threads:
            th.join(10)
        assert len(acked) >= 60 and not errors, errors[:3]
        server = Server(env, tmp_path / "server.log").start()  # restart on the same database
        stored = httpx.get(f"{server.url}/experiments/AV1/measurements", headers=headers).json()["data"]
        have = {(m["t"], m["value"]) for m in stored}
        missing = set(acked) - have
        assert not missing, f"{len(missing)} acknowledged measurements lost"
        study_now = httpx.get(f"{server.url}/study", headers=headers).json()
        assert study_now["revision"] >= len(acked) + 1
        # the service still takes data after the crash
        r = httpx.post(f"{server.url}/experiments/AV1/measurements", headers=headers,
                       json={"measurements": [{"t": 0.5, "output": "c_X", "value": 3.0}]})
        assert r.status_code == 202
    finally:
        server.stop()
