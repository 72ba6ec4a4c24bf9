"""``igbt --help`` starts fast: importing the command line and building its parser loads none of
the heavy libraries (each is imported by the command that needs it), in a fresh interpreter."""

from __future__ import annotations

import json
import subprocess
import sys

from service.cli import COMMANDS

#: what a command imports when it runs, never ``igbt --help`` or an argument error
HEAVY = ("numba", "sympy", "numpy", "scipy", "fastapi", "starlette", "sqlalchemy", "uvicorn", "pydantic", "httpx",
         "igbt_client", "rich")

_LOADED = f"print(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))"


def _python(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)


def _igbt(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "service.cli", *argv], capture_output=True, text=True, timeout=120,
                          check=False)


def test_building_the_parser_imports_nothing_heavy() -> None:
    out = _python(f"import json, sys\nimport service.cli\nservice.cli.build_parser()\n{_LOADED}")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == []
    # the package itself still loads the heavy modules for its own tests and code (lazily)
    out = _python(f"import json, sys\nimport service\n{_LOADED}\nfrom service import Worker, create_app, store\n"
                  f"{_LOADED}\nprint(Worker is sys.modules['service.worker'].Worker, store.__name__)")
    assert out.returncode == 0, out.stderr
    before, after, names = out.stdout.splitlines()
    assert json.loads(before) == [] and {"fastapi", "sqlalchemy", "numba"} <= set(json.loads(after))
    assert names == "True service.store"


def test_help_and_an_argument_error_import_nothing_heavy() -> None:
    code = (f"import contextlib, io, json, sys\nfrom service.cli import main\n"
            f"for argv in (['--help'], ['fit', '--nsim', 'x'], ['model', 'check', '--help'], ['admin', 'nope']):\n"
            f"    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):\n"
            f"        try:\n            main(argv)\n        except SystemExit:\n            pass\n{_LOADED}")
    out = _python(code)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == []


def test_help_lists_every_command() -> None:
    out = _igbt("--help")
    assert out.returncode == 0 and out.stderr == ""
    for command in COMMANDS:
        assert command.name in out.stdout
    assert "--debug" in out.stdout


def test_an_argument_error_is_argparse_usage_and_exit_2() -> None:
    out = _igbt("fit", "--nsim", "x")
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.startswith("usage: igbt fit")
    assert out.stderr.strip().splitlines()[-1] == "igbt fit: error: argument --nsim: invalid int value: 'x'"


def test_replay_arguments_come_from_the_client_when_used() -> None:
    """``replay``'s arguments are defined by ``igbt_client.replay.add_arguments``, on first use."""
    import argparse

    import igbt_client.replay as replay

    from service.cli import build_parser

    reference = replay.add_arguments(argparse.ArgumentParser(prog="igbt replay"))
    args = vars(build_parser().parse_args(["replay", "some/dir", "--speed", "60"]))
    expected = vars(reference.parse_args(["some/dir", "--speed", "60"]))
    assert {k: args[k] for k in expected} == expected
    out = _igbt("replay", "--help")
    assert out.returncode == 0
    assert out.stdout.split("\n\n", 1)[1] == reference.format_help().split("\n\n", 1)[1]


def test_bench_cli_reports_medians_against_bare_python() -> None:
    out = _igbt("bench", "cli", "--repeats", "1", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["baseline"] == "python -c pass" and data["repeats"] == 1
    commands = data["commands"]
    assert list(commands) == ["python -c pass", "import service.cli", "igbt --help",
                              "igbt fit --nsim x (argument error)"]
    assert [c["exit_codes"] for c in commands.values()] == [[0], [0], [0], [2]]
    base = commands["python -c pass"]["median_s"]
    for c in commands.values():
        assert c["median_s"] > 0
        assert abs(c["minus_baseline_s"] - (c["median_s"] - base)) < 1e-12
        assert abs(c["ratio"] - c["median_s"] / base) < 1e-9
