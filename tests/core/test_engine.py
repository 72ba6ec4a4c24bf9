"""Execution backends: Dask LocalCluster on loopback gives the same numbers, survives worker death."""

import os
import signal
import threading
import time

import numpy as np
import pytest

from igbt_core.engine import ExecutionReport, dask_client, execute
from igbt_core.estimation.sampling import latin_hypercube_log10
from igbt_core.estimation.screening import screen_distributed
from igbt_core.models import fedbatch
from igbt_core.simulate import simulate
from igbt_core.study import casestudy as cs


def _slow_square(x):
    time.sleep(0.3)
    return x * x


def _seeded_draw(seed):
    return float(np.random.default_rng(seed).normal())


@pytest.fixture(scope="module")
def client():
    c = dask_client("local", workers=2)
    yield c
    cluster = c.cluster
    c.close()
    cluster.close()


def test_same_results_on_every_backend(client):
    tasks = list(range(12))
    local = dict(execute(_seeded_draw, tasks))
    procs = dict(execute(_seeded_draw, tasks, scheduler="processes", workers=2))
    dask = dict(execute(_seeded_draw, tasks, client=client))
    assert local == procs == dask


def test_chunked_screening_equals_one_batch(client):
    spec = fedbatch()
    exps = cs.experiments()
    samples = latin_hypercube_log10(60, cs.case_study().lower, cs.case_study().upper, np.random.default_rng(7))
    y, status = screen_distributed(spec, exps, samples, chunks=5, client=client)
    ref = simulate(spec, samples, exps)
    np.testing.assert_array_equal(status, ref.status)
    np.testing.assert_array_equal(y, ref.y)


def test_worker_death_is_survived_and_reported(client):
    pids = client.run(os.getpid)  # {worker address: pid}
    victim = next(iter(pids.values()))
    report = ExecutionReport(backend="dask")

    def kill_later():
        time.sleep(0.8)
        os.kill(victim, signal.SIGKILL)

    threading.Thread(target=kill_later, daemon=True).start()
    results = dict(execute(_slow_square, list(range(16)), client=client, report=report, retries=3))
    assert results == {i: i * i for i in range(16)}
    assert report.workers_lost >= 1
    assert report.notes
    client.wait_for_workers(2, timeout=60)  # the nanny restarted it


def test_online_screening_offloads_to_dask_with_identical_estimate(client, monkeypatch):
    """The Dask client is an argument (``distributed=``), never found in the environment."""
    import igbt_core.estimation.screening as screening
    from igbt_core.estimation.online import StudyConfig, reidentify
    from igbt_core.estimation.problem import Measurement

    cfg = StudyConfig(model=fedbatch(), noise=StudyConfig.default().noise, n_sim=60, n_ref=2, seed=4)
    data = cs.load_data("noisy")
    meas = [Measurement(e, float(data[e]["t"][k]), o, float(data[e][o][k]))
            for e in ("AV1", "AV2") for k in range(5) for o in cs.OUTPUTS]
    monkeypatch.setenv("IGBT_DASK_SCHEDULER", client.scheduler.address)  # ignored: no hidden switch
    calls = []
    real = screening.screen_distributed

    def spy(*args, **kwargs):
        calls.append(kwargs.get("chunks"))
        return real(*args, **kwargs)

    monkeypatch.setattr(screening, "screen_distributed", spy)
    local, _ = reidentify(cfg, cs.experiments(), meas, None)
    assert calls == []
    remote, _ = reidentify(cfg, cs.experiments(), meas, None, distributed=client)
    assert len(calls) == 2 and all(c >= 2 for c in calls)  # AV1 and AV2 screened in chunks on the cluster
    assert remote.objective == local.objective
    assert {k: v.value for k, v in remote.parameters.items()} == {k: v.value for k, v in local.parameters.items()}
