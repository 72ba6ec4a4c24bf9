"""Helpers shared by the command modules: one way to print a result, to load a model, a noise
model or a dataset named by an argument, and to turn bad input into one line naming the field.

This module imports nothing heavy at import time (``igbt --help`` builds every parser): numpy,
the core's models and the service are imported inside the functions that need them.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from igbt_core.errors import IgbtError

__all__ = [
    "CliError", "Command", "Parser", "add_deferred", "argument", "check_counts", "check_files", "describe_error",
    "join_field", "load_dataset_arg", "load_model", "load_noise", "print_result", "read_json", "require",
    "require_dir",
]


@dataclass(frozen=True)
class Command:
    """One ``igbt`` subcommand: ``add_parser(subparsers)`` adds and returns its parser, ``run(args)``
    executes it and returns the exit code."""

    name: str
    add_parser: Callable[[Any], argparse.ArgumentParser]
    run: Callable[[argparse.Namespace], int]


class Parser(argparse.ArgumentParser):
    """The parser class of the subcommands. ``defer(define)`` adds a subcommand's arguments on its
    first use (parsing, help or usage), so that building ``igbt``'s parser (``igbt --help``) need
    not import the module that defines them (``igbt replay``'s live in the HTTP client)."""

    _pending: Callable[[argparse.ArgumentParser], Any] | None = None

    def defer(self, define: Callable[[argparse.ArgumentParser], Any]) -> None:
        self._pending = define

    def _define(self) -> None:
        define, self._pending = self._pending, None
        if define is not None:
            define(self)

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:  # type: ignore[override]
        self._define()
        return super().parse_known_args(args, namespace)

    def format_usage(self) -> str:
        self._define()
        return super().format_usage()

    def format_help(self) -> str:
        self._define()
        return super().format_help()


def add_deferred(parser: argparse.ArgumentParser, define: Callable[[argparse.ArgumentParser], Any]) -> None:
    """``define(parser)`` on first use when ``parser`` is a :class:`Parser`, else now."""
    if isinstance(parser, Parser):
        parser.defer(define)
    else:
        define(parser)


# ------------------------------------------------------------------------------------------ errors
class CliError(Exception):
    """Bad input to a command: ``field`` (an argument, or a dotted path inside the file an
    argument names: ``model.rates.mu``) and ``message``."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field, self.message = field, message


def require(ok: bool, field: str, message: str) -> None:
    """Raise :class:`CliError` ``field: message`` unless ``ok``."""
    if not ok:
        raise CliError(field, message)


def join_field(prefix: str, inner: str | None) -> str:
    """``model`` + ``rates.mu`` → ``model.rates.mu``; an ``inner`` already under ``prefix`` stays."""
    if not inner or inner == prefix or inner.startswith(f"{prefix}.") or not prefix:
        return inner or prefix
    return f"{prefix}{inner}" if inner.startswith("[") else f"{prefix}.{inner}"


def describe_error(exc: BaseException) -> tuple[str, str] | None:
    """``(field, message)`` of an error that is the user's input at fault ("" when the error names
    no field), or ``None`` for anything else (a bug, or the service failing)."""
    if isinstance(exc, CliError | IgbtError):
        return exc.field or "", exc.message
    service_error = getattr(sys.modules.get("service.errors"), "ServiceError", None)
    if service_error is not None and isinstance(exc, service_error):
        return (exc.field or "", exc.message) if exc.status_code < 500 else None  # type: ignore[attr-defined]
    validation_error = getattr(sys.modules.get("pydantic"), "ValidationError", None)
    if validation_error is not None and isinstance(exc, validation_error):
        first = exc.errors()[0]  # type: ignore[attr-defined]
        return ".".join(str(p) for p in first.get("loc", ())), str(first.get("msg", ""))
    if isinstance(exc, json.JSONDecodeError):
        return "", f"not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})"
    if isinstance(exc, OSError):
        if exc.filename is None:
            return "", str(exc)
        return "", f"{(exc.strerror or type(exc).__name__).lower()}: {exc.filename}"
    if isinstance(exc, ValueError):
        return "", (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    return None


@contextmanager
def argument(field: str) -> Iterator[None]:
    """Bad input met while reading the argument ``field`` becomes a :class:`CliError` naming it
    (an error's own field under it: ``model`` + ``rates.mu``)."""
    try:
        yield
    except Exception as exc:
        found = describe_error(exc)
        if found is None:
            raise
        raise CliError(join_field(field, found[0]), found[1]) from exc


# ------------------------------------------------------------------------------------------ output
def print_result(data: dict[str, Any], as_json: bool, human: Callable[[dict[str, Any]], str]) -> None:
    """``data`` as indented JSON (the scripts' contract) or as ``human(data)``."""
    if as_json:
        print(json.dumps(data, indent=1, default=_json_default))
    else:
        print(human(data))


def _json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


# ------------------------------------------------------------------------------------------ inputs
def load_model(name: str, field: str = "model") -> Any:
    """A built-in model by name, or a spec JSON file; bad input names ``field`` (``model.rates.mu``).
    The file is read before the models (sympy) are imported: a missing one fails at once."""
    path = Path(name)
    with argument(field):
        text = path.read_text() if path.suffix == ".json" or path.exists() else None
        from igbt_core.models import ModelSpec, get_builtin

        return get_builtin(name) if text is None else ModelSpec.from_json(text)


def load_noise(path: str | None, field: str = "noise") -> Any:
    """The noise model of a JSON file ``{a: {...}, b: {...}}``, or Table II's without one."""
    data = read_json(path, field) if path else None
    from igbt_core.estimation.noise import NoiseModel

    if data is None:
        return NoiseModel.case_study()
    with argument(field):
        return NoiseModel.from_dict(data)


def load_dataset_arg(directory: str, field: str = "dataset") -> Any:
    """A dataset directory (experiments.json + measurements.csv); bad input names ``field``."""
    require_dir(directory, field)
    from igbt_core.study.dataset import load_dataset

    with argument(field):
        return load_dataset(directory)


def read_json(path: str, field: str) -> Any:
    """The JSON in the file ``path`` (the argument ``field``)."""
    with argument(field):
        return json.loads(Path(path).read_text())


def require_dir(directory: str, field: str) -> None:
    require(Path(directory).is_dir(), field, f"no such directory: {directory}")


def check_files(*, noise: str | None = None, dataset: str | None = None) -> None:
    """What can be checked before numba and sympy are imported (seconds): the noise file is JSON,
    the dataset directory exists. A command calls it first, so that such a mistake fails at once."""
    if noise:
        read_json(noise, "noise")
    if dataset is not None:
        require_dir(dataset, "dataset")


def check_counts(args: argparse.Namespace, minima: Sequence[tuple[str, int]]) -> None:
    """Each integer option ``name`` given (not None) is at least its minimum."""
    for name, low in minima:
        value = getattr(args, name, None)
        require(value is None or value >= low, name, f"must be ≥ {low} (got {value})")
