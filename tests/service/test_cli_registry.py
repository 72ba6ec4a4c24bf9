"""The ``igbt`` subcommands come from one registry: adding a command is one entry."""

from __future__ import annotations

import argparse
from typing import Any

import pytest

from service.cli import COMMANDS, Command, build_parser, main


def _subcommands(parser: argparse.ArgumentParser) -> list[str]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return list(action.choices)


def test_the_registry_is_the_parser_in_help_order() -> None:
    names = [c.name for c in COMMANDS]
    assert names == [
        "identifiability", "bench", "casestudy", "fit", "reproduce", "diagnose",
        "serve", "worker", "admin", "replay", "demo", "design", "loop", "model", "petab", "examples",
    ]
    assert _subcommands(build_parser()) == names


def test_a_new_command_is_one_registry_entry(capsys: pytest.CaptureFixture[str]) -> None:
    def add_parser(sub: Any) -> argparse.ArgumentParser:
        p: argparse.ArgumentParser = sub.add_parser("hello", help="say hello")
        p.add_argument("--name", default="world")
        return p

    def run(args: argparse.Namespace) -> int:
        print(f"hello {args.name}")
        return 0

    parser = build_parser((*COMMANDS, Command("hello", add_parser, run)))
    args = parser.parse_args(["hello", "--name", "igbt"])
    assert args.func(args) == 0
    assert capsys.readouterr().out == "hello igbt\n"


def test_bench_rejects_an_unknown_benchmark(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["bench", "nonsense"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err
