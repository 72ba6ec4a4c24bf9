"""Every ``igbt`` error from bad input is one line on stderr, ``igbt <command>: error: <field>: <message>``,
exit code 2 (and the JSON error on stdout with ``--json``); ``--debug`` shows the traceback; anything
unexpected is one ``internal error`` line, exit 1. Each case runs the real CLI in a fresh process."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from igbt_core.models.schema import starter_spec
from igbt_core.study.dataset import case_study_dataset, save_dataset
from service.cli import COMMANDS, Command, main


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cli-errors")
    ds = case_study_dataset()
    save_dataset(root / "ds", ds.experiments, ds.measurements)
    good = starter_spec("mine")
    bad = json.loads(json.dumps(good).replace("mu_max*", "mu_mx*"))  # a rate using an unknown symbol
    assert bad != good
    (root / "bad.json").write_text(json.dumps(bad))
    (root / "bad_config.json").write_text(json.dumps({"model": bad}))
    unknown_output = {**good, "outputs": {"c_Q": "P/V", "c_X": "X/V"}}  # no default noise for c_Q
    (root / "no_noise_config.json").write_text(json.dumps({"model": unknown_output}))
    (root / "broken.json").write_text('{"a": {"c_S": 0.1}')
    (root / "wrong_noise.json").write_text(json.dumps({"a": {"zz": 0.1}, "b": {}}))
    (root / "empty").mkdir()
    return root


def _igbt(cwd: Path, *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "service.cli", *argv], cwd=cwd, capture_output=True, text=True,
                          timeout=300, check=False)


DB = "sqlite:///./errors.db"


def _case(argv: list[str], command: str, field: str, words: str, slow: bool = False) -> Any:
    """argv, the command as named in the message, the field at fault, words of the message; ``slow``
    when the command imports numba and sympy before it can tell (a few seconds each)."""
    return pytest.param(argv, command, field, words, id=" ".join(argv), marks=[pytest.mark.slow] if slow else [])


CASES = [
    # a bad model file: an unknown symbol, a missing file, an unknown built-in
    _case(["identifiability", "bad.json"], "identifiability", "model.rates.mu", "unknown symbol: 'mu_mx'"),
    _case(["identifiability", "missing.json"], "identifiability", "model", "no such file"),
    _case(["identifiability", "nomodel"], "identifiability", "model", "unknown built-in model"),
    _case(["diagnose", "ds", "--model", "bad.json", "--json"], "diagnose", "model.rates.mu", "mu_mx", slow=True),
    _case(["design", "ds", "--model", "bad.json", "--json"], "design", "model.rates.mu", "mu_mx", slow=True),
    _case(["admin", "create-study", "--config", "bad_config.json", "--database", DB], "admin", "config.model.rates.mu",
          "mu_mx", slow=True),
    # a missing or invalid noise model
    _case(["diagnose", "ds", "--noise", "missing.json"], "diagnose", "noise", "no such file"),
    _case(["diagnose", "ds", "--noise", "broken.json"], "diagnose", "noise", "not valid JSON"),
    _case(["diagnose", "ds", "--noise", "wrong_noise.json"], "diagnose", "noise", "'zz'", slow=True),
    _case(["design", "ds", "--noise", "missing.json", "--json"], "design", "noise", "no such file"),
    _case(["design", "ds", "--noise", "broken.json"], "design", "noise", "not valid JSON"),
    _case(["admin", "create-study", "--config", "no_noise_config.json", "--database", DB], "admin", "config.noise",
          "c_Q", slow=True),
    # a missing dataset directory (or one without its files)
    _case(["diagnose", "nodir"], "diagnose", "dataset", "no such directory"),
    _case(["diagnose", "empty"], "diagnose", "dataset", "experiments.json", slow=True),
    _case(["design", "nodir", "--json"], "design", "dataset", "no such directory"),
    _case(["replay", "nodir"], "replay", "directory", "no such directory"),
    _case(["demo", "--dataset", "nodir"], "demo", "dataset", "no such directory"),
    # a bad option value
    _case(["identifiability", "fedbatch", "--initial-conditions", "m_S,foo"], "identifiability", "initial_conditions",
          "'foo'"),
    _case(["diagnose", "ds", "--nsim", "0"], "diagnose", "nsim", "≥ 1"),
    _case(["fit", "--nref", "0", "--json"], "fit", "nref", "≥ 1"),
    _case(["reproduce", "--methods", "M1,M9", "--out", "out"], "reproduce", "methods", "'M9'", slow=True),
    _case(["reproduce", "--runs", "0", "--out", "out"], "reproduce", "runs", "≥ 1"),
    _case(["serve", "--port", "99999"], "serve", "port", "65535"),
    _case(["serve", "--host", "0.0.0.0", "--no-auth"], "serve", "no_auth", "loopback"),
    _case(["admin", "create-study", "--config", '{"model": ', "--database", DB], "admin", "config", "not valid JSON"),
    _case(["admin", "create-key", "--database", DB], "admin", "study", "required"),
    _case(["admin", "create-key", "--study", "st_nope", "--database", DB], "admin", "study", "not found", slow=True),
    _case(["admin", "create-key", "--study", "st_nope", "--database", "nonsense"], "admin", "database", "URL",
          slow=True),
    _case(["loop", "--plant", "missing.json", "--model", "fedbatch"], "loop", "plant", "missing.json", slow=True),
]


@pytest.mark.parametrize(("argv", "command", "field", "words"), CASES)
def test_bad_input_is_one_line_naming_the_field(work: Path, argv: list[str], command: str, field: str,
                                                words: str) -> None:
    out = _igbt(work, *argv)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2, out.stderr
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith(f"igbt {command}: error: {field}: "), lines[0]
    assert words in lines[0]
    if "--json" in argv:
        assert json.loads(out.stdout)["error"]["field"] == field
    else:
        assert out.stdout == ""


def test_debug_shows_the_traceback(work: Path) -> None:
    out = _igbt(work, "--debug", "identifiability", "bad.json")
    assert out.returncode == 1
    assert out.stderr.startswith("Traceback") and "SpecError" in out.stderr


def _failing(_: argparse.Namespace) -> int:
    raise RuntimeError("a bug\nwith a second line")


def _add_failing(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser("failing")
    p.add_argument("--json", action="store_true")
    return p


def test_an_unexpected_error_is_one_internal_error_line(capsys: pytest.CaptureFixture[str]) -> None:
    commands = (*COMMANDS, Command("failing", _add_failing, _failing))
    assert main(["failing", "--json"], commands) == 1
    out = capsys.readouterr()
    assert out.out == ""
    assert out.err == "igbt failing: internal error: RuntimeError: a bug (rerun with --debug)\n"
    with pytest.raises(RuntimeError, match="a bug"):
        main(["--debug", "failing"], commands)
