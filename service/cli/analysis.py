"""``igbt identifiability`` and ``igbt diagnose``: what a model can identify, and where it fails."""

from __future__ import annotations

import argparse
import shlex
import time
from typing import Any

from service.cli._common import (
    Command,
    check_counts,
    check_files,
    load_dataset_arg,
    load_model,
    load_noise,
    print_result,
    require,
)

__all__ = ["DIAGNOSE", "IDENTIFIABILITY"]


def _cmd_identifiability(args: argparse.Namespace) -> int:
    import numpy as np

    from igbt_core.identifiability import structural_identifiability

    spec = load_model(args.model)
    raw: str = args.initial_conditions
    known: str | list[str] = raw
    if raw not in ("unknown", "known"):
        known = [s.strip() for s in raw.split(",") if s.strip()]
        for name in known:
            require(name in spec.state_names, "initial_conditions",
                    f"{name!r} is not a state of the model (states: {', '.join(spec.state_names)})")
    t0 = time.perf_counter()
    result = structural_identifiability(
        spec.to_symbolic(), initial_conditions=known, inputs=args.inputs, rng=np.random.default_rng(args.seed)
    )
    data = result.to_json()
    data["model"] = spec.name
    data.setdefault("seconds", time.perf_counter() - t0)

    def human(d: dict[str, Any]) -> str:
        lines = [f"model {d['model']}: {d['assumption']}", ""]
        params = d["parameters"]
        width = max(len(p) for p in params)
        lines.append(" " * width + "  " + "  ".join(f"{o:>5}" for o in d["outputs"]))
        for j, p in enumerate(params):
            row = "  ".join(f"{'X' if d['m_id'][i][j] else '.':>5}" for i in range(len(d["outputs"])))
            lines.append(f"{p:<{width}}  {row}")
        lines.append("")
        lines.append("ranks: " + ", ".join(f"{o}={d['ranks'][o]}" for o in d["outputs"]))
        lines.append("Lie derivatives: " + ", ".join(f"{o}={d['n_derivatives'][o]}" for o in d["outputs"]))
        lines.append(f"time: {d['seconds']:.3f} s")
        return "\n".join(lines)

    print_result(data, args.json, human)
    return 0


def _add_identifiability(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "identifiability", help="structural identifiability matrix M_id of a model"
    )
    p.add_argument("model", help="built-in model name (fedbatch, fedbatch_haldane) or a spec JSON file")
    p.add_argument(
        "--initial-conditions",
        default="unknown",
        help="'unknown' (STRIKE-GOLDD default), 'known', or a comma-separated list of known states",
    )
    p.add_argument(
        "--inputs",
        default="constant",
        choices=("constant", "time_varying"),
        help="inputs constant between switches (u' = 0, default) or generic time courses (u, u', … generic)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    return p


def _cmd_diagnose(args: argparse.Namespace) -> int:
    check_counts(args, (("nsim", 1), ("nref", 1)))
    check_files(noise=args.noise, dataset=args.dataset)
    import numpy as np

    from igbt_core.discovery import fit_and_report

    from ..diagnoses import improvement_json

    noise = load_noise(args.noise)
    ds = load_dataset_arg(args.dataset)
    spec = load_model(args.model)
    report = improvement_json(fit_and_report(
        spec,
        ds.experiments,
        ds.measurements,
        noise,
        rng=np.random.default_rng(args.seed),
        n_sim=args.nsim,
        n_ref=args.nref,
    ))
    report = _link_design_command(report, args)

    def human(d: dict[str, Any]) -> str:
        lines = [d.get("summary", ""), ""]
        for f in d.get("failures", [])[:8]:
            lines.append(f"  ✗ {f.get('text') or f.get('description') or f}")
        lines.append("")
        lines.append("candidate effects (best first):")
        for c in d.get("candidates", [])[:8]:
            lines.append(
                f"  {c['effect']:<24} on {c['target']:<6} ΔΦ {c['delta_objective']:+9.2f}  ΔBIC {c['delta_bic']:+8.2f}"
                f"  LR p {c['lr_p_value'] if c['lr_p_value'] is not None else float('nan'):.2g}"
            )
        if d.get("recommendation"):
            lines += ["", str(d["recommendation"])]
        return "\n".join(lines)

    print_result(report, args.json, human)
    return 0


def _link_design_command(report: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    """Offline, a near-equivalent runner-up points to the command that designs the experiment
    telling the pair apart (the service queues that design itself, ``runner_up.design``)."""
    runner, cands = report.get("runner_up"), report.get("candidates") or []
    if not isinstance(runner, dict) or not runner.get("near_equivalent") or not cands:
        return report
    rivals = [f"{cands[0]['effect']}:{cands[0]['target']}", f"{runner['effect']}:{runner['target']}"]
    command = " ".join([
        "igbt design", shlex.quote(str(args.dataset)), "--model", shlex.quote(str(args.model)),
        "--objective discrimination", *(f"--rival {r}" for r in rivals),
        *(["--noise", shlex.quote(str(args.noise))] if args.noise else []), f"--seed {args.seed}",
    ])
    text = f" Run `{command}` for the experiment that tells them apart."
    return {**report, "runner_up": {**runner, "design": {"rivals": rivals, "command": command}},
            "recommendation": str(report.get("recommendation", "")) + text}


def _add_diagnose(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "diagnose", help="where the model fails and which effect is missing, for a dataset"
    )
    p.add_argument("dataset", help="a dataset directory (experiments.json + measurements.csv)")
    p.add_argument("--model", default="fedbatch", help="built-in name or spec JSON file")
    p.add_argument("--noise", default=None, help="noise model JSON {a: {...}, b: {...}} (default: Table II)")
    p.add_argument("--nsim", type=int, default=500)
    p.add_argument("--nref", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    return p


IDENTIFIABILITY = Command("identifiability", _add_identifiability, _cmd_identifiability)
DIAGNOSE = Command("diagnose", _add_diagnose, _cmd_diagnose)
