"""``igbt model check FILE`` and ``igbt model new [FILE]``: a model file of your own, first time right.

``check`` validates a model file (one line naming the field at fault, exit 2), then shows what
the service will make of it: states, parameters, inputs, outputs, the structural identifiability
matrix M_id under its assumption, the states' roles and which effects of the library apply where.
``new`` writes a commented starting file that ``check`` accepts. The format: docs/models.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from service.cli._common import Command, print_result

__all__ = ["COMMAND"]


class _RefusedError(Exception):
    """A model file ``check`` refuses: ``field`` at fault and the message."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field, self.message = field, message


# ------------------------------------------------------------------------------------- check
def _load(path: Path) -> Any:
    try:  # read first: an unreadable file is refused before the model code (sympy) is imported
        text = path.read_text()
    except FileNotFoundError:
        raise _RefusedError("", "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise _RefusedError("", f"cannot read the file ({exc})") from None
    from igbt_core.errors import SpecError
    from igbt_core.models import ModelSpec

    try:
        return ModelSpec.from_json(text)
    except SpecError as exc:
        raise _RefusedError(exc.field, exc.message) from None


def _identifiability(spec: Any, initial_conditions: str | list[str], inputs: str) -> dict[str, Any]:
    from igbt_core.identifiability import IdentifiabilityAssumption

    ics = initial_conditions if isinstance(initial_conditions, str) else tuple(initial_conditions)
    try:  # the service's analysis (seed 0) under the assumption a study would set
        result = IdentifiabilityAssumption(ics, inputs).analyse(spec.to_symbolic())
    except ValueError as exc:
        return {"error": str(exc)}
    data = result.to_json()
    keep = ("assumption", "outputs", "parameters", "m_id", "identifiable", "identifiable_joint", "known_states",
            "inputs")
    return {k: data[k] for k in keep}


def _effects(spec: Any) -> dict[str, dict[str, Any]]:
    """effect → the targets it applies to with default options, and those that need an option."""
    from igbt_core.discovery import EFFECTS
    from igbt_core.errors import SpecError

    out: dict[str, dict[str, Any]] = {}
    for name, effect in EFFECTS.items():
        pool = list(spec.rates) if effect.kind == "rate" else list(spec.state_names)
        targets: list[str] = []
        needs: dict[str, str] = {}
        failed: dict[str, str] = {}
        for target in pool:
            try:
                effect.apply(spec, target)
            except SpecError as exc:
                if exc.field.startswith("options."):
                    needs[target] = exc.message
                continue
            except _ANALYSIS_ERRORS as exc:  # the structural analysis could not decide (e.g. a complex value)
                failed[target] = f"{type(exc).__name__}: {exc}"
                continue
            targets.append(target)
        out[name] = {"kind": effect.kind, "title": effect.title, "targets": targets, "needs_option": needs,
                     "not_analysed": failed}
    return out


#: what the structural analysis of an odd model may raise (e.g. sqrt(S - 3) at a random point): reported
_ANALYSIS_ERRORS = (TypeError, ValueError, ArithmeticError)


def _roles(spec: Any) -> dict[str, Any]:
    from igbt_core.discovery.structure import roles

    try:
        return dict(roles(spec))
    except _ANALYSIS_ERRORS as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}


def check_report(
    spec: Any, initial_conditions: str | list[str] = "unknown", inputs: str = "constant"
) -> dict[str, Any]:
    """What ``igbt model check`` prints (``--json``) for a valid spec."""
    return {
        "valid": True,
        "model": spec.name,
        "description": spec.description,
        "states": [{"name": s.name, "unit": s.unit, "nonnegative": s.nonnegative, "description": s.description}
                   | ({"intensive": True} if s.intensive else {}) for s in spec.states],
        **({"volume": spec.volume} if spec.volume is not None else {}),  # written only when set, like to_json
        "parameters": [{"name": p.name, "lower": p.lower, "upper": p.upper, "unit": p.unit, "scale": p.scale,
                        "nominal": p.nominal, "description": p.description} for p in spec.parameters],
        "inputs": list(spec.inputs),
        "constants": dict(spec.constants),
        "rates": dict(spec.rates),
        "outputs": dict(spec.outputs),
        "identifiability": _identifiability(spec, initial_conditions, inputs),
        "roles": _roles(spec),
        "effects": _effects(spec),
    }


