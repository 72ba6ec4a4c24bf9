"""Editing a spec's equations: parser-safe printing, names and the scope expressions are parsed in.

New expression strings are printed from sympy with a printer that emits only what
:func:`~igbt_core.models.expr.parse_expression` accepts; they are re-parsed by
:meth:`ModelSpec.validate` — never ``eval``/``sympify``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace

import sympy as sp

from igbt_core.errors import ExpressionError, SpecError
from igbt_core.models.expr import ModelTextPrinter, parse_expression
from igbt_core.models.spec import ModelSpec, Parameter, State

__all__ = [
    "all_names",
    "expression_string",
    "parse_raw",
    "target_suffix",
    "times_factor",
    "unique_name",
    "with_changes",
]


class _SafePrinter(ModelTextPrinter):
    """``str`` printing restricted to the parser's whitelist (abs/min/max/exp(1) spelled out)."""

    def _print_Exp1(self, expr: sp.Expr) -> str:
        return "exp(1)"

    def _print_Pi(self, expr: sp.Expr) -> str:  # never produced by the parser
        raise SpecError("pi cannot be written in a model expression", field="expression")


def expression_string(expr: sp.Expr) -> str:
    """A parser-compatible string for a sympy expression built from parsed model symbols."""
    return _SafePrinter().doprint(expr)


def all_names(spec: ModelSpec) -> set[str]:
    return (
        set(spec.state_names)
        | set(spec.parameter_names)
        | set(spec.inputs)
        | set(spec.constants)
        | set(spec.rates)
        | set(spec.outputs)
    )


def _raw_scope(spec: ModelSpec, extra: Iterable[str] = ()) -> dict[str, sp.Symbol]:
    """Every name of the spec (rates included) as a plain Symbol: expressions as written."""
    names = all_names(spec) - set(spec.outputs) | set(spec.rates) | set(extra)
    return {n: sp.Symbol(n, real=True) for n in names}


def parse_raw(spec: ModelSpec, text: str, where: str, extra: Iterable[str] = ()) -> sp.Expr:
    try:
        return parse_expression(text, _raw_scope(spec, extra), field=where)  # type: ignore[arg-type]
    except ExpressionError as exc:
        raise SpecError(exc.message, field=where, token=exc.token) from None


def unique_name(spec: ModelSpec, base: str, taken: set[str] | None = None) -> str:
    used = all_names(spec) | (taken or set())
    name, k = base, 2
    while name in used:
        name, k = f"{base}_{k}", k + 1
    return name


def target_suffix(target: str) -> str:
    """``r_X`` → ``X``, ``m_S`` → ``S``, ``mu`` → ``mu``."""
    head, _, tail = target.partition("_")
    return tail if tail and head in ("r", "m", "mu", "q", "c") else target


def with_changes(
    spec: ModelSpec,
    *,
    rates: Mapping[str, str] | None = None,
    derivatives: Mapping[str, str] | None = None,
    parameters: Sequence[Parameter] = (),
    drop: Sequence[str] = (),
    states: Sequence[State] = (),
    constants: Mapping[str, float] | None = None,
) -> ModelSpec:
    params = tuple(p for p in spec.parameters if p.name not in drop) + tuple(parameters)
    return replace(
        spec,
        rates={**spec.rates, **(rates or {})},
        derivatives={**spec.derivatives, **(derivatives or {})},
        parameters=params,
        states=spec.states + tuple(states),
        constants={**spec.constants, **(constants or {})},
    )


def times_factor(spec: ModelSpec, target: str, factor: str) -> dict[str, str]:
    return {target: f"({spec.rates[target]})*{factor}"}
