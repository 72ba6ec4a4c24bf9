"""Custom terms: a user's own term added to a state derivative or multiplied onto a rate.

The term is parsed by the same whitelist parser as every model expression
(:func:`~igbt_core.models.expr.parse_expression`) over the model's names plus the new parameters,
each of which must occur in it; errors name ``custom.expression``, ``custom.parameters.<name>``,
``custom.target`` or ``custom.mode``. :func:`custom_effect` wraps a term as an
:class:`~igbt_core.discovery.effect.Effect` so that it can be ranked with the library's effects.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import sympy as sp

from igbt_core.discovery.effect import Effect
from igbt_core.discovery.spec_edit import all_names, parse_raw, target_suffix, with_changes
from igbt_core.discovery.structure import generic_point, substituted
from igbt_core.errors import SpecError
from igbt_core.models.spec import ModelSpec, Parameter

__all__ = ["custom_effect", "custom_term"]


def _new_parameters(new_parameters: Mapping[str, Any] | Sequence[Parameter]) -> list[Parameter]:
    if isinstance(new_parameters, Mapping):
        out = []
        for name, d in new_parameters.items():
            where = f"custom.parameters.{name}"
            if isinstance(d, Parameter):
                out.append(d)
                continue
            if not isinstance(d, Mapping):
                raise SpecError("must be an object {lower, upper, nominal?, unit?}", field=where)
            unknown = set(d) - {"lower", "upper", "nominal", "unit", "description"}
            if unknown:
                raise SpecError("unknown field", field=f"{where}.{sorted(unknown)[0]}")
            for req in ("lower", "upper"):
                if req not in d:
                    raise SpecError("required", field=f"{where}.{req}")
            out.append(
                Parameter(
                    str(name),
                    d["lower"],
                    d["upper"],
                    str(d.get("unit", "")),
                    "log10",
                    d.get("nominal"),
                    str(d.get("description", "custom term parameter")),
                )
            )
        return out
    return list(new_parameters)


def _custom_apply(
    spec: ModelSpec,
    target: str,
    expression: str,
    new_parameters: Mapping[str, Any] | Sequence[Parameter],
    mode: str | None,
) -> tuple[ModelSpec, str, str, str]:
    """The spec with the term (no provenance), the state/rate name, its group and the mode."""
    spec.validate()
    if not isinstance(target, str):
        raise SpecError("must be a state or rate name", field="custom.target")
    group, _, name = target.rpartition(".")
    if group not in ("", "derivatives", "rates"):
        raise SpecError("must be a state, 'derivatives.<state>' or 'rates.<rate>'", field="custom.target")
    is_state = name in spec.derivatives and group != "rates"
    is_rate = name in spec.rates and group != "derivatives" and not is_state
    if not (is_state or is_rate):
        raise SpecError(f"{name!r} is neither a state nor a rate of the model", field="custom.target", token=name)
    mode = mode or ("add" if is_state else "multiply")
    if mode not in ("add", "multiply"):
        raise SpecError("must be 'add' or 'multiply'", field="custom.mode", token=str(mode))
    if not isinstance(expression, str):
        raise SpecError("must be an expression string", field="custom.expression")
    params = _new_parameters(new_parameters)
    existing = all_names(spec)
    for p in params:
        if p.name in existing:
            raise SpecError("name already used in the model", field=f"custom.parameters.{p.name}", token=p.name)
    expr = parse_raw(spec, expression, "custom.expression", extra=[p.name for p in params])
    used = {s.name for s in expr.free_symbols}
    for p in params:
        if p.name not in used:
            raise SpecError("not used in the expression", field=f"custom.parameters.{p.name}", token=p.name)
    text = expression.strip()
    where = "derivatives" if is_state else "rates"
    old = (spec.derivatives if is_state else spec.rates)[name]
    new_text = f"{old} + ({text})" if mode == "add" else f"({old})*({text})"
    try:
        if is_state:
            new = with_changes(spec, derivatives={name: new_text}, parameters=params)
        else:
            new = with_changes(spec, rates={name: new_text}, parameters=params)
        new.validate()
    except SpecError as exc:
        raise SpecError(exc.message, field=f"custom.{exc.field}", token=exc.token) from None
    return new, name, where, mode


def custom_term(
    spec: ModelSpec,
    target: str,
    expression: str,
    new_parameters: Mapping[str, Any] | Sequence[Parameter] = (),
    *,
    mode: str | None = None,
) -> ModelSpec:
    """Add a user's term: ``x' → x' + (expression)`` (a state, ``mode="add"``, its default) or
    ``r → r·(expression)`` (a rate, ``mode="multiply"``, its default), with new parameters.

    ``target`` is a state or rate name (``"derivatives.m_X"``/``"rates.r_X"`` also accepted);
    ``new_parameters`` maps names to ``{lower, upper, nominal?, unit?, description?}`` (or is a
    list of :class:`Parameter`). The expression is parsed by the whitelist parser over the model's
    names plus the new parameters, each of which must occur in it. Errors name
    ``custom.expression``, ``custom.parameters.<name>``, ``custom.target`` or ``custom.mode``.
    """
    new, name, where, mode = _custom_apply(spec, target, expression, new_parameters, mode)
    new = replace(
        new,
        name=f"{spec.name}+custom_{target_suffix(name)}",
        description=(spec.description + f" + custom term on {where}.{name}").strip(),
        effects=(*spec.effects, f"custom({where}.{name}: {mode} {expression.strip()})"),
    )
    return new.validate()


def _neutral_at_nominal(base: ModelSpec, extended: ModelSpec) -> bool:
    """Do the new parameters at their nominals give back the base equations (1e-3 relative)?"""
    new = [p for p in extended.parameters if p.name not in base.parameter_names]
    if any(p.nominal is None for p in new) or set(extended.state_names) != set(base.state_names):
        return False
    sub = {sp.Symbol(p.name, real=True): p.nominal for p in new}
    _, d0 = substituted(base)
    _, d1 = substituted(extended)
    for seed in (21, 22):
        pt = generic_point(extended, seed)
        for s in base.state_names:
            a = float(d0[s].subs(pt))
            b = float(d1[s].subs(sub).subs(pt))
            if not abs(a - b) <= 1e-3 * max(abs(a), 1e-9):
                return False
    return True


def custom_effect(
    target: str,
    expression: str,
    new_parameters: Mapping[str, Any] | Sequence[Parameter] = (),
    *,
    mode: str | None = None,
    name: str = "custom",
    nested: bool | None = None,
) -> Effect:
    """A user's term as an :class:`Effect` (to rank it with the library's effects).

    ``nested=None`` decides from the equations: nested when the new parameters at their nominals
    give back the base model to 1e-3 relative at generic points.
    """
    short = target.rpartition(".")[2]

    def _apply(spec: ModelSpec, t: str, opts: dict[str, Any]) -> ModelSpec:
        if t != short:
            raise SpecError(f"this custom term targets {short!r}", field="target", token=t)
        return _custom_apply(spec, target, expression, new_parameters, mode)[0]

    def _label(t: str, opts: Mapping[str, Any]) -> str:
        return f"{name}({t}: {mode or 'default'} {expression.strip()})"

    return Effect(
        name=name,
        title="custom term",
        description=f"user term: {expression.strip()}",
        equation=expression.strip(),
        kind="any",
        nested=bool(nested),
        options={},
        _candidates=lambda spec: [short] if short in spec.rates or short in spec.derivatives else [],
        _apply=_apply,
        label=_label,
        nested_check=None if nested is not None else _neutral_at_nominal,
    )
