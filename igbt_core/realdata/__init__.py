"""Worked examples on public real cultivation datasets (issue 17).

Each example module (``biolector``, ``hplc``) reads its dataset from the installed package that
publishes it and writes an igbt dataset directory: ``experiments.json`` and ``measurements.csv``
(the format of ``igbt replay``), ``model.json`` (the plain candidate model) and ``study.json``.
``igbt examples NAME --out DIR`` runs ``write_example`` of the module registered in ``EXAMPLES``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["EXAMPLES", "ExampleFiles"]


@dataclass(frozen=True)
class ExampleFiles:
    """What an example wrote: its directory, the files in it, and a one-paragraph summary."""

    out: Path
    files: tuple[Path, ...]
    summary: str
    counts: dict[str, int] = field(default_factory=dict)


#: example name -> "module:function" of its ``write_example(out: Path) -> ExampleFiles``; imported
#: on use, so ``igbt --help`` does not import the datasets' packages.
EXAMPLES: dict[str, str] = {
    "biolector": "igbt_core.realdata.biolector:write_example",
    "hplc": "igbt_core.realdata.hplc:write_example",
}
