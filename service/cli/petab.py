"""``igbt petab llh PROBLEM.yaml``: PEtab's log-likelihood of a PEtab v1 problem, simulated by igbt.

The problem is imported by :mod:`igbt_core.petab` (docs/petab.md): what it does not support is
refused with one line naming the SBML element or table row (exit 2), never answered wrongly.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

from service.cli._common import CliError, Command, print_result

__all__ = ["COMMAND"]


def _theta(problem: Any, spec: str) -> Any:
    """The estimated parameters (linear scale): the nominal values, with those in FILE replaced.

    FILE is a JSON object ``{parameterId: value}`` or a PEtab parameter table (its
    ``nominalValue`` column); values are on the linear scale, as PEtab's nominal values are."""
    import numpy as np

    theta = np.array(problem.nominal, dtype=float)
    if spec == "nominal":
        return theta
    path = Path(spec)
    try:
        text = path.read_text()
    except OSError as exc:
        raise CliError("parameters", f"cannot read the file ({exc.strerror or exc})") from None
    if path.suffix == ".json":
        try:
            given = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CliError("parameters", f"not valid JSON ({exc.msg})") from None
        if not isinstance(given, dict):
            raise CliError("parameters", "must be a JSON object {parameterId: value}")
    else:
        import petab.v1 as petab

        table = petab.get_parameter_df(str(path))
        given = {str(k): v for k, v in table["nominalValue"].items() if str(k) in problem.parameter_ids}
    for key, value in given.items():
        if key not in problem.parameter_ids:
            raise CliError(f"parameters.{key}", "is not an estimated parameter of the problem")
        if not isinstance(value, int | float) or isinstance(value, bool) or not np.isfinite(value):
            raise CliError(f"parameters.{key}", "must be a finite number")
        theta[problem.parameter_ids.index(key)] = float(value)
    return theta


def _median_seconds(fn: Any, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _run(args: argparse.Namespace) -> int:
    if args.petab_command == "export":
        from service.cli.petab_export import run_export

        return run_export(args)
    if args.petab_command == "import":
        from service.cli.petab_import import run_import

        return run_import(args)
    if args.repeat < 1:
        raise CliError("repeat", "must be at least 1")
    if not Path(args.problem).is_file():
        raise CliError("problem", "no such file")
    try:
        import libsbml  # noqa: F401
        import petab.v1  # noqa: F401
        import sbmlmath  # noqa: F401
    except ImportError as exc:
        raise CliError("", f"the PEtab import needs the 'petab' extra (pip install 'igbt[petab]'): {exc}") from None
    from igbt_core.petab import import_problem

    t0 = time.perf_counter()
    problem = import_problem(args.problem)
    theta = _theta(problem, args.parameters)
    result = problem.likelihood(theta, gradient=True)  # the first run also loads the kernels
    compile_seconds = time.perf_counter() - t0
    sim = _median_seconds(lambda: problem.likelihood(theta), args.repeat)
    sens = _median_seconds(lambda: problem.likelihood(theta, gradient=True), args.repeat)
    data = {
        "llh": result.llh,
        "chi2": result.chi2,
        "n_measurements": result.n_measurements,
        "simulation_seconds": sim,
        "sensitivity_seconds": sens,
        "compile_seconds": compile_seconds,
    }
    print_result(data, args.json, _human)
    return 0


def _human(d: dict[str, Any]) -> str:
    return (
        f"llh {d['llh']:.6f}  chi2 {d['chi2']:.6f}  ({d['n_measurements']} measurements)\n"
        f"simulation {d['simulation_seconds']:.3g} s, with sensitivities {d['sensitivity_seconds']:.3g} s, "
        f"import and compile {d['compile_seconds']:.3g} s"
    )


def _add_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "petab",
        help="PEtab v1 problems: the log-likelihood under igbt's simulator",
        description="PEtab v1 problems (an SBML model and its tables), imported by igbt (docs/petab.md).",
    )
    psub = p.add_subparsers(dest="petab_command", required=True, metavar="{llh,export}")
    llh = psub.add_parser(
        "llh",
        help="PEtab's log-likelihood at given parameters",
        description="PEtab's log-likelihood and chi2 at the nominal parameters or those of FILE, with the "
        "median seconds of a simulation and of one with forward sensitivities, and the import/compile seconds.",
    )
    llh.add_argument("problem", help="the PEtab problem's YAML file")
    llh.add_argument(
        "--parameters",
        default="nominal",
        help="'nominal' (the parameter table's nominal values, the default), a JSON object "
        "{parameterId: value} or a PEtab parameter table (linear-scale values)",
    )
    llh.add_argument("--repeat", type=int, default=5, help="timed repetitions (the median is reported)")
    llh.add_argument("--json", action="store_true", help="machine-readable output")
    from service.cli.petab_export import add_export_parser

    add_export_parser(psub)
    from service.cli.petab_import import add_import_parser

    add_import_parser(psub)
    psub.metavar = "{llh,export,import}"
    return p


COMMAND = Command("petab", _add_parser, _run)
