"""``igbt loop`` end to end: the example plant (fed-batch with a hidden Pirt maintenance, the design
benchmark's first near-equivalent pair) against the real service the command starts in its own
process (uvicorn on loopback, in-process worker lanes with compute child processes, SQLite).

What is checked, independently of the loop's own report where possible:

* the ``--json`` contract (every round: ranking, margin, adequacy, model version, parameters with
  CIs, NRMSE, the design used with its seed and seconds);
* the measurements went through the service: a second server on the loop's database serves, via
  the client, exactly the experiments and measurements the plant produced (``--save``), and the
  designs the loop applied;
* they are the plant's: standardized against a simulation of the plant built here from the
  benchmark's definition (not from the plant file) their RMS is ≈ 1, and against the same
  parameters without the hidden effect it is several times larger;
* the loop decides for the hidden effect: maintenance on m_S first with a ΔBIC margin ≥ 10, and
  the model with it is adequate;
* a bad PLANT.json exits 2 naming the field, before any service starts.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import igbt_client
import numpy as np
from e2e_helpers import ROOT, Server, service_env

from igbt_core.benchmarks.design import FEDBATCH_PLANT
from igbt_core.discovery import apply_effect
from igbt_core.estimation.noise import NoiseModel
from igbt_core.models import ModelSpec, get_builtin
from igbt_core.simulate.batch import simulate
from igbt_core.simulate.experiment import Experiment
from igbt_core.simulate.initial_states import extend_experiments
from igbt_core.study.dataset import load_dataset
from service import Settings, create_key, create_study
from service.loop.report import human

EXAMPLE = ROOT / "docs" / "examples" / "plants" / "fedbatch_maintenance.json"
ROUND_KEYS = {"round", "ranking", "margin", "adequate", "model_version", "parameters", "nrmse", "design", "seconds"}


def _loop(*args: str, timeout: float = 1800.0) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("IGBT_") or k == "IGBT_CACHE_DIR"}
    env["PYTHONPATH"] = str(ROOT)
    return subprocess.run([sys.executable, "-m", "service.cli", "loop", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _standardized(spec: ModelSpec, theta: dict[str, float], exp: Experiment,
                  rows: list[Any], noise: NoiseModel) -> np.ndarray:
    """(measured − simulated)/σ(simulated) of ``rows`` for ``spec`` at ``theta``."""
    times = sorted({r.t for r in rows})
    full = extend_experiments(spec, [exp.with_t_out(times)])[0]
    res = simulate(spec, np.array([theta[n] for n in spec.parameter_names]), [full])
    assert res.feasible[0]
    traj = res.trajectory(0, 0)
    out = []
    for r in rows:
        k = int(np.argmin(np.abs(traj["t"] - r.t)))
        assert abs(traj["t"][k] - r.t) < 1e-9
        y = float(traj[r.output][k])
        out.append((r.value - y) / float(noise.sigma(r.output, np.array([y]))[0]))
    return np.array(out)


def _check_contract(out: dict[str, Any]) -> None:
    assert {"plant", "model", "seed", "rounds", "stopped", "verdict", "seconds"} <= set(out)
    assert out["model"] == "fedbatch" and out["seed"] == 0 and out["plant"]["hidden"] == ["maintenance:m_S"]
    assert out["service"]["in_process"] is True and out["service"]["url"].startswith("http://127.0.0.1:")
    for r in out["rounds"]:
        assert set(r) >= ROUND_KEYS, set(r)
        assert r["ranking"] and all(set(c) >= {"label", "delta_bic"} and ":" in c["label"] for c in r["ranking"])
        assert isinstance(r["margin"], float) and isinstance(r["adequate"], bool) and r["nrmse"] > 0
        assert set(r["parameters"]) == set(get_builtin("fedbatch").parameter_names)
        for p in r["parameters"].values():
            assert p["value"] > 0 and (p["ci95"] is None or len(p["ci95"]) == 2)
        assert r["seconds"] > 0
        if r["round"] == 0:
            assert r["design"] is None and r["posted"]["experiments"] == ["F1", "F2"]
        else:
            d = r["design"]
            assert {"id", "objective", "gain", "seconds", "seed", "experiment"} <= set(d)
            assert d["objective"] in ("precision", "discrimination") and d["seconds"] > 0
            assert r["posted"]["experiments"] == [d["experiment"]]
    assert [r["round"] for r in out["rounds"]] == list(range(len(out["rounds"])))
    assert 1 <= out["designed_experiments"] <= 2


def _check_through_the_service(out: dict[str, Any], db_url: str, saved: Path, tmp_path: Path) -> None:
    """A second server on the loop's database serves what the plant produced, via the client."""
    produced = load_dataset(saved)
    key = create_key(Settings(database_url=db_url), out["service"]["study"], "read")
    server = Server(service_env(db_url), tmp_path / "reader.log").start()
    try:
        with igbt_client.Client(server.url, key, timeout=60.0) as client:
            served = {e.id: e for e in client.experiments.list().data}
            assert set(served) == {e.id for e in produced.experiments}
            for e in produced.experiments:
                rows = client.measurements.list(e.id).data
                got = sorted((r.t, r.output, r.value) for r in rows)
                want = sorted((m.t, m.output, m.value) for m in produced.measurements if m.experiment_id == e.id)
                assert got == want, e.id
                assert served[e.id].initial_state == e.initial_state and served[e.id].inputs == e.inputs
            applied = {d.applied_to: d for d in client.design.list().data if d.applied_to}
            for r in out["rounds"][1:]:
                d = applied[r["design"]["experiment"]]
                assert d.id == r["design"]["id"] and d.seed == r["design"]["seed"] and d.status == "done"
            versions = client.model.versions().data
            assert [v.version for v in versions][-1] == out["final_model_version"]
            assert versions[-1].effects == ["maintenance(m_S)"] and versions[-1].current
            _check_plant_physics(client, produced)
    finally:
        server.stop()


