"""Stream AV1 and AV2 point by point over loopback HTTP (SQLite and PostgreSQL): every revision
gets an estimate, and the final online estimate matches an offline ``igbt fit`` on the same data."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
from e2e_helpers import Server, service_env

from igbt_core.study.casestudy import experiments, load_data
from service import Settings, create_key, create_study

CONFIG = {"model": "fedbatch", "n_sim": 300, "n_best": 10, "n_ref": 3, "max_nfev": 100, "m_id": "table3", "seed": 1}
GROWTH = ("Y_SX", "mu_maxX", "K_SX", "K_PX")  # practically identifiable on this protocol


def test_streamed_estimate_matches_offline_fit(database_url: str, tmp_path: Path) -> None:
    settings = Settings(database_url=database_url)
    study = create_study(settings, "casestudy", CONFIG)
    headers = {"Authorization": f"Bearer {create_key(settings, study, 'write')}"}
    env = service_env(database_url, IGBT_COMPUTE_ISOLATION="process", IGBT_LONG_POLL_MAX_SECONDS="120")
    server = Server(env, tmp_path / "server.log").start()
    try:
        c = httpx.Client(base_url=server.url, headers=headers, timeout=150.0)
        for exp in experiments():
            body = exp.to_json()
            body.pop("t_out")
            assert c.post("/experiments", json=body).status_code == 201
        data = load_data()
        points = sorted((float(t), name, i) for name in ("AV1", "AV2") for i, t in enumerate(data[name]["t"]))
        seen = []
        for t, name, i in points:
            ms = [{"t": t, "output": o, "value": float(data[name][o][i])} for o in ("c_S", "c_X", "c_P")]
            rev = c.post(f"/experiments/{name}/measurements", json={"measurements": ms}).json()["revision"]
            est = c.get("/estimate", params={"min_revision": rev, "wait": 120}).json()
            assert est["revision"] >= rev and est["status"] in ("ok", "insufficient_data")
            seen.append(est["revision"])
        assert est["status"] == "ok"
        history = {e["revision"] for e in c.get("/model/versions").json()["data"][0]["errors"]}
        assert set(seen) <= history
    finally:
        server.stop()
    offline = subprocess.run(
        [sys.executable, "-c", "import sys; from service.cli import main; sys.exit(main())",
         "fit", "--method", "M5", "--nsim", "1000", "--seed", "0", "--json"],
        capture_output=True, text=True, timeout=600, check=True,
    )
    ref = json.loads(offline.stdout)
    assert abs(est["objective"] - ref["objective"]) <= 5e-3 * ref["objective"]
    for name in GROWTH:
        online, off = est["parameters"][name]["value"], ref["parameters"][name]
        assert np.isclose(online, off, rtol=0.03), (name, online, off)
    # the validation experiment is predicted, not fitted
    assert "CV" in est["trajectories"] and "CV" not in est["nrmse"]
