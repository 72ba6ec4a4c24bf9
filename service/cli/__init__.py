"""The ``igbt`` command line. ``--json`` output is a contract for scripts."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from service import design_cli
from service import loop as loop_cli
from service.cli._common import Command
from service.cli.analysis import DIAGNOSE, IDENTIFIABILITY
from service.cli.bench import COMMAND as BENCH
from service.cli.model import COMMAND as MODEL
from service.cli.server import ADMIN, DEMO, REPLAY, SERVE, WORKER
from service.cli.study import CASESTUDY, FIT, REPRODUCE

__all__ = ["COMMANDS", "Command", "build_parser", "main"]

#: every subcommand, in the order of ``igbt --help``. Adding one is this one place: a module with
#: ``add_parser(subparsers) -> ArgumentParser`` and ``run(args) -> int``, and its entry here.
COMMANDS: tuple[Command, ...] = (
    IDENTIFIABILITY,
    BENCH,
    CASESTUDY,
    FIT,
    REPRODUCE,
    DIAGNOSE,
    SERVE,
    WORKER,
    ADMIN,
    REPLAY,
    DEMO,
    Command("design", design_cli.add_parser, design_cli.run),
    Command("loop", loop_cli.add_parser, loop_cli.run),
    MODEL,
)


def build_parser(commands: Sequence[Command] = COMMANDS) -> argparse.ArgumentParser:
    """The ``igbt`` parser: one subparser per entry of ``commands`` (its ``run`` as ``func``)."""
    parser = argparse.ArgumentParser(prog="igbt", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for command in commands:
        command.add_parser(sub).set_defaults(func=command.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, FileNotFoundError) as exc:
        print(f"igbt: error: {exc}", file=sys.stderr)
        return 2
