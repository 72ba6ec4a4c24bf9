"""The ``igbt`` command line. ``--json`` output is a contract for scripts."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["main"]


def _print(data: dict[str, Any], as_json: bool, human: Callable[[dict[str, Any]], str]) -> None:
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


def _load_model(name: str) -> Any:
    from igbt_core.models import ModelSpec, get_builtin

    path = Path(name)
    if path.suffix == ".json" or path.exists():
        return ModelSpec.from_json(path.read_text())
    return get_builtin(name)


# ----------------------------------------------------------------------------- identifiability
def _cmd_identifiability(args: argparse.Namespace) -> int:
    import numpy as np

    from igbt_core.identifiability import structural_identifiability

    spec = _load_model(args.model)
    raw: str = args.initial_conditions
    known: str | list[str] = raw
    if raw not in ("unknown", "known"):
        known = [s.strip() for s in raw.split(",") if s.strip()]
    t0 = time.perf_counter()
    result = structural_identifiability(
        spec.to_symbolic(), initial_conditions=known, rng=np.random.default_rng(args.seed)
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

    _print(data, args.json, human)
    return 0


# ----------------------------------------------------------------------------- bench
def _cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "simulate":
        from igbt_core.benchmarks.simulate import bench_simulate
        from igbt_core.simulate import SimOptions

        say = (lambda m: print(f"# {m}", file=sys.stderr)) if not args.json else None
        data = bench_simulate(
            n=args.samples,
            seed=args.seed,
            repeats=args.repeats,
            options=SimOptions(rtol=args.rtol, atol=args.atol),
            progress=say,
        )

        def human(d: dict[str, Any]) -> str:
            s, g = d["screening"], d["sensitivities"]
            return "\n".join(
                [
                    f"screening {s['samples']} samples × {s['experiments']} experiments (median of {s['repeats']}):",
                    f"  igbt     {s['seconds'] * 1e3:9.1f} ms   infeasible {s['infeasible']}",
                    f"  baseline {s['baseline_seconds'] * 1e3:9.1f} ms   infeasible {s['baseline_infeasible']}"
                    f"   (scipy solve_ivp LSODA, numpy RHS)",
                    f"  speedup  {s['speedup']:9.1f} ×",
                    f"  max error {s['max_error_sigma']:.2e} σ (baseline {s['baseline_max_error_sigma']:.2e} σ);"
                    f" within 0.01 σ: {100 * s['fraction_within_0.01_sigma']:.2f} % of samples",
                    f"  reference infeasible {s['reference_infeasible']}, falsely rejected {s['false_infeasible']}",
                    f"sensitivities ({g['dimension']}-dim, 3 experiments):",
                    f"  igbt     {g['seconds'] * 1e3:9.3f} ms",
                    f"  baseline {g['baseline_seconds'] * 1e3:9.3f} ms",
                    f"  speedup  {g['speedup']:9.1f} ×   max error {g['max_error_sigma']:.2e} σ per unit log10 θ",
                    f"kernels: cold compile {d['compile']['cold_seconds']:.2f} s,"
                    f" cached load {d['compile']['cached_seconds']:.3f} s",
                    f"M_id of the case study: {d['identifiability']['seconds']:.3f} s",
                ]
            )

        from igbt_core.benchmarks.compile import bench_compile
        from igbt_core.benchmarks.identifiability import bench_identifiability

        data["compile"] = bench_compile()
        data["identifiability"] = bench_identifiability()
        _print(data, args.json, human)
        return 0
    print(f"unknown benchmark {args.what!r}", file=sys.stderr)
    return 2


# ----------------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="igbt", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("identifiability", help="structural identifiability matrix M_id of a model")
    p.add_argument("model", help="built-in model name (fedbatch, fedbatch_haldane) or a spec JSON file")
    p.add_argument(
        "--initial-conditions",
        default="unknown",
        help="'unknown' (STRIKE-GOLDD default), 'known', or a comma-separated list of known states",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_identifiability)

    p = sub.add_parser("bench", help="benchmarks (figures with a baseline measured in the same run)")
    p.add_argument("what", choices=["simulate"])
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rtol", type=float, default=1e-6)
    p.add_argument("--atol", type=float, default=1e-8)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, FileNotFoundError) as exc:
        print(f"igbt: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
