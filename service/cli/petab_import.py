"""``igbt petab import PROBLEM.yaml --out DIR``: a PEtab v1 problem as an igbt study on disk.

DIR gets the dataset (``experiments.json``, ``measurements.csv``: the format of ``igbt replay``
and ``igbt fit --dataset``), ``model.json`` (a ModelSpec) and ``study.json`` (noise model and
method settings). The mapping is :func:`igbt_core.petab.to_study.import_study` (docs/petab.md);
what does not map ends with exit 2 and one line naming the table row or SBML element.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from service.cli._common import CliError, print_result

__all__ = ["add_import_parser", "require_petab", "run_import"]


def require_petab() -> None:
    """The ``petab`` extra is installed, or a CliError naming it."""
    try:
        import libsbml  # noqa: F401
        import petab.v1  # noqa: F401
        import sbmlmath  # noqa: F401
    except ImportError as exc:
        raise CliError("", f"the PEtab import needs the 'petab' extra (pip install 'igbt[petab]'): {exc}") from None


def run_import(args: argparse.Namespace) -> int:
    if not Path(args.problem).is_file():
        raise CliError("problem", "no such file")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CliError("out", "exists and is not a directory")
    require_petab()
    from igbt_core.petab.to_study import import_study
    from igbt_core.study.dataset import save_dataset

    study = import_study(args.problem, name=args.name)
    save_dataset(out, study.experiments, study.measurements)
    (out / "model.json").write_text(json.dumps(study.model.to_json(), indent=1) + "\n")
    (out / "study.json").write_text(json.dumps(study.study_json(), indent=1) + "\n")
    data = {
        "out": str(out),
        "model": study.model.name,
        "experiments": len(study.experiments),
        "measurements": len(study.measurements),
        "states": list(study.model.state_names),
        "parameters": list(study.model.parameter_names),
        "inputs": list(study.model.inputs),
        "outputs": list(study.model.output_names),
        "renamed": study.names,
    }
    print_result(data, args.json, _human)
    return 0


def _human(d: dict[str, Any]) -> str:
    lines = [f"wrote {d['out']}: {d['experiments']} experiments, {d['measurements']} measurements, model {d['model']}"
             f" ({len(d['states'])} states, {len(d['parameters'])} parameters, inputs {d['inputs'] or 'none'},"
             f" outputs {', '.join(d['outputs'])})"]
    lines += [f"  renamed {k} -> {v}" for k, v in d["renamed"].items()]
    return "\n".join(lines)


def add_import_parser(psub: Any) -> None:
    p = psub.add_parser(
        "import",
        help="a PEtab problem as an igbt study: dataset directory, model.json, study.json",
        description="Map a PEtab v1 problem onto an igbt study (docs/petab.md): DIR/experiments.json and "
        "DIR/measurements.csv (the dataset format), DIR/model.json (a ModelSpec), DIR/study.json (noise model, "
        "method settings). What an igbt study cannot express is refused, naming the table row or SBML element.",
    )
    p.add_argument("problem", help="the PEtab problem's YAML file")
    p.add_argument("--out", required=True, help="the directory to write")
    p.add_argument("--name", default=None, help="the model's name (default: the YAML file's stem)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
