"""The docs/models.md examples that name the service, not only the core: the worked example's study
config is what ``igbt admin create-study --config FILE`` takes, an experiment may give its initial
state as concentrations with the volume, and the page's identifiability commands
(``igbt model check --initial-conditions known --inputs time_varying``, the study setting
``identifiability`` and a bad value of it). The page's config (its ```python block, over the page's
model file) goes through the command line into a SQLite study whose app serves it."""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from igbt_core.models import ModelSpec
from service import Settings, create_app
from service.cli import main

DOC = Path(__file__).resolve().parents[2] / "docs" / "models.md"


def _blocks() -> list[tuple[str, str]]:
    return [(info.strip(), body) for info, body in re.findall(r"^```([^\n]*)\n(.*?)^```", DOC.read_text(), re.M | re.S)]


def _run_block(body: str, namespace: dict[str, Any]) -> None:
    with contextlib.redirect_stdout(io.StringIO()):
        exec(compile(body, DOC.name, "exec"), namespace)


def _page_examples(tmp_path: Path) -> tuple[dict[str, Any], Any]:
    """The page's study ``config`` and its experiment ``run`` (its python blocks, in its directory)."""
    blocks = _blocks()
    model_file = next(body for info, body in blocks if info == "json yeast.json")
    (tmp_path / "yeast.json").write_text(model_file)
    python = [body for info, body in blocks if info == "python"]
    namespace: dict[str, Any] = {"__name__": "__docs__"}
    _run_block(next(b for b in python if "Experiment(" in b), namespace)  # model and the experiment run
    _run_block(next(b for b in python if "StudyConfig" in b), namespace)  # config
    return namespace["config"], namespace["run"]


def _cli(*argv: str) -> dict[str, Any]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(list(argv))
    assert code == 0, (argv, out.getvalue())
    result: dict[str, Any] = json.loads(out.getvalue())
    return result


def test_the_pages_config_creates_a_study_through_the_cli_that_takes_its_experiment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    config, run = _page_examples(tmp_path)
    (tmp_path / "study.json").write_text(json.dumps(config))
    database = f"sqlite:///{tmp_path}/igbt.db"
    study = _cli("admin", "create-study", "--database", database, "--name", "yeast", "--config", "study.json",
                 "--json")["study_id"]
    key = _cli("admin", "create-key", "--database", database, "--study", study, "--role", "write", "--json")["secret"]

    app = create_app(Settings(database_url=database, inprocess_worker=False, log_level="WARNING"))
    try:
        with TestClient(app) as client:
            client.headers["Authorization"] = f"Bearer {key}"
            spec = client.get("/model").json()["spec"]
            assert spec["name"] == "yeast_nitrogen" and [s["name"] for s in spec["states"]] == ["S", "N", "X", "E", "V"]
            assert spec == ModelSpec.from_json((tmp_path / "yeast.json").read_text()).to_json()  # the page's model
            body = {"id": run.id, "role": "fit", "initial_state": dict(run.initial_state),
                    "inputs": {k: [list(p) for p in v] for k, v in run.inputs.items()}, "t_end": run.t_end}
            assert set(body["initial_state"]) == {"c_S", "c_N", "c_X", "c_E", "V"}  # concentrations with V
            r = client.post("/experiments", json=body)
            assert r.status_code == 201, r.text
            stored = client.get(f"/experiments/{run.id}").json()
            assert stored["initial_state"] == body["initial_state"] and stored["inputs"] == body["inputs"], stored
            assert client.get("/study").json()["name"] == "yeast"
    finally:
        app.state.engine.dispose()


def _cli_text(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(argv))
    return code, out.getvalue(), err.getvalue()


def _printed_m_id(text: str) -> tuple[str, list[list[str]]]:
    """The assumption line and the rows (parameter, X/. per output) of ``igbt model check``'s M_id."""
    lines = text.splitlines()
    start = lines.index("structural identifiability M_id (X: identifiable from that output alone)")
    assumption = lines[start + 1].strip().removeprefix("assumption: ")
    rows = []
    for line in lines[start + 3:]:
        if line.strip().startswith("from all outputs jointly"):
            break
        rows.append(line.split())
    return assumption, rows


def test_the_pages_identifiability_commands(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``igbt model check --initial-conditions known --inputs time_varying`` prints the core's M_id under
    that assumption; ``igbt admin create-study`` with the page's ``identifiability`` setting stores it
    (GET /study), and a bad value is refused naming ``identifiability.known_values.E``, storing nothing."""
    from igbt_core.identifiability import structural_identifiability

    monkeypatch.chdir(tmp_path)
    config, _ = _page_examples(tmp_path)
    code, out, err = _cli_text("model", "check", "yeast.json", "--initial-conditions", "known", "--inputs",
                               "time_varying")
    assert code == 0 and err == "", err
    assumption, rows = _printed_m_id(out)
    spec = ModelSpec.from_json((tmp_path / "yeast.json").read_text())
    ref = structural_identifiability(spec.to_symbolic(), initial_conditions="known", inputs="time_varying",
                                     rng=np.random.default_rng(0))
    assert assumption == ref.assumption and assumption.startswith("initial conditions known"), assumption
    assert [r[0] for r in rows] == list(ref.parameters) == list(spec.parameter_names)
    assert [[int(c == "X") for c in r[1:]] for r in rows] == ref.m_id.T.astype(int).tolist(), rows

    database = f"sqlite:///{tmp_path}/igbt.db"
    setting = {"initial_conditions": "known", "inputs": "time_varying"}
    (tmp_path / "known.json").write_text(json.dumps({**config, "identifiability": setting}))
    (tmp_path / "bad.json").write_text(json.dumps({**config, "identifiability": {"known_values": {"E": "zero"}}}))
    code, out, err = _cli_text("admin", "create-study", "--database", database, "--name", "y", "--config", "bad.json")
    assert code == 2 and out == "", out
    assert err.strip().splitlines() == [err.strip()] and "config.identifiability.known_values.E" in err, err
    study = _cli("admin", "create-study", "--database", database, "--name", "y", "--config", "known.json",
                 "--json")["study_id"]  # the name is free: the refused config stored nothing
    key = _cli("admin", "create-key", "--database", database, "--study", study, "--role", "read", "--json")["secret"]
    app = create_app(Settings(database_url=database, inprocess_worker=False, log_level="WARNING"))
    try:
        with TestClient(app) as client:
            stored = client.get("/study", headers={"Authorization": f"Bearer {key}"}).json()["config"]
            assert {k: stored["identifiability"][k] for k in setting} == setting, stored["identifiability"]
    finally:
        app.state.engine.dispose()
