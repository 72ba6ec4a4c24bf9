"""``igbt model new`` / ``igbt model check`` and ``GET /model/schema``: a model file of one's own,
checked against the core's own analyses (structural identifiability, the effect library)."""

from __future__ import annotations

import ast
import json
import sys
from pathlib import Path
from typing import Any

import jsonschema_rs
import numpy as np
import pytest
from service_helpers import Env, make_env, make_settings

from igbt_core.discovery import EFFECTS
from igbt_core.discovery.structure import roles
from igbt_core.identifiability import structural_identifiability
from igbt_core.models import ModelSpec
from igbt_core.models.schema import model_json_schema
from service.cli import main

CHECK = ["model", "check"]


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_new_writes_a_commented_file_that_check_accepts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "mine.json"
    code, out, _ = _run(capsys, "model", "new", "--name", "fermenter_3", str(path))
    assert code == 0 and f"igbt model check {path}" in out
    data = json.loads(path.read_text())
    assert data["name"] == "fermenter_3" and data["_comment"].startswith("A model of your process")
    code, out, err = _run(capsys, *CHECK, str(path))
    assert code == 0 and err == ""
    assert out.startswith("model fermenter_3: valid\n")
    for section in ("states:", "parameters:", "inputs:", "outputs:", "structural identifiability M_id",
                    "assumption: initial conditions unknown", "roles found from the equations:",
                    "effects of the library (effect -> targets):"):
        assert section in out, section


