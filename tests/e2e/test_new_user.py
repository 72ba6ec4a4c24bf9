"""A new user's path end to end (issue 13, "Must show"), with a model of their own that is not the
case study: a Lactococcus lactis fed-batch on glucose (states m_G, m_X, m_L, V; Monod growth;
growth-associated lactate), whose real process has a hidden lactate inhibition of growth.

Only the documented public interfaces: the ``igbt`` command line as subprocesses (``model new``,
``model check``, ``admin create-study``/``create-key``, ``serve`` on loopback with a temporary SQLite
database) and the Python client ``igbt_client`` over real HTTP. The plant is simulated with
igbt_core from a spec written here by hand (the inhibition term is not built by the effect
library), with noise from a seeded numpy Generator.

    igbt model new → edit the file → igbt model check → create the study and a key → igbt serve →
    create experiments → stream the measurements in time order → wait for the estimate →
    GET /diagnostics → add the top effect → wait for the new version's estimate → the error falls
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from itertools import groupby
from pathlib import Path
from typing import Any

import httpx
import igbt_client
import numpy as np
from e2e_helpers import ROOT, free_port, service_env

from igbt_core.models import ModelSpec
from igbt_core.simulate import Experiment, simulate
from service.subprocesses import stop_process

IGBT = str(Path(sys.executable).with_name("igbt"))  # the console script of the installed package

#: the user's process, as they write it into the file ``igbt model new`` gave them
STATES = [
    {"name": "m_G", "unit": "g", "description": "glucose mass"},
    {"name": "m_X", "unit": "g", "description": "biomass (dry weight)"},
    {"name": "m_L", "unit": "g", "description": "lactate mass"},
    {"name": "V", "unit": "L", "description": "broth volume"},
]
PARAMETERS = [
    {"name": "mu_max", "lower": 0.05, "upper": 3.0, "unit": "1/h", "description": "maximum specific growth rate"},
    {"name": "K_G", "lower": 0.01, "upper": 10.0, "unit": "g/L", "description": "Monod constant of glucose"},
    {"name": "Y_XG", "lower": 0.02, "upper": 1.0, "unit": "g_X/g_G", "description": "biomass yield on glucose"},
    {"name": "Y_LX", "lower": 0.5, "upper": 50.0, "unit": "g_L/g_X",
     "description": "lactate formed per biomass formed"},
]
RATES = {"c_G": "m_G/V", "c_L": "m_L/V", "mu": "mu_max*c_G/(K_G + c_G)"}
DERIVATIVES = {"m_G": "-mu*m_X/Y_XG + F*G_in", "m_X": "mu*m_X", "m_L": "Y_LX*mu*m_X", "V": "F"}
OUTPUTS = {"c_G": "m_G/V", "c_X": "m_X/V", "c_L": "m_L/V"}

#: the real process: lactate inhibits growth non-competitively, K_P = 12 g/L (written by hand)
TRUE = {"mu_max": 0.8, "K_G": 0.5, "Y_XG": 0.15, "Y_LX": 6.0, "K_P": 12.0}
NOISE = {"a": {"c_G": 0.03, "c_X": 0.03, "c_L": 0.03}, "b": {"c_G": 0.1, "c_X": 0.02, "c_L": 0.1}}
#: a batch at high glucose and a fed-batch started in spent medium (lactate present from the start:
#: it separates inhibition by lactate from inhibition by biomass, which grows in step with lactate)
EXPERIMENTS: list[dict[str, Any]] = [
    {"id": "B1", "role": "fit", "initial_state": {"c_G": 50.0, "c_X": 0.1, "c_L": 0.0, "V": 1.0},
     "inputs": {"F": []}, "t_end": 16.0},
    {"id": "F1", "role": "fit", "initial_state": {"c_G": 10.0, "c_X": 0.4, "c_L": 15.0, "V": 1.0},
     "inputs": {"F": [[4.0, 16.0, 0.006]]}, "t_end": 16.0},
]
T_SAMPLES = tuple(float(t) for t in range(2, 17, 2))  # h
SEED = 20261217
CONFIG = {"n_sim": 200, "n_ref": 3, "seed": 1}  # small budgets: the test's run time


def _igbt(*args: str, env: dict[str, str], timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([IGBT, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout,
                          check=False)


def _ok(run: subprocess.CompletedProcess[str]) -> str:
    assert run.returncode == 0, f"{run.args} exited {run.returncode}:\n{run.stdout}\n{run.stderr}"
    return run.stdout


def _edit_into_my_process(starter: dict[str, Any]) -> dict[str, Any]:
    """What the user does with the starting file: keep its comments, describe their own process."""
    assert isinstance(starter.get("_comment"), str) and "igbt model check" in starter["_comment"]
    mine = dict(starter)
    mine.update(name="lactis_fedbatch",
                description="Lactococcus lactis fed-batch on glucose: Monod growth, growth-associated lactate.",
                states=STATES, parameters=PARAMETERS, constants={"G_in": 400.0}, inputs=["F"],
                rates={"_comment": starter["rates"].get("_comment", ""), **RATES},
                derivatives={"_comment": "mass balances (g/h) and the volume (L/h)", **DERIVATIVES},
                outputs={"_comment": "measured concentrations (g/L)", **OUTPUTS})
    return mine


def _plant_measurements() -> list[tuple[str, float, str, float]]:
    """(experiment, t, output, value): the real process simulated by igbt_core, noise σ = a·|y| + b
    drawn from a seeded Generator."""
    spec = {"name": "lactis_plant", "states": STATES, "inputs": ["F"], "constants": {"G_in": 400.0},
            "parameters": [*PARAMETERS, {"name": "K_P", "lower": 0.1, "upper": 1000.0}],
            "rates": {**RATES, "mu": "mu_max*c_G/(K_G + c_G)*K_P/(K_P + c_L)"},
            "derivatives": DERIVATIVES, "outputs": OUTPUTS}
    plant = ModelSpec.from_json(spec)
    runs = [Experiment(id=e["id"], initial_state=e["initial_state"], inputs=e["inputs"], t_end=e["t_end"],
                       t_out=T_SAMPLES) for e in EXPERIMENTS]
    res = simulate(plant, np.array([TRUE[n] for n in plant.parameter_names]), runs)
    assert res.ok.all(), res.status
    rng = np.random.default_rng(SEED)
    out = []
    for i, exp in enumerate(EXPERIMENTS):
        for k, t in enumerate(T_SAMPLES):
            for j, o in enumerate(res.output_names):
                y = float(res.y[0, i, k, j])
                sigma = NOISE["a"][o] * abs(y) + NOISE["b"][o]
                out.append((exp["id"], t, o, y + sigma * float(rng.standard_normal())))
    return out


def _assert_check_report(text: str, report: dict[str, Any]) -> None:
    """``igbt model check`` of the user's file: valid, M_id printed (outputs × parameters, under its
    assumption), the roles found and effect → targets; ``--json`` says the same."""
    assert text.startswith("model lactis_fedbatch: valid"), text
    assert "structural identifiability M_id" in text and "assumption: initial conditions unknown" in text, text
    lines = text.splitlines()
    header = next(i for i, line in enumerate(lines) if line.split() == ["c_G", "c_X", "c_L"])
    rows = [line.split() for line in lines[header + 1:header + 1 + len(PARAMETERS)]]
    assert [r[0] for r in rows] == [p["name"] for p in PARAMETERS], text
    assert all(len(r) == 4 and set(r[1:]) <= {"X", "."} for r in rows), rows
    assert "products (formed): m_L" in text and "growth rates: mu" in text, text
    effects = text.split("effects of the library")[1].splitlines()[1:]
    targets = {line.split()[0]: line.split()[1:] for line in effects
               if line.strip() and not line.strip().startswith("(")}
    assert targets["product_inhibition"] == ["mu"], targets
    assert targets["death"] == ["m_X"] and targets["maintenance"] == ["m_G"], targets
    ident = report["identifiability"]
    assert ident["outputs"] == ["c_G", "c_X", "c_L"] and np.array(ident["m_id"]).shape == (3, 4), ident
    assert [[int(c == "X") for c in r[1:]] for r in rows] == np.array(ident["m_id"]).T.tolist(), (rows, ident)
    assert report["effects"]["product_inhibition"]["targets"] == ["mu"], report["effects"]


@contextmanager
def _igbt_serve(database_url: str, env: dict[str, str], log: Path) -> Iterator[str]:
    """``igbt serve`` on 127.0.0.1 (in-process worker); yields its URL once /readyz answers 200."""
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    with log.open("ab") as out:
        proc = subprocess.Popen([IGBT, "serve", "--host", "127.0.0.1", "--port", str(port), "--database",
                                 database_url], cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 90
        while True:
            assert proc.poll() is None, "igbt serve exited:\n" + log.read_text()[-3000:]
            assert time.monotonic() < deadline, "igbt serve not ready:\n" + log.read_text()[-3000:]
            try:
                if httpx.get(f"{url}/readyz", timeout=1.0).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        yield url
    finally:
        stop_process(proc, 20.0)


def _last_ok(version: igbt_client.ModelVersion) -> igbt_client.VersionError:
    ok = [e for e in version.errors if e.status == "ok"]
    assert ok, f"version {version.version} has no ok estimate: {version.errors}"
    return ok[-1]


def _stream(client: igbt_client.Client, measurements: list[tuple[str, float, str, float]]) -> int:
    """Post the measurements in time order, one request per (time, experiment), as they would
    arrive; returns the last data revision."""
    order = sorted(measurements, key=lambda m: (m[1], m[0], m[2]))
    revision = 0
    for (t, exp_id), group in groupby(order, key=lambda m: (m[1], m[0])):
        ms = [{"t": t, "output": o, "value": v} for _, _, o, v in group]
        ack = client.measurements.add(exp_id, ms, idempotency_key=f"{exp_id}-{t}")
        assert ack.accepted == 3 and ack.revision > revision, ack
        revision = ack.revision
    return revision


def _assert_recommends_the_hidden_effect(d1: igbt_client.Diagnostics) -> Any:
    """Not adequate; product_inhibition(mu) first, significant, recommended, decisively ahead."""
    ranked = [(c.effect, c.target, c.delta_bic, c.significant) for c in d1.candidates]
    assert d1.adequate is False and d1.verdict == "effect_found", (d1.verdict, d1.summary, ranked)
    best = d1.candidates[0]
    assert (best.effect, best.target) == ("product_inhibition", "mu"), ranked
    assert best.significant and best.delta_bic is not None and best.delta_bic < -50, ranked
    assert best.lr_p_value is not None and best.lr_p_value < 1e-6, best.lr_p_value
    assert d1.recommendation and "product_inhibition" in d1.recommendation and "mu" in d1.recommendation, \
        d1.recommendation
    assert "K_PImu" in best.new_parameters, best.new_parameters
    runner_up = d1.runner_up
    assert runner_up is not None and runner_up.margin_bic is not None and runner_up.margin_bic > 10, runner_up
    return best


def _assert_the_error_fell(client: igbt_client.Client, revision: int, revision2: int, est2: igbt_client.Estimate,
                           n: int) -> None:
    """Version 2's NRMSE mean, Φ and BIC clearly below version 1's; Φ at the noise level of n points;
    K_PImu near the plant's K_P."""
    versions = client.model.versions().data
    assert [v.version for v in versions] == [1, 2] and versions[1].current, versions
    e1, e2 = _last_ok(versions[0]), _last_ok(versions[1])
    assert (e1.revision, e2.revision) == (revision, revision2)
    figures = (f"v1: Φ {e1.objective} NRMSE mean {e1.nrmse_mean} BIC {e1.bic}; "
               f"v2: Φ {e2.objective} NRMSE mean {e2.nrmse_mean} BIC {e2.bic}")
    print(figures)
    assert None not in (e1.nrmse_mean, e2.nrmse_mean, e1.objective, e2.objective, e1.bic, e2.bic), figures
    assert e2.nrmse_mean < 0.7 * e1.nrmse_mean, figures  # type: ignore[operator]
    assert e2.objective < 0.25 * e1.objective, figures  # type: ignore[operator]
    assert e2.bic < e1.bic - 50, figures  # type: ignore[operator]
    assert e2.objective < n + 4 * np.sqrt(2 * n), f"v2 does not fit to the noise: {figures}"  # type: ignore[operator]

    k_p = est2.parameters["K_PImu"]
    print(f"K_PImu = {k_p.value:.3g} CI95 {k_p.ci95} (true {TRUE['K_P']})")
    assert k_p.ci95 is not None and None not in k_p.ci95, k_p
    lo, hi = k_p.ci95
    assert lo <= TRUE["K_P"] <= hi or abs(k_p.value / TRUE["K_P"] - 1) < 0.15, k_p  # type: ignore[operator]
    assert abs(k_p.value / TRUE["K_P"] - 1) < 0.3, k_p
    mu_max = est2.parameters["mu_max"].value
    assert abs(mu_max / TRUE["mu_max"] - 1) < 0.15, est2.parameters


