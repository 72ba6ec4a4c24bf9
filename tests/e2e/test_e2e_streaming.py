"""Stream the case study (AV1, AV2) point by point into a real server with two worker processes:
every revision gets an estimate, also after one worker is killed with kill -9."""

from __future__ import annotations

from pathlib import Path

import httpx
from e2e_helpers import Proc, Server, service_env

from igbt_core.study.casestudy import experiments, load_data
from service import Settings, create_key, create_study

CONFIG = {"model": "fedbatch", "n_sim": 40, "n_best": 5, "n_ref": 1, "max_nfev": 20, "seed": 3}


def test_stream_casestudy_every_revision_gets_an_estimate(tmp_path: Path) -> None:
    database_url = f"sqlite:///{tmp_path}/igbt.db"
    settings = Settings(database_url=database_url)
    study = create_study(settings, "casestudy", CONFIG)
    headers = {"Authorization": f"Bearer {create_key(settings, study, 'write')}"}
    env = service_env(database_url, IGBT_INPROCESS_WORKER="false", IGBT_COMPUTE_ISOLATION="thread",
                      IGBT_JOB_HEARTBEAT_SECONDS="0.5", IGBT_JOB_STALE_SECONDS="3", IGBT_WORKER_POLL_SECONDS="0.1",
                      IGBT_LONG_POLL_MAX_SECONDS="60")
    server = Server(env, tmp_path / "server.log").start()
    workers = [Proc("service.worker", env, tmp_path / f"worker{i}.log").start() for i in range(2)]
    try:
        c = httpx.Client(base_url=server.url, headers=headers, timeout=90.0)
        for exp in experiments():
            if exp.role == "fit":
                body = exp.to_json()
                body.pop("t_out")
                assert c.post("/experiments", json=body).status_code == 201
        data = load_data()
        points = sorted((float(t), name, i) for name in ("AV1", "AV2") for i, t in enumerate(data[name]["t"]))
        revisions = []
        for k, (t, name, i) in enumerate(points):
            if k == len(points) // 2:
                workers[0].kill9()  # the other worker must carry on (and recover a stale claim)
            ms = [{"t": t, "output": o, "value": float(data[name][o][i])} for o in ("c_S", "c_X", "c_P")]
            r = c.post(f"/experiments/{name}/measurements", json={"measurements": ms},
                       headers={"Idempotency-Key": f"{name}-{i}"})
            assert r.status_code == 202, r.text
            rev = r.json()["revision"]
            est = c.get("/estimate", params={"min_revision": rev, "wait": 60}).json()
            assert est["revision"] == rev, (k, est.get("status"), est.get("error"), est.get("job"))
            assert est["status"] in ("ok", "insufficient_data"), est.get("error")
            revisions.append(rev)
        assert revisions == sorted(revisions) and len(set(revisions)) == len(points) == 32
        assert est["status"] == "ok" and set(est["trajectories"]) == {"AV1", "AV2"}
        history = c.get("/model/versions").json()["data"][0]["errors"]
        assert set(revisions) <= {e["revision"] for e in history}
    finally:
        for w in workers:
            w.stop()
        server.stop()
