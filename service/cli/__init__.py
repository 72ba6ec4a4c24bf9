"""The ``igbt`` command line. ``--json`` output is a contract for scripts.

Bad input ends a command with one line on stderr, ``igbt <command>: error: <field>: <message>``
(and ``{"error": {"field", "message"}}`` on stdout with ``--json``), exit code 2; anything else
with ``igbt <command>: internal error: <type>: <message> (rerun with --debug)``, exit 1.
``igbt --debug <command> …`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from service import design_cli
from service import loop as loop_cli
from service.cli._common import (
    Command,
    Parser,
    check_files,
    describe_error,
    load_dataset_arg,
    load_model,
    load_noise,
)
from service.cli.analysis import DIAGNOSE, IDENTIFIABILITY
from service.cli.bench import COMMAND as BENCH
from service.cli.examples import COMMAND as EXAMPLES
from service.cli.model import COMMAND as MODEL
from service.cli.petab import COMMAND as PETAB
from service.cli.server import ADMIN, DEMO, REPLAY, SERVE, WORKER
from service.cli.study import CASESTUDY, FIT, REPRODUCE

__all__ = ["COMMANDS", "Command", "build_parser", "main"]


def _run_design(args: argparse.Namespace) -> int:
    """``igbt design``, its model, noise and dataset checked first (the error names the argument)."""
    check_files(noise=args.noise, dataset=args.dataset)
    load_noise(args.noise)
    load_dataset_arg(args.dataset)
    load_model(args.model)
    return design_cli.run(args)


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
    Command("design", design_cli.add_parser, _run_design),
    Command("loop", loop_cli.add_parser, loop_cli.run),
    MODEL,
    PETAB,
    EXAMPLES,
)


def build_parser(commands: Sequence[Command] = COMMANDS) -> argparse.ArgumentParser:
    """The ``igbt`` parser: one subparser per entry of ``commands`` (its ``run`` as ``func``)."""
    parser = argparse.ArgumentParser(prog="igbt", description=__doc__.split("\n\n")[0])
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for command in commands:
        command.add_parser(sub).set_defaults(func=command.run)
    return parser


def main(argv: Sequence[str] | None = None, commands: Sequence[Command] = COMMANDS) -> int:
    """Run ``igbt`` on ``argv`` (default: ``sys.argv[1:]``); returns the exit code."""
    parser = build_parser(commands)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"igbt {_command_name(args)}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if args.debug:
            raise
        return _report(args, exc)


#: service and settings field names → the option that sets them
_OPTION_OF = {"study_id": "study", "database_url": "database"}


def _report(args: argparse.Namespace, exc: Exception) -> int:
    """One line on stderr (and the JSON error with ``--json``); the exit code."""
    name = _command_name(args)
    found = describe_error(exc)
    if found is None:
        text = (str(exc).strip().splitlines() or [""])[0]
        print(f"igbt {name}: internal error: {type(exc).__name__}: {text} (rerun with --debug)", file=sys.stderr)
        return 1
    field, message = found
    field = _OPTION_OF.get(field, field) or _guess_field(args, exc)
    print(f"igbt {name}: error: {field}: {message}" if field else f"igbt {name}: error: {message}", file=sys.stderr)
    if getattr(args, "json", False):
        print(json.dumps({"error": {"field": field or None, "message": message}}, indent=1))
    return 2


def _command_name(args: argparse.Namespace) -> str:
    """``diagnose``, or ``model check`` for a command with its own subcommands."""
    nested = [v for k, v in vars(args).items() if k.endswith("_command") and isinstance(v, str)]
    return " ".join([str(getattr(args, "command", "") or ""), *nested]).strip()


def _guess_field(args: argparse.Namespace, exc: Exception) -> str:
    """The argument a field-less error is about: the file it could not read or parse, or the
    argument whose value its message quotes; "" when none is."""
    values = {k: v for k, v in vars(args).items() if isinstance(v, str) and v and k not in ("command",)}
    filename = getattr(exc, "filename", None)
    for key, value in values.items():
        if filename is not None and (Path(str(filename)) == Path(value) or Path(value) in Path(str(filename)).parents):
            return key
        if isinstance(exc, json.JSONDecodeError) and exc.doc in (value, _text(value)):
            return key
    quoted = [k for k, v in values.items() if len(v) > 1 and v in str(exc)]
    return max(quoted, key=lambda k: len(values[k]), default="")


def _text(path: str) -> str | None:
    try:
        return Path(path).read_text()
    except (OSError, UnicodeDecodeError, ValueError):
        return None