def _cmd_check(args: argparse.Namespace) -> int:
    raw: str = args.initial_conditions
    known: str | list[str] = raw if raw in ("unknown", "known") else [s.strip() for s in raw.split(",") if s.strip()]
    try:
        spec = _load(Path(args.file))
        if isinstance(known, list):
            unknown = [s for s in known if s not in spec.state_names]
            if unknown:
                raise _RefusedError("--initial-conditions", f"{unknown[0]!r} is not a state of the model")
    except _RefusedError as exc:
        if args.json:
            print(json.dumps({"valid": False, "file": str(args.file), "field": exc.field, "message": exc.message}))
        print(f"igbt model check: {args.file}: {exc}", file=sys.stderr)
        return 2
    print_result(check_report(spec, known, args.inputs), args.json, _human)
    return 0


# ------------------------------------------------------------------------------------ human
def _human(d: dict[str, Any]) -> str:
    lines = [f"model {d['model']}: valid", *([f"  {d['description']}"] if d["description"] else []), ""]
    lines += _section("states", _state_lines(d["states"]) + _withdrawal_lines(d))
    lines += _section("parameters", _parameter_lines(d["parameters"]))
    lines += _section("inputs", d["inputs"] or ["none"])
    lines += _section("constants", [f"{k} = {v:g}" for k, v in d["constants"].items()] or ["none"])
    lines += _section("rates", [f"{k} = {v}" for k, v in d["rates"].items()] or ["none"])
    lines += _section("outputs", [f"{k} = {v}" for k, v in d["outputs"].items()])
    lines += _m_id(d["identifiability"])
    r = d["roles"]
    lines += ["roles found from the equations:",
              *([f"  not found: {r['error']}"] if "error" in r else
                [f"  {label}: {', '.join(r[key]) or 'none'}" for key, label in
                 (("biomass", "biomass (X' = r*X)"), ("substrates", "substrates (consumed)"),
                  ("products", "products (formed)"), ("growth_rates", "growth rates"))]), ""]
    lines.append("effects of the library (effect -> targets):")
    width = max(len(n) for n in d["effects"])
    for name, e in d["effects"].items():
        lines.append(f"  {name:<{width}}  {', '.join(e['targets']) or 'none'}")
        for target, why in e["needs_option"].items():
            lines.append(f"  {'':<{width}}  ({target}: {why})")
        for target, why in e["not_analysed"].items():
            lines.append(f"  {'':<{width}}  ({target}: not analysed: {why})")
    return "\n".join(lines)


def _state_lines(states: list[dict[str, Any]]) -> list[str]:
    w = max(len(s["name"]) for s in states)
    u = max(len(s["unit"] or "-") for s in states)
    return [f"{s['name']:<{w}}  {s['unit'] or '-':<{u}}  {'' if s['nonnegative'] else '(may be negative) '}"
            f"{s['description']}".rstrip() for s in states]


def _withdrawal_lines(d: dict[str, Any]) -> list[str]:
    """What a sample withdrawal does in this model (nothing is printed for a model without a volume)."""
    if d.get("volume") is None:
        return []
    others = [s for s in d["states"] if s["name"] != d["volume"]]
    scaled = [s["name"] for s in others if not s.get("intensive")]
    kept = [s["name"] for s in others if s.get("intensive")]
    return [f"volume {d['volume']}: a withdrawal scales {', '.join(scaled) or 'no state'} by 1 - v/{d['volume']}"
            + (f" and leaves {', '.join(kept)} (intensive)" if kept else "")]