def _check_plant_physics(client: igbt_client.Client, produced: Any) -> None:
    base = get_builtin("fedbatch")
    plant = apply_effect(base, "maintenance", "m_S")
    truth = {**FEDBATCH_PLANT, "m_s": 0.05}
    noise = NoiseModel.case_study()
    with_effect, without = [], []
    for e in produced.experiments:
        rows = client.measurements.list(e.id).data
        with_effect.append(_standardized(plant, truth, e, rows, noise))
        without.append(_standardized(base, FEDBATCH_PLANT, e, rows, noise))
    z, z0 = np.concatenate(with_effect), np.concatenate(without)
    rms, rms0 = float(np.sqrt(np.mean(z**2))), float(np.sqrt(np.mean(z0**2)))
    print(f"standardized residuals of the served data: plant RMS {rms:.2f} mean {z.mean():+.2f} (n={z.size}); "
          f"without the hidden effect RMS {rms0:.2f}")
    assert 0.75 < rms < 1.3 and abs(float(z.mean())) < 0.3
    assert rms0 > 3 * rms


def test_loop_decides_for_the_hidden_effect_through_the_service(tmp_path: Path) -> None:
    started = time.monotonic()
    db_url = f"sqlite:///{tmp_path}/loop.db"
    saved = tmp_path / "plant-data"
    proc = _loop("--plant", str(EXAMPLE), "--model", "fedbatch", "--rounds", "2", "--seed", "0", "--json",
                 "--database", db_url, "--save", str(saved), "--wait-timeout", "600", "--max-seconds", "1500")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    out = json.loads(proc.stdout)
    print("loop:", out["text"], f"({out['seconds']} s)")
    for r in out["rounds"]:
        print(r["round"], r["ranking"][:3], "margin", r["margin"], "design", (r["design"] or {}).get("objective"))
    _check_contract(out)
    final = out["rounds"][-1]
    assert out["stopped"] == "decided" and out["decided"] == "maintenance:m_S", out["text"]
    assert final["ranking"][0]["label"] == "maintenance:m_S" and final["margin"] >= 10
    assert final["ranking"][1]["delta_bic"] - final["ranking"][0]["delta_bic"] >= 10
    improved = final["improved"][-1]
    assert improved["effect"] == "maintenance:m_S" and improved["adequate"] is True
    assert improved["model_version"] == out["final_model_version"] == 2 and "m_s" in improved["parameters"]
    _check_through_the_service(out, db_url, saved, tmp_path)
    table = human(out)  # the readable form of the same run
    assert "round 1: data loop_1" in table and "+ maintenance:m_S → model v2" in table
    assert table.splitlines()[-1].startswith("stopped: decided")
    print(f"test took {time.monotonic() - started:.0f} s")


