"""``igbt petab export --url URL --key KEY``: a live study (real uvicorn on loopback) read through the
Python client and written as a PEtab problem: its model version, experiments with their feeds, the
measurements that count (excluded ones left out), its noise model and the current estimate."""

from __future__ import annotations

import json
from pathlib import Path

import igbt_client as ig
import pytest
from client_helpers import LiveServer, case_study_bodies

pytest.importorskip("petab")

import petab.v1 as petab  # noqa: E402
from petab.v1.lint import lint_problem  # noqa: E402

from igbt_core.study.dataset import case_study_dataset  # noqa: E402
from service.cli import main  # noqa: E402


def _fill(live_server: LiveServer) -> tuple[dict[str, str], int]:
    """A study holding AV1 and AV2 with their noisy data, one AV2 point excluded; (keys, revision)."""
    study = live_server.study()
    ds = case_study_dataset("noisy")
    with ig.Client(live_server.url, study.keys["write"], timeout=60.0) as c:
        for body in case_study_bodies()[:2]:
            c.experiments.create(body)
        for eid in ("AV1", "AV2"):
            ack = c.measurements.add(eid, [{"t": m.t, "output": m.output, "value": m.value}
                                           for m in ds.measurements if m.experiment_id == eid])
        first = c.measurements.list("AV2").data[0]
        assert first.id is not None
        change = c.measurements.exclude("AV2", first.id, reason="test: left out of the export")
    return study.keys, max(ack.revision, change.revision)


def test_live_study_exports_with_given_parameters_and_its_estimate(
    live_server: LiveServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    keys, revision = _fill(live_server)
    theta = {"Y_SX": 4.98, "mu_maxX": 0.094, "K_SX": 1.37, "K_PX": 0.065, "Y_SP": 1.63, "mu_maxP": 0.014,
             "k_m": 1.75, "k_i": 0.9}
    (tmp_path / "theta.json").write_text(json.dumps(theta))
    argv = ["petab", "export", "--url", live_server.url, "--key", keys["read"], "--json"]
    assert main([*argv, "--out", str(tmp_path / "given"), "--parameters", str(tmp_path / "theta.json")]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["n_measurements"] == 95 and data["nominal"] == theta  # 96 minus the excluded one
    problem = petab.Problem.from_yaml(data["yaml"])
    assert lint_problem(problem) is False
    feed = case_study_bodies()[1]["inputs"]["u_S"]
    assert [[problem.condition_df.at["AV2", c] for c in ("u_S__s1", "u_S__e1", "u_S__v1")]] == feed

    with ig.Client(live_server.url, keys["read"], timeout=60.0) as c:
        estimate = c.estimate.wait(revision, timeout=480.0, poll=20.0)
    assert estimate.status == "ok", estimate.message
    assert main([*argv, "--out", str(tmp_path / "estimate")]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["nominal"] == {n: p.value for n, p in estimate.parameters.items()}
    assert lint_problem(petab.Problem.from_yaml(data["yaml"])) is False


def test_live_export_bad_key_is_one_line(live_server: LiveServer, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    argv = ["petab", "export", "--url", live_server.url, "--key", "igbt_not_a_key", "--out", str(tmp_path / "x")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("igbt petab export: error: key:"), err
    monkeypatch.delenv("IGBT_API_KEY", raising=False)
    assert main(["petab", "export", "--url", live_server.url, "--out", str(tmp_path / "x")]) == 2
    assert capsys.readouterr().err.strip().startswith("igbt petab export: error: key: give --key")
    assert not (tmp_path / "x").exists()
