"""The model-improvement loop end to end over real loopback HTTP, with the Python client and a real
uvicorn server (in-process worker, compute in its child process): stream the case study (the
plant has a hidden Haldane substrate inhibition), diagnose the candidate model (not adequate:
Haldane on r_X is the missing effect), add it, and watch the error fall; the extended model is
adequate."""

from __future__ import annotations

import time
from itertools import groupby
from pathlib import Path

import igbt_client
import pytest
from e2e_helpers import Server, service_env

from igbt_core.study.dataset import case_study_dataset
from service import Settings, create_key, create_study

CONFIG = {"model": "fedbatch", "n_sim": 300, "n_ref": 3}


def _diagnostics(client: igbt_client.Client, model_version: int, timeout: float = 360.0) -> igbt_client.Diagnostics:
    """The client's long-poll (the first call queues the diagnose job) until it is ready."""
    d = client.diagnostics.wait(timeout, model_version=model_version)
    assert d.status == "ok" and d.model_version == model_version, d.model_dump()
    return d


def _last_ok(version: igbt_client.ModelVersion) -> igbt_client.VersionError:
    return [e for e in version.errors if e.status == "ok"][-1]


def test_diagnose_add_haldane_and_watch_the_error_fall(tmp_path: Path) -> None:
    started = time.monotonic()
    stages: dict[str, float] = {}

    def stage(name: str) -> None:
        stages[name] = round(time.monotonic() - started, 1)

    database_url = f"sqlite:///{tmp_path}/igbt.db"
    settings = Settings(database_url=database_url)
    study = create_study(settings, "improve", CONFIG)
    key = create_key(settings, study, "write")
    env = service_env(database_url, IGBT_LONG_POLL_MAX_SECONDS="60")  # in-process worker, compute child process
    server = Server(env, tmp_path / "server.log").start()
    try:
        with igbt_client.Client(server.url, key, timeout=90.0) as client:
            ds = case_study_dataset()  # AV1, AV2: role fit; CV: role validate
            for body in ds.experiment_bodies():
                client.experiments.create(body)
            # stream: every sampling time of every experiment, in time order, as it would arrive
            order = sorted(ds.measurements, key=lambda m: (m.t, m.experiment_id, m.output))
            revision = 0
            for (t, exp_id), group in groupby(order, key=lambda m: (m.t, m.experiment_id)):
                ms = [{"t": m.t, "output": m.output, "value": m.value} for m in group]
                revision = client.measurements.add(exp_id, ms, idempotency_key=f"{exp_id}-{t}").revision
            stage("streamed")
            est1 = client.estimate.wait(revision, timeout=240)
            assert est1.status == "ok" and est1.model_version == 1, est1.error
            stage("estimate v1")

            d1 = _diagnostics(client, 1)
            stage("diagnostics v1")
            assert d1.status == "ok", d1.model_dump().get("error")  # type: ignore[attr-defined]
            assert d1.revision == revision  # type: ignore[attr-defined]
            assert d1.adequate is False and d1.failures
            best = d1.candidates[0]
            assert (best.effect, best.target) == ("haldane", "r_X"), [
                (c.effect, c.target, c.delta_bic) for c in d1.candidates]
            assert best.significant and best.delta_objective < -20 and best.delta_bic < -10
            assert best.lr_p_value < 1e-4 and "K_ISX" in best.new_parameters
            assert {"value", "ci95"} <= best.new_parameters["K_ISX"].model_fields_set
            assert best["effect"] == "haldane"  # dict-style reading still works

            v2 = client.model.add_effect("haldane", "r_X")
            assert v2.version == 2 and v2.parent_version == 1 and v2.spec["effects"] == ["haldane(r_X)"]
            rev2 = v2.data_revision  # type: ignore[attr-defined]
            assert rev2 == revision + 1 and client.model.get().version == 2
            est2 = client.estimate.wait(rev2, timeout=240)
            assert est2.status == "ok" and est2.model_version == 2, est2.error
            assert "K_ISX" in est2.parameters
            stage("estimate v2")

            versions = client.model.versions()
            assert [v.version for v in versions.data] == [1, 2] and versions.data[1].current
            e1, e2 = _last_ok(versions.data[0]), _last_ok(versions.data[1])
            assert (e1.revision, e2.revision) == (revision, rev2)
            print(f"v1: Φ {e1.objective:.2f} NRMSE_total {e1.nrmse_total:.3f} BIC {e1.bic:.2f}; "  # type: ignore[attr-defined]
                  f"v2: Φ {e2.objective:.2f} NRMSE_total {e2.nrmse_total:.3f} BIC {e2.bic:.2f}")  # type: ignore[attr-defined]
            assert e1.nrmse_total is not None and e2.nrmse_total is not None
            assert e1.objective is not None and e2.objective is not None
            assert 3.55 < e1.nrmse_total < 3.9  # ≈ 3.70 on these data
            assert e2.nrmse_total < 3.45 and e1.nrmse_total - e2.nrmse_total > 0.2  # ≈ 3.36 (plant floor ≈ 3.32)
            assert e2.objective < e1.objective - 20  # Φ ≈ 122 → ≈ 85
            assert e2.bic < e1.bic - 10  # type: ignore[attr-defined]
            assert "K_ISX" in versions.data[1].parameters  # type: ignore[attr-defined]

            d2 = _diagnostics(client, 2)
            stage("diagnostics v2")
            assert d2.status == "ok" and d2.revision == rev2, d2.model_dump().get("error")  # type: ignore[attr-defined]
            assert d2.adequate is True, d2.summary
            assert not [c for c in d2.candidates if c.significant]
    except BaseException:
        print((tmp_path / "server.log").read_text()[-4000:])
        raise
    finally:
        server.stop()
        print("stages (s since start):", stages)
    if time.monotonic() - started > 300:
        pytest.fail(f"the loop took {time.monotonic() - started:.0f} s (stages {stages})")