def test_loop_with_url_and_key_uses_the_running_service(tmp_path: Path) -> None:
    """``--url --key``: the loop runs in an existing study of a separately started server; a study
    with another model, or one that already has the starting experiments, stops it (exit 1)."""
    db_url = f"sqlite:///{tmp_path}/igbt.db"
    settings = Settings(database_url=db_url)
    noise = json.loads(EXAMPLE.read_text())["noise"]
    study = create_study(settings, "lab", {"model": "fedbatch", "noise": noise, "n_sim": 300, "n_ref": 3})
    key = create_key(settings, study, "write")
    server = Server(service_env(db_url), tmp_path / "server.log").start()
    common = ["--plant", str(EXAMPLE), "--url", server.url, "--key", key, "--json", "--rounds", "0"]
    try:
        wrong = _loop(*common, "--model", "fedbatch_haldane", timeout=120)
        assert wrong.returncode == 1
        out = json.loads(wrong.stdout)
        assert out["stopped"] == "failed" and out["error"]["field"] == "model" and out["rounds"] == []
        proc = _loop(*common, "--model", "fedbatch", timeout=900)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        out = json.loads(proc.stdout)
        assert out["service"] == {"url": server.url, "in_process": False}
        (r,) = out["rounds"]
        assert r["posted"] == {"experiments": ["F1", "F2"], "measurements": 120} and r["design"] is None
        # the pair's premise: on the two starting fed-batches maintenance and death are near-equivalent
        assert {c["label"] for c in r["ranking"][:2]} == {"maintenance:m_S", "death:m_X"} and r["margin"] < 10
        assert out["stopped"] == "rounds" and r["improved"] == [] and r["next"]["objective"] == "discrimination"
        with igbt_client.Client(server.url, key) as client:
            assert {e.id: e.n_measurements for e in client.experiments.list().data} == {"F1": 60, "F2": 60}
            assert client.estimate.get().revision == r["revision"] == client.study.get().revision
        again = _loop(*common, "--model", "fedbatch", timeout=120)
        assert again.returncode == 1 and json.loads(again.stdout)["error"]["field"] == "experiments[0].id"
    finally:
        server.stop()


def test_a_bad_plant_file_exits_2_naming_the_field(tmp_path: Path) -> None:
    data = json.loads(EXAMPLE.read_text())
    data["parameters"]["m_s"] = 3.0  # above maintenance's prior bound 1
    bad = tmp_path / "plant.json"
    bad.write_text(json.dumps(data))
    proc = _loop("--plant", str(bad), "--model", "fedbatch", "--json", timeout=120)
    assert proc.returncode == 2
    err = json.loads(proc.stdout)["error"]
    assert err["field"] == "parameters.m_s" and "prior bounds" in err["message"]
    assert "parameters.m_s" in proc.stderr


def test_a_wait_that_runs_out_stops_the_loop_naming_it() -> None:
    """Every wait is bounded: 0.5 s is too short for the first estimate → stopped "timeout" at
    ``estimate``, exit 1, and the in-process service is stopped (the command returns)."""
    started = time.monotonic()
    proc = _loop("--plant", str(EXAMPLE), "--model", "fedbatch", "--wait-timeout", "0.5", "--json", timeout=300)
    assert proc.returncode == 1, proc.stderr[-3000:]
    out = json.loads(proc.stdout)
    assert out["stopped"] == "timeout" and out["error"]["field"] == "estimate" and "0.5 s" in out["error"]["message"]
    assert out["decided"] is None and out["rounds"] == []
    assert time.monotonic() - started < 120