def test_new_never_overwrites_without_force(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "mine.json"
    path.write_text("{}")
    code, _, err = _run(capsys, "model", "new", str(path))
    assert code == 2 and "exists" in err and path.read_text() == "{}"
    assert _run(capsys, "model", "new", "--force", str(path))[0] == 0
    assert json.loads(path.read_text())["name"] == "my_process"


def test_new_without_a_file_prints_the_model(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(capsys, "model", "new", "--name", "x1")
    assert code == 0 and ModelSpec.from_json(out).name == "x1"


def _yeast(tmp_path: Path) -> Path:
    """A nitrogen-limited yeast culture with states named S, N, X, E, V (not the case study)."""
    spec = {
        "name": "yeast_N", "states": ["S", "N", "X", "E", "V"], "inputs": ["F"], "constants": {"S_in": 400.0},
        "parameters": [{"name": n, "lower": lo, "upper": hi} for n, lo, hi in
                       (("mu_max", 0.01, 1.0), ("K_S", 1e-3, 10.0), ("K_N", 1e-4, 1.0), ("Y_XS", 0.01, 1.0),
                        ("Y_XN", 1.0, 50.0), ("Y_EX", 0.1, 20.0))],
        "rates": {"c_S": "S/V", "c_N": "N/V", "mu": "mu_max*c_S/(K_S + c_S)*c_N/(K_N + c_N)"},
        "derivatives": {"S": "-mu*X/Y_XS + F*S_in", "N": "-mu*X/Y_XN", "X": "mu*X", "E": "Y_EX*mu*X", "V": "F"},
        "outputs": {"c_S": "S/V", "c_N": "N/V", "c_X": "X/V", "c_E": "E/V"},
    }
    path = tmp_path / "yeast.json"
    path.write_text(json.dumps(spec))
    return path


def test_check_json_agrees_with_the_core_analyses(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _yeast(tmp_path)
    code, out, _ = _run(capsys, *CHECK, str(path), "--json")
    assert code == 0
    report = json.loads(out)
    spec = ModelSpec.from_json(path.read_text())
    assert report["valid"] is True and report["model"] == "yeast_N"
    assert [s["name"] for s in report["states"]] == ["S", "N", "X", "E", "V"]
    assert [p["name"] for p in report["parameters"]] == list(spec.parameter_names)
    assert report["inputs"] == ["F"] and report["outputs"] == dict(spec.outputs)
    ident = structural_identifiability(spec.to_symbolic(), rng=np.random.default_rng(0))
    assert report["identifiability"]["m_id"] == ident.m_id.tolist()
    assert report["identifiability"]["assumption"] == ident.assumption
    assert report["roles"] == roles(spec)
    assert {e: v["targets"] for e, v in report["effects"].items()} == {e: eff.targets(spec)
                                                                       for e, eff in EFFECTS.items()}
    assert report["effects"]["death"]["targets"] == ["X"]
    assert "options.substrate" in report["effects"]["haldane"]["needs_option"]["mu"]


def test_check_with_known_initial_conditions(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _yeast(tmp_path)
    code, out, _ = _run(capsys, *CHECK, str(path), "--json", "--initial-conditions", "known")
    assert code == 0
    ident = json.loads(out)["identifiability"]
    spec = ModelSpec.from_json(path.read_text())
    ref = structural_identifiability(spec.to_symbolic(), initial_conditions="known", rng=np.random.default_rng(0))
    assert ident["m_id"] == ref.m_id.tolist() and ident["assumption"].startswith("initial conditions known")


def test_check_reports_what_the_structural_analysis_cannot_decide(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """sqrt(S - 3) is complex at the analysis' random points in [0.5, 2]: S's role cannot be
    decided there, so S gets none (no substrate, no maintenance target) and the rest is analysed
    as usual — no error, no traceback."""
    data = json.loads(_yeast(tmp_path).read_text())
    data["derivatives"]["S"] = "-mu*X*sqrt(S - 3)/Y_XS + F*S_in"
    path = _bad(tmp_path, "odd.json", json.dumps(data))
    code, out, err = _run(capsys, *CHECK, str(path), "--json")
    assert code == 0 and err == ""
    report = json.loads(out)
    assert "error" not in report["roles"]
    assert report["roles"]["substrates"] == ["N"] and report["roles"]["biomass"] == ["X"]
    assert report["effects"]["maintenance"]["targets"] == ["N"]
    assert report["effects"]["maintenance"]["not_analysed"] == {}
    assert report["effects"]["death"]["targets"] == ["X"]
    code, out, _ = _run(capsys, *CHECK, str(path))
    assert code == 0 and "TypeError" not in out


def _bad(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("edit", "field", "words"),
    [
        (lambda d: d["rates"].__setitem__("mu", "mu_max*c_S/(K_S + c_Z)"), "rates.mu", "unknown symbol: 'c_Z'"),
        (lambda d: d["parameters"][0].__setitem__("scale", "lin"), "parameters.mu_max.scale", "log10"),
        (lambda d: d["states"].__setitem__(0, "exp"), "states.exp", "function of the expression language"),
        (lambda d: d["derivatives"].pop("V"), "derivatives.V", "no derivative given"),
        (lambda d: d.__setitem__("unit", "g"), "unit", "unknown field"),
    ],
)
def test_check_names_the_field_in_one_line_with_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: Any, field: str, words: str
) -> None:
    data = json.loads(_yeast(tmp_path).read_text())
    edit(data)
    path = _bad(tmp_path, "bad.json", json.dumps(data))
    code, out, err = _run(capsys, *CHECK, str(path))
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith(f"igbt model check: {path}: {field}: ") and words in err
    code, out, _ = _run(capsys, *CHECK, str(path), "--json")
    assert code == 2 and json.loads(out) == {"valid": False, "file": str(path), "field": field,
                                             "message": json.loads(out)["message"]}


def test_check_reports_bad_json_and_missing_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _bad(tmp_path, "broken.json", '{"name": "x",\n "states": [}')
    code, _, err = _run(capsys, *CHECK, str(path))
    assert code == 2 and err == f"igbt model check: {path}: spec: invalid JSON at line 2, column 13: Expecting value\n"
    code, _, err = _run(capsys, *CHECK, str(tmp_path / "none.json"))
    assert code == 2 and err == f"igbt model check: {tmp_path / 'none.json'}: no such file\n"
    code, _, err = _run(capsys, *CHECK, str(_yeast(tmp_path)), "--initial-conditions", "S,Z")
    assert code == 2 and "--initial-conditions: 'Z' is not a state of the model" in err


def test_the_command_module_imports_nothing_heavy_at_module_level() -> None:
    import service.cli.model as module

    tree = ast.parse(Path(module.__file__).read_text())
    top = {alias.name.split(".")[0] for node in tree.body if isinstance(node, ast.Import) for alias in node.names}
    top |= {(node.module or "").split(".")[0] for node in tree.body if isinstance(node, ast.ImportFrom)}
    assert top <= {"__future__", "argparse", "json", "sys", "pathlib", "typing", "service"}, top
    froms = {node.module for node in tree.body if isinstance(node, ast.ImportFrom)}
    assert froms <= {"__future__", "pathlib", "typing", "service.cli._common"}, froms
    assert sys.modules["service.cli.model"] is module


# ------------------------------------------------------------------------------- GET /model/schema
def test_the_schema_route_serves_the_core_schema_without_a_key(env: Env) -> None:
    r = env.client.get("/model/schema")
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/json")
    assert r.json() == model_json_schema()
    validator = jsonschema_rs.Draft202012Validator(r.json())
    assert validator.is_valid(env.client.get("/model", headers=env.h("read")).json()["spec"])


def test_the_schema_is_in_the_openapi_document(env: Env) -> None:
    op = env.client.get("/openapi.json").json()["paths"]["/model/schema"]["get"]
    media = op["responses"]["200"]["content"]["application/json"]
    assert media["example"] == model_json_schema()
    assert "security" not in op


def test_a_study_of_ones_own_model_stores_a_spec_the_schema_accepts(tmp_path: Path) -> None:
    spec = json.loads(_yeast(tmp_path).read_text())
    env = make_env(make_settings(f"sqlite:///{tmp_path}/own.db"))
    try:
        from service import create_key, create_study

        study = create_study(env.settings, "own", {"model": spec, "noise": {
            "a": {o: 0.05 for o in spec["outputs"]}, "b": {o: 0.05 for o in spec["outputs"]}}})
        key = create_key(env.settings, study, "read")
        stored = env.client.get("/model", headers={"Authorization": f"Bearer {key}"}).json()["spec"]
        assert jsonschema_rs.Draft202012Validator(model_json_schema()).is_valid(stored)
        assert stored["states"][1]["name"] == "N" and stored["parameters"][0]["name"] == "mu_max"
    finally:
        env.client.close()
        env.app.state.engine.dispose()
