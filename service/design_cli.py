"""``igbt design DIR --model MODEL``: the next experiment for a dataset directory, offline.

The model is fitted first exactly as ``igbt diagnose`` fits it (:func:`igbt_core.discovery.fit_and_report`:
M5 with the computed M_id, then the baseline refit of the diagnosis); for discrimination the rivals
are the two best by BIC among the model and the diagnosis's candidates
(:func:`service.designs.default_rivals`, as the service) unless ``--rival EFFECT:TARGET`` names them (``current`` is
the model itself). The design space defaults to what the dataset suggests: the last fit
experiment's length, sample count, constants and initial state, concentrations of its initial
state within ¼…4×, every input the data use within ``[0, 3 × its largest level]`` on 10 pieces.
``--json`` prints :meth:`igbt_core.design.DesignResult.to_json` plus how the model was fitted.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["add_parser", "run"]


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``design`` on an ``argparse`` subparsers object; returns the parser."""
    p = subparsers.add_parser("design", help="the next experiment for precision or model discrimination (offline)")
    p.add_argument("dataset", help="a dataset directory (experiments.json + measurements.csv, as igbt replay)")
    p.add_argument("--model", default="fedbatch", help="built-in name or spec JSON file")
    p.add_argument("--objective", choices=["precision", "discrimination"], default="precision")
    p.add_argument("--criterion", choices=["D", "A", "E", "Ds"], default="D", help="precision criterion")
    p.add_argument("--parameters", default="", help="Ds: comma-separated parameters of interest")
    p.add_argument("--robust", type=int, default=0, help="precision: average over N parameter samples")
    p.add_argument(
        "--rival",
        action="append",
        default=[],
        metavar="EFFECT:TARGET",
        help=("a rival model (repeat; 'current' is the model itself); default: the two best by BIC of the model "
              "and the diagnosis's candidates"),
    )
    p.add_argument("--t-end", type=float, default=None, help="horizon of the new experiment (h)")
    p.add_argument("--samples", type=int, default=None, help="sampling times per output")
    p.add_argument("--pieces", type=int, default=None, help="pieces of every designed input (0: no input)")
    p.add_argument(
        "--initial",
        action="append",
        default=[],
        metavar="NAME=LO:HI",
        help="initial-state range (names of the experiment body's initial_state; V:V fixes a value)",
    )
    p.add_argument("--input", action="append", default=[], metavar="NAME=LO:HI", help="input range")
    p.add_argument("--min-spacing", type=float, default=0.0, help="minimum time between samples of an output")
    p.add_argument("--window", default=None, metavar="LO:HI", help="allowed sampling window (h)")
    p.add_argument("--separate-sampling", action="store_true", help="each output gets its own sampling times")
    p.add_argument("--max-volume", type=float, default=None)
    p.add_argument("--volume", default="V", help="the volume state (for --max-volume)")
    p.add_argument("--bound", action="append", default=[], metavar="NAME=LO:HI", help="state/output bounds")
    p.add_argument("--total-input", action="append", default=[], metavar="NAME=MAX", help="cap on ∫ input dt")
    p.add_argument("--baseline", default=None, help="experiment id to compare with (default: the last fit one)")
    p.add_argument("--budget", type=int, default=1000, help="candidate designs evaluated by the optimiser")
    p.add_argument("--noise", default=None, help="noise model JSON {a: {...}, b: {...}} (default: Table II)")
    p.add_argument("--nsim", type=int, default=500)
    p.add_argument("--nref", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)
    return p  # type: ignore[no-any-return]


def run(args: argparse.Namespace) -> int:
    """Fit, design, print; 2 with the field named on stderr when the request is impossible."""
    from igbt_core.errors import IgbtError

    try:
        data = _design(args)
    except IgbtError as exc:
        print(f"igbt design: error: {exc}", file=sys.stderr)
        if args.json:
            print(json.dumps({"error": {"field": exc.field, "message": exc.message}}, indent=1))
        return 2
    if args.json:
        print(json.dumps(data, indent=1))
    else:
        print(_human(data))
    return 0