def test_a_new_user_brings_their_own_model_and_the_error_falls(tmp_path: Path) -> None:
    started = time.monotonic()
    stages: dict[str, float] = {}

    def stage(name: str) -> None:
        stages[name] = round(time.monotonic() - started, 1)

    database_url = f"sqlite:///{tmp_path}/igbt.db"
    env = service_env(database_url, IGBT_LONG_POLL_MAX_SECONDS="60")
    model_file = tmp_path / "lactis.json"

    # 1. a commented starting file, edited into the user's process
    wrote = _ok(_igbt("model", "new", "--name", "lactis_fedbatch", str(model_file), env=env))
    assert f"wrote {model_file}" in wrote and "igbt model check" in wrote, wrote
    starter = json.loads(model_file.read_text())
    model_file.write_text(json.dumps(_edit_into_my_process(starter), indent=2))
    stage("model new")

    # 2. igbt model check: valid, the identifiability matrix, what the effect library can target
    _assert_check_report(_ok(_igbt("model", "check", str(model_file), env=env)),
                         json.loads(_ok(_igbt("model", "check", "--json", str(model_file), env=env))))
    stage("model check")

    # 3. the study (the model file with its comments, a noise model for each output) and a key
    config_file = tmp_path / "study.json"
    config_file.write_text(json.dumps({"model": json.loads(model_file.read_text()), "noise": NOISE, **CONFIG}))
    created = json.loads(_ok(_igbt("admin", "create-study", "--database", database_url, "--name", "lactis",
                                   "--config", str(config_file), "--json", env=env)))
    assert created["name"] == "lactis" and created["study_id"], created
    key = json.loads(_ok(_igbt("admin", "create-key", "--database", database_url, "--study", created["study_id"],
                               "--role", "write", "--json", env=env)))["secret"]
    stage("study created")

    measurements = _plant_measurements()
    log = tmp_path / "server.log"
    try:
        with _igbt_serve(database_url, env, log) as url, igbt_client.Client(url, key, timeout=90.0) as client:
            stage("serving")
            study = client.study.get()
            assert study.name == "lactis" and study.model_version == 1, study
            assert client.model.get().spec["name"] == "lactis_fedbatch"

            # 4. the experiments, then the measurements in time order, one post per sample
            for body in EXPERIMENTS:
                assert client.experiments.create(copy.deepcopy(body)).id == body["id"]
            revision = _stream(client, measurements)
            stage("streamed")

            # 5. the estimate, then the diagnosis
            est1 = client.estimate.wait(revision, timeout=300)
            assert est1.status == "ok" and est1.model_version == 1 and est1.revision == revision, est1.error
            stage("estimate v1")
            d1 = client.diagnostics.wait(600, model_version=1)
            stage("diagnostics v1")
            assert d1.status == "ok" and d1.revision == revision, (d1.status, d1.error)

            # 6. the hidden effect is ranked first, with its target, and recommended
            best = _assert_recommends_the_hidden_effect(d1)
            change = client.model.add_effect(best.effect, best.target)
            assert change.version == 2 and change.parent_version == 1, change
            assert change.spec["effects"] == ["product_inhibition(mu)"], change.spec["effects"]
            assert client.model.get().version == 2
            est2 = client.estimate.wait(change.data_revision, timeout=300)
            assert est2.status == "ok" and est2.model_version == 2, est2.error
            stage("estimate v2")

            # 7. the error falls, and the added parameter is found near its true value
            _assert_the_error_fell(client, revision, change.data_revision, est2, len(measurements))
    except BaseException:
        print(log.read_text()[-4000:] if log.exists() else "(no server log)")
        raise
    finally:
        print("stages (s since start):", stages)
