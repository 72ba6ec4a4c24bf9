"""``igbt examples NAME --out DIR``: a worked example on a public real dataset (docs/real-data.md)."""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path
from typing import Any

from service.cli._common import Command, print_result

_NAMES = ("biolector", "hplc")


def _run(args: argparse.Namespace) -> int:
    from igbt_core.realdata import EXAMPLES

    module, function = EXAMPLES[args.name].split(":")
    written = getattr(importlib.import_module(module), function)(Path(args.out))
    result = {"example": args.name, "out": str(written.out), "files": [p.name for p in written.files],
              "summary": written.summary, "counts": written.counts}
    print_result(result, args.json, lambda d: f"wrote {', '.join(d['files'])} to {d['out']}\n{d['summary']}")
    return 0


def _add_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "examples",
        help="write a worked example on a public real dataset (biolector, hplc)",
        description="Write a public real dataset in igbt's dataset format with its plain model and study "
        "config: experiments.json, measurements.csv, model.json, study.json (docs/real-data.md).",
    )
    p.add_argument("name", choices=_NAMES, help="biolector (pseudobatch's RoboLector yeast fed-batches) or "
                   "hplc (dtuprosys's lignocellulosic fermentation)")
    p.add_argument("--out", required=True, help="the directory to write (created)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    return p


COMMAND = Command("examples", _add_parser, _run)