# --------------------------------------------------------------------------------------------- parsing
def _range(text: str, where: str) -> tuple[str, tuple[float, float]]:
    from igbt_core.design import DesignError

    name, sep, rest = text.partition("=")
    lo, sep2, hi = rest.partition(":")
    try:
        if not (name and sep and sep2):
            raise ValueError
        out = (float(lo), float(hi))
    except ValueError:
        raise DesignError(f"expected NAME=LO:HI, got {text!r}", field=f"{where}.{name or '?'}") from None
    if not all(math.isfinite(v) for v in out):
        raise DesignError("bounds must be finite", field=f"{where}.{name}")
    return name, out


def _cap(text: str) -> tuple[str, float]:
    from igbt_core.design import DesignError

    name, sep, value = text.partition("=")
    try:
        if not (name and sep):
            raise ValueError
        return name, float(value)
    except ValueError:
        raise DesignError(f"expected NAME=MAX, got {text!r}", field=f"constraints.total_input.{name or '?'}") from None


def _load_model(name: str) -> Any:
    from igbt_core.models import ModelSpec, get_builtin

    path = Path(name)
    if path.suffix == ".json" or path.exists():
        return ModelSpec.from_json(path.read_text())
    return get_builtin(name)


# --------------------------------------------------------------------------------------------- the run
def _design(args: argparse.Namespace) -> dict[str, Any]:
    import numpy as np

    from igbt_core.design import OptimiserSettings, design_experiment
    from igbt_core.estimation.noise import NoiseModel
    from igbt_core.study.dataset import load_dataset

    spec = _load_model(args.model)
    ds = load_dataset(args.dataset)
    noise = NoiseModel.from_dict(json.loads(Path(args.noise).read_text())) if args.noise else NoiseModel.case_study()
    rivals_wanted = [_parse_rival(spec, r) for r in args.rival]
    space, constraints, baseline = _space(args, spec, ds)
    space.check(spec)  # an impossible request fails before the (long) fit
    constraints.check(spec, space)
    effects = sorted({e for e, _ in rivals_wanted if e != "current"}) if rivals_wanted else None
    if args.objective == "precision":
        effects = []
    fitted = _fit(spec, ds, noise, args, effects)
    problem, improvement = fitted
    if args.objective == "precision":
        from igbt_core.design import precision_objective

        params = tuple(p.strip() for p in args.parameters.split(",") if p.strip())
        objective: Any = precision_objective(
            problem,
            improvement.baseline.x,
            criterion=args.criterion,
            parameters=params,
            robust=args.robust,
            rng=np.random.default_rng(args.seed + 1),
        )
    else:
        objective = _discrimination(problem, improvement, rivals_wanted, noise, np.random.default_rng(args.seed + 2))
    result = design_experiment(
        objective,
        space,
        constraints,
        rng=np.random.default_rng(args.seed),
        baseline=baseline,
        settings=OptimiserSettings(budget=args.budget),
        seed=args.seed,
    )
    out = result.to_json()
    out["model"] = spec.name
    out["estimate"] = {
        "method": "M5 + the diagnosis's baseline refit",
        "objective": float(improvement.baseline.phi),
        "parameters": dict(zip(spec.parameter_names, (float(10**v) for v in improvement.baseline.x), strict=True)),
    }
    return out


def _parse_rival(spec: Any, text: str) -> tuple[str, str]:
    from igbt_core.design import DesignError
    from igbt_core.discovery import apply_effect
    from igbt_core.errors import SpecError

    if text == "current":
        return "current", ""
    effect, sep, target = text.partition(":")
    if not (effect and sep and target):
        raise DesignError(f"expected EFFECT:TARGET or 'current', got {text!r}", field="rival")
    try:
        apply_effect(spec, effect, target)
    except SpecError as exc:
        raise DesignError(exc.message, field="rival") from None
    return effect, target


