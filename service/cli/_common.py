"""Helpers shared by the command modules: one way to print a result, one way to load a model."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["Command", "print_result", "load_model"]


@dataclass(frozen=True)
class Command:
    """One ``igbt`` subcommand: ``add_parser(subparsers)`` adds and returns its parser, ``run(args)``
    executes it and returns the exit code."""

    name: str
    add_parser: Callable[[Any], argparse.ArgumentParser]
    run: Callable[[argparse.Namespace], int]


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


def load_model(name: str) -> Any:
    """A built-in model by name, or a spec JSON file."""
    from igbt_core.models import ModelSpec, get_builtin

    path = Path(name)
    if path.suffix == ".json" or path.exists():
        return ModelSpec.from_json(path.read_text())
    return get_builtin(name)
