"""Tiny end-to-end reproduce runs: output contract, resume, and worker-count independence."""

from __future__ import annotations

import gzip
import json
from pathlib import Path
from typing import Any

import pytest

from igbt_core.estimation.methods import preset
from igbt_core.study.pseudo_true import load_or_compute
from igbt_core.study.reproduce import TIMING_FIELDS, build_tasks, compress_runs, matched_config, reproduce

SMALL: dict[str, Any] = {
    "runs": 2,
    "methods": ("M2", "M6"),
    "settings": {"M2": [{"n_pop": 10, "n_gen": 3}], "M6": [{"n_sim": 40, "n_gen": 3}, {"n_sim": 80, "n_gen": 3}]},
    "headline": {"M2": {"n_pop": 10, "n_gen": 3}, "M6": {"n_sim": 40, "n_gen": 3}},
    "budgets": (150,),
    "progress": False,
}


@pytest.fixture(scope="module")
def refs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("refs")
    cheap = {"n_starts": 2, "ga_pop": 10, "ga_gen": 2, "max_nfev": 150}
    load_or_compute(d / "pt.json", kind="clean", **cheap)
    load_or_compute(d / "opt.json", kind="noisy", **cheap)
    return {"pseudo_true_path": d / "pt.json", "optimum_path": d / "opt.json"}


@pytest.fixture(scope="module")
def first_run(tmp_path_factory: pytest.TempPathFactory, refs: dict[str, Path]) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("w1")
    return out, reproduce(out, workers=1, **SMALL, **refs)


def _records(path: Path) -> dict[tuple[str, str, int], dict[str, Any]]:
    out = {}
    for line in path.read_text().splitlines():
        rec = json.loads(line)
        for f in TIMING_FIELDS:
            rec.pop(f, None)
        out[(rec["method"], rec["setting"], rec["seed"])] = rec
    return out


def _records_gz(path: Path) -> dict[tuple[str, str, int], dict[str, Any]]:
    plain = path.with_name("plain.jsonl")
    plain.write_bytes(gzip.decompress(path.read_bytes()))
    return _records(plain)


def test_pseudo_true_contract(refs: dict[str, Path]) -> None:
    pt = json.loads(refs["pseudo_true_path"].read_text())
    for key in ("method", "seed", "parameters", "objective", "nrmse_total", "n_eval", "seconds", "evidence"):
        assert key in pt
    ev = pt["evidence"]
    for key in ("n_starts", "n_reaching_best", "phi_spread", "parameter_spread_of_best_cluster", "fim"):
        assert key in ev
    assert set(pt["practically_identifiable"]) <= set(pt["parameters"])
    assert {"Y_SX", "mu_maxX"} <= set(pt["practically_identifiable"])  # growth parameters are well determined


def test_tiny_reproduce_writes_contract(first_run: tuple[Path, dict[str, Any]]) -> None:
    out, summary = first_run
    assert summary["tasks_total"] == summary["tasks_run"] == 2 * (1 + 1 + 2 + 1)
    table4 = json.loads((out / "table4.json").read_text())
    assert list(table4) == ["M2", "M6"]
    for st in table4.values():
        for key in ("nrmse_total", "eps_bar", "eps_identifiable"):
            assert st[key]["median"] is not None and st[key]["iqr"] is not None
        assert st["n_eval"]["median"] > 0
        assert "grid" in st and st["setting"] in st["grid"]
    assert set(table4["M6"]["grid"]) == {"n_sim=40,n_gen=3", "n_sim=80,n_gen=3"}
    matched = json.loads((out / "matched.json").read_text())
    assert set(matched) == {"M2", "M6"} and all(set(v) == {"150"} for v in matched.values())
    for name in ("fig1", "fig2", "fig3", "fig4", "fig_matched"):
        assert (out / f"{name}.png").stat().st_size > 1000
    for name in ("table4.md", "fig1.json", "fig2.json", "fig3.csv", "fig4.json", "matched.csv", "summary.json"):
        assert (out / name).exists()
    recs = _records(out / "runs.jsonl")
    for (_, setting, _), rec in recs.items():
        assert "error" not in rec
        if setting == "budget=150":
            assert rec["n_eval"] <= 150


def test_resume_skips_finished(first_run: tuple[Path, dict[str, Any]], refs: dict[str, Path]) -> None:
    out, _ = first_run
    n_lines = len((out / "runs.jsonl").read_text().splitlines())
    again = reproduce(out, workers=1, figures=False, **SMALL, **refs)
    assert again["tasks_run"] == 0 and again["tasks_skipped"] == again["tasks_total"]
    assert len((out / "runs.jsonl").read_text().splitlines()) == n_lines


def test_resume_from_compressed_records(
    first_run: tuple[Path, dict[str, Any]], refs: dict[str, Path], tmp_path: Path
) -> None:
    out, _ = first_run
    work = tmp_path / "copy"
    work.mkdir()
    for name in ("runs.jsonl", "config.json"):
        (work / name).write_bytes((out / name).read_bytes())
    before = _records(work / "runs.jsonl")
    compress_runs(work)
    assert not (work / "runs.jsonl").exists() and (work / "runs.jsonl.gz").exists()
    again = reproduce(work, workers=1, figures=False, **SMALL, **refs)
    assert again["tasks_run"] == 0
    assert _records_gz(work / "runs.jsonl.gz") == before