def _fit(spec: Any, ds: Any, noise: Any, args: argparse.Namespace, effects: Sequence[str] | None) -> tuple[Any, Any]:
    """The diagnosis's fit: (the problem, its ImprovementResult) — candidates only for ``effects``."""
    import numpy as np

    from igbt_core.discovery import fit_and_report
    from igbt_core.estimation.problem import Problem
    from igbt_core.simulate.initial_states import extend_experiments

    fitted = fit_and_report(
        spec,
        ds.experiments,
        ds.measurements,
        noise,
        rng=np.random.default_rng(args.seed),
        n_sim=args.nsim,
        n_ref=args.nref,
        effects=effects,
    )
    problem = Problem(spec, extend_experiments(spec, ds.experiments), ds.measurements, noise)
    return problem, fitted.improvement


def _discrimination(problem: Any, improvement: Any, wanted: list[tuple[str, str]], noise: Any, rng: Any) -> Any:
    from igbt_core.design import DesignError, discrimination_objective, rival
    from igbt_core.discovery import problem_for

    from .designs import default_rivals

    candidates = {(c.effect, c.target): c for c in improvement.ranking.candidates}
    if not wanted:
        wanted = list(default_rivals([(c.effect, c.target, c.evidence.delta_bic)
                                      for c in improvement.ranking.candidates]))
        if len(wanted) < 2:
            raise DesignError("the diagnosis fitted no candidate; name rivals with --rival", field="rival")
    if len(wanted) == 1:
        wanted = [("current", ""), *wanted] if wanted[0][0] != "current" else wanted
    rivals = []
    for effect, target in wanted:
        if effect == "current":
            rivals.append(rival(f"current ({problem.model.name})", problem, improvement.baseline.x))
            continue
        c = candidates.get((effect, target))
        if c is None:
            raise DesignError(f"{effect}:{target} could not be fitted (skipped by the diagnosis)", field="rival")
        rivals.append(rival(f"{effect}({target})", problem_for(c.spec, problem), c.fit.x))
    return discrimination_objective(rivals, noise, rng)


# --------------------------------------------------------------------------------------------- the space
def _space(args: argparse.Namespace, spec: Any, ds: Any) -> tuple[Any, Any, Any]:
    """Design space, constraints and baseline from the arguments and the dataset
    (:func:`service.designs.design_space`, as the service's ``design`` job)."""
    from igbt_core.design import DesignError

    from .designs import SpaceOptions, design_space

    if args.baseline is not None and not any(e.id == args.baseline for e in ds.experiments):
        raise DesignError(f"no experiment {args.baseline!r} in the dataset", field="baseline")
    window = _range(f"window={args.window}", "sampling")[1] if args.window else None
    opts = SpaceOptions(
        t_end=args.t_end, samples=args.samples, pieces=args.pieces,
        initial=tuple((n, lo, hi) for n, (lo, hi) in (_range(t, "initial_state") for t in args.initial)),
        inputs=tuple((n, lo, hi) for n, (lo, hi) in (_range(t, "inputs") for t in args.input)),
        min_spacing=args.min_spacing, window=window, shared_sampling=not args.separate_sampling,
        max_volume=args.max_volume, volume=args.volume,
        bounds=tuple((n, lo, hi) for n, (lo, hi) in (_range(b, "constraints.bounds") for b in args.bound)),
        total_input=tuple(_cap(c) for c in args.total_input), reference=args.baseline,
    )
    return design_space(spec, ds.experiments, ds.measurements, opts)


def _human(d: dict[str, Any]) -> str:
    lines = [d["text"], ""]
    body = d["design"]
    lines.append(
        f"experiment {body['id']}: t_end {body['t_end']:g} h, initial state "
        + ", ".join(f"{k}={v:.4g}" for k, v in body["initial_state"].items())
    )
    for name, pieces in body["inputs"].items():
        lines.append(f"  {name}: " + ", ".join(f"[{a:g}, {b:g}] {v:.4g}" for a, b, v in pieces))
    for o, ts in body["t_samples"].items():
        lines.append(f"  samples {o}: " + ", ".join(f"{t:.3g}" for t in ts))
    lines.append(
        f"criterion {d['criterion']}: {d['criterion_value']:.4g} vs {d['baseline_value']:.4g} "
        f"({d['baseline']}), gain {d['gain']:.3g}×; {d['evaluations']} candidates in {d['seconds']:.1f} s"
    )
    return "\n".join(lines)