def _parameter_lines(params: list[dict[str, Any]]) -> list[str]:
    if not params:
        return ["none"]
    w = max(len(p["name"]) for p in params)
    bounds = [f"[{p['lower']:g}, {p['upper']:g}]" for p in params]
    b = max(len(x) for x in bounds)
    u = max(len(p["unit"] or "-") for p in params)
    nominals = ["" if p["nominal"] is None else f"nominal {p['nominal']:g}  " for p in params]
    return [f"{p['name']:<{w}}  {bx:<{b}}  {p['unit'] or '-':<{u}}  {p['scale']}  {nx}{p['description']}".rstrip()
            for p, bx, nx in zip(params, bounds, nominals, strict=True)]


def _section(title: str, rows: list[str]) -> list[str]:
    return [f"{title}:", *[f"  {r}" for r in rows], ""]


def _m_id(ident: dict[str, Any]) -> list[str]:
    if "error" in ident:
        return ["structural identifiability: not computed: " + ident["error"], ""]
    outs, params = ident["outputs"], ident["parameters"]
    lines = ["structural identifiability M_id (X: identifiable from that output alone)",
             f"  assumption: {ident['assumption']}"]
    width = max([len(p) for p in params] + [5])
    cols = [max(len(o), 3) for o in outs]
    lines.append("  " + " " * width + "  " + "  ".join(f"{o:>{c}}" for o, c in zip(outs, cols, strict=True)))
    for j, p in enumerate(params):
        row = "  ".join(f"{'X' if ident['m_id'][i][j] else '.':>{c}}" for i, c in enumerate(cols))
        lines.append(f"  {p:<{width}}  {row}")
    never = [p for p in params if p not in ident["identifiable_joint"]]
    lines.append(f"  from all outputs jointly: {', '.join(ident['identifiable_joint']) or 'none'} identifiable"
                 + (f"; not identifiable: {', '.join(never)}" if never else ""))
    return [*lines, ""]


# -------------------------------------------------------------------------------------- new
def _cmd_new(args: argparse.Namespace) -> int:
    from igbt_core.models.schema import starter_spec

    text = json.dumps(starter_spec(args.name), indent=2) + "\n"
    if args.file is None:
        sys.stdout.write(text)
        return 0
    path = Path(args.file)
    if path.exists() and not args.force:
        print(f"igbt model new: {path} exists (use --force to overwrite)", file=sys.stderr)
        return 2
    try:
        path.write_text(text)
    except OSError as exc:
        print(f"igbt model new: {path}: cannot write ({exc.strerror or exc})", file=sys.stderr)
        return 2
    print(f"wrote {path} (model {args.name!r}); edit it, then: igbt model check {path}")
    return 0


# ------------------------------------------------------------------------------------ parser
def _add_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "model", help="check a model file of your own, or write a starting one",
        description="Model files: JSON in the format of docs/models.md (GET /model/schema).")
    msub = p.add_subparsers(dest="model_command", required=True, metavar="{check,new}")
    c = msub.add_parser("check", help="validate a model file; show M_id, roles and the effects that apply",
                        description="Validate a model file (one line naming the field at fault, exit 2), then "
                        "show its states, parameters, inputs, outputs, the structural identifiability matrix "
                        "M_id (with its assumption), the states' roles and effect -> targets of the library.")
    c.add_argument("file", help="the model's JSON file")
    c.add_argument("--initial-conditions", default="unknown",
                   help="for M_id: 'unknown' (the service's default assumption), 'known', or known states a,b")
    c.add_argument("--inputs", default="constant", choices=("constant", "time_varying"),
                   help="for M_id: inputs constant between switches (default) or generic time courses")
    c.add_argument("--json", action="store_true", help="machine-readable output")
    c.set_defaults(model_func=_cmd_check)
    n = msub.add_parser("new", help="write a commented starting model file",
                        description="Write a commented starting model (a Monod fed-batch in mass form) to FILE, "
                        "or to standard output without FILE. Keys beginning with '_' are comments.")
    n.add_argument("file", nargs="?", help="where to write (default: standard output)")
    n.add_argument("--name", default="my_process", help="the model's name (default: my_process)")
    n.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    n.set_defaults(model_func=_cmd_new)
    return p


def _run(args: argparse.Namespace) -> int:
    return int(args.model_func(args))


COMMAND = Command("model", _add_parser, _run)