def test_same_seed_same_records_for_1_and_2_workers(
    first_run: tuple[Path, dict[str, Any]], refs: dict[str, Path], tmp_path: Path
) -> None:
    out1, _ = first_run
    summary = reproduce(tmp_path, workers=2, figures=False, **SMALL, **refs)
    assert summary["tasks_run"] == summary["tasks_total"]
    assert _records(out1 / "runs.jsonl") == _records(tmp_path / "runs.jsonl")


@pytest.fixture(scope="module")
def cluster_client() -> Any:
    """A Dask LocalCluster of 2 single-threaded worker processes on 127.0.0.1."""
    from igbt_core.engine import dask_client

    c = dask_client("local", workers=2)
    yield c
    cluster = c.cluster
    c.close()
    cluster.close()


def test_dask_scheduler_gives_the_local_records(
    first_run: tuple[Path, dict[str, Any]], refs: dict[str, Path], tmp_path: Path, cluster_client: Any
) -> None:
    """``scheduler="tcp://…"`` (what ``igbt reproduce --scheduler`` passes) runs every task on
    the cluster; the records equal the in-process run's (same seeds)."""
    out1, _ = first_run
    address = cluster_client.scheduler.address
    assert address.startswith("tcp://127.0.0.1:")
    summary = reproduce(tmp_path, scheduler=address, figures=False, **SMALL, **refs)
    assert summary["tasks_run"] == summary["tasks_total"] == 10
    assert summary["execution"]["backend"] == f"dask {address}"
    assert summary["execution"]["workers_lost"] == 0
    assert _records(out1 / "runs.jsonl") == _records(tmp_path / "runs.jsonl")


def test_dask_worker_death_mid_study_is_survived_and_reported(
    first_run: tuple[Path, dict[str, Any]], refs: dict[str, Path], tmp_path: Path, cluster_client: Any
) -> None:
    """A worker SIGKILLed while the study runs: its tasks are re-run elsewhere, every record is
    still the in-process one, and ``summary.json`` reports the loss."""
    import os
    import signal
    import threading
    import time

    out1, _ = first_run
    cluster_client.wait_for_workers(2, timeout=60)
    victim = next(iter(cluster_client.run(os.getpid).values()))
    runs = tmp_path / "runs.jsonl"
    killed: list[int] = []

    def kill_after_first_record() -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if runs.exists() and runs.read_text().count("\n") >= 1:
                os.kill(victim, signal.SIGKILL)
                killed.append(len(runs.read_text().splitlines()))
                return
            time.sleep(0.02)

    threading.Thread(target=kill_after_first_record, daemon=True).start()
    summary = reproduce(tmp_path, client=cluster_client, figures=False, **SMALL, **refs)
    assert killed and killed[0] < 10, "the worker was killed while tasks were left"
    assert summary["tasks_run"] == 10
    assert summary["execution"]["workers_lost"] >= 1 and summary["execution"]["notes"]
    assert json.loads((tmp_path / "summary.json").read_text())["execution"]["workers_lost"] >= 1
    recs = _records(runs)
    assert len(runs.read_text().splitlines()) == 10  # each task recorded once
    assert recs == _records(out1 / "runs.jsonl")
    cluster_client.wait_for_workers(2, timeout=60)  # the nanny restarted it


def test_cli_rejects_a_bad_scheduler(capsys: pytest.CaptureFixture[str]) -> None:
    from service.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--scheduler", "http://example.org"])
    assert exc.value.code == 2
    assert "--scheduler" in capsys.readouterr().err


@pytest.mark.parametrize("method", ["M1", "M2", "M3", "M4", "M5", "M6"])
@pytest.mark.parametrize("budget", [300, 600, 1200, 2400])
def test_matched_config_fits_budget(method: str, budget: int) -> None:
    cfg = matched_config(method, budget)
    assert cfg.budget == budget
    assert cfg.n_sim == (budget // 2 if preset(method).tightening else 0)
    if cfg.refinement == "ga":
        assert cfg.n_sim + cfg.n_pop * cfg.n_gen <= budget


def test_task_keys_and_seeds() -> None:
    tasks = build_tasks(("M1", "M5"), runs=3, seed0=7, budgets=(300,))
    keys = [t.key for t in tasks]
    assert len(keys) == len(set(keys))
    assert {t.seed for t in tasks} == {7, 8, 9}
    assert {t.setting for t in tasks if t.method == "M5"} == {f"n_sim={n}" for n in (100, 300, 500, 1000, 2000)} | {
        "budget=300"
    }
    heads = build_tasks(("M2",), runs=1, grid=False, matched_budget=False)
    assert [t.setting for t in heads] == ["n_pop=50,n_gen=20"]
