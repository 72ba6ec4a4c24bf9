"""What the equations say about a spec: growth rates, biomass, substrates, products, Monod factors.

Found from the equations' structure (any :class:`ModelSpec`, not just the case study): a growth
pair is a rate ``r`` and a state ``X`` with ``X' = r·X + …``; substrates are states the biomass
consumes (``∂f/∂X < 0`` at generic positive points), products states it forms (``∂f/∂X > 0``); a
Monod factor is ``c/(K + c)`` with a parameter ``K``. Errors are :class:`SpecError` naming the
field (``rates.r_P``, ``options.substrate``, …).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import sympy as sp

from igbt_core.discovery.spec_edit import expression_string, parse_raw
from igbt_core.errors import SpecError
from igbt_core.models.spec import ModelSpec

__all__ = [
    "biomass_states",
    "check_growth_rate",
    "check_rate",
    "choose_biomass",
    "choose_monod",
    "choose_product",
    "concentration",
    "generic_point",
    "growth_pairs",
    "growth_rates",
    "inert_states",
    "inhibition_factors",
    "kinetic_rates",
    "monod_factors",
    "pick",
    "product_states",
    "roles",
    "substituted",
    "substrate_states",
    "symbol_or_expression",
    "volume_states",
]


def substituted(spec: ModelSpec) -> tuple[dict[str, sp.Expr], dict[str, sp.Expr]]:
    """Rates and derivatives with earlier rates substituted (sympy), from the validated spec."""
    sym = spec.to_symbolic()
    return spec.rate_expressions(), dict(zip(spec.state_names, sym.rhs, strict=True))


def generic_point(spec: ModelSpec, seed: int) -> dict[sp.Symbol, float]:
    """Random positive values in [0.5, 2] for every symbol (deterministic)."""
    rng = np.random.default_rng(seed)
    names = sorted(set(spec.state_names) | set(spec.parameter_names) | set(spec.inputs) | set(spec.constants))
    return {sp.Symbol(n, real=True): float(rng.uniform(0.5, 2.0)) for n in names}


def _sign_at_points(expr: sp.Expr, spec: ModelSpec) -> int:
    """+1/−1 if ``expr`` has that sign at three generic positive points, else 0 (also where it is
    not a finite real number there, e.g. ``sqrt(S − 3)`` at a point with S < 3)."""
    signs = set()
    for seed in (11, 12, 13):
        try:
            v = complex(expr.subs(generic_point(spec, seed)).evalf())
        except (TypeError, ValueError):  # complex infinity, an unevaluated function
            return 0
        signs.add(_sign(v))
    return signs.pop() if len(signs) == 1 else 0


def _sign(v: complex) -> int:
    if abs(v.imag) > 1e-12 * max(1.0, abs(v.real)) or not math.isfinite(v.real) or abs(v.real) < 1e-12:
        return 0
    return int(math.copysign(1, v.real))


def kinetic_rates(spec: ModelSpec) -> list[str]:
    """Rates that contain a parameter (kinetics, not concentration definitions like m_S/V)."""
    params = {sp.Symbol(p, real=True) for p in spec.parameter_names}
    rates, _ = substituted(spec)
    return [r for r, e in rates.items() if e.free_symbols & params]


def growth_pairs(spec: ModelSpec) -> list[tuple[str, str]]:
    """(rate, state) pairs with ``state' = rate·state + …`` (autocatalytic growth)."""
    pairs = []
    kinetic = set(kinetic_rates(spec))
    for s in spec.state_names:
        d = parse_raw(spec, spec.derivatives[s], f"derivatives.{s}")
        xs = sp.Symbol(s, real=True)
        for r in spec.rates:
            if r not in kinetic:
                continue
            dr = sp.diff(d, sp.Symbol(r, real=True))
            if dr != 0 and dr.has(xs) and sp.simplify(dr.subs(xs, 0)) == 0:
                pairs.append((r, s))
    return pairs


def growth_rates(spec: ModelSpec) -> list[str]:
    return list(dict.fromkeys(r for r, _ in growth_pairs(spec)))


def biomass_states(spec: ModelSpec) -> list[str]:
    return list(dict.fromkeys(s for _, s in growth_pairs(spec)))


def substrate_states(spec: ModelSpec, biomass: str) -> list[str]:
    """States other than the biomass that the biomass consumes (∂f/∂X < 0)."""
    _, derivs = substituted(spec)
    xs = sp.Symbol(biomass, real=True)
    return [s for s, d in derivs.items() if s != biomass and d.has(xs) and _sign_at_points(sp.diff(d, xs), spec) < 0]


def product_states(spec: ModelSpec, biomass: str) -> list[str]:
    """States other than the biomass that the biomass produces (∂f/∂X > 0)."""
    _, derivs = substituted(spec)
    xs = sp.Symbol(biomass, real=True)
    out = []
    for s, d in derivs.items():
        if s == biomass or not d.has(xs):
            continue
        if _sign_at_points(sp.diff(d, xs), spec) > 0:
            out.append(s)
    return out


def volume_states(spec: ModelSpec) -> list[str]:
    """States that divide another state in a rate or an output (``V`` in ``c_S = m_S/V``)."""
    states = set(spec.state_names)
    state_symbols = {sp.Symbol(s, real=True) for s in states}
    texts = [(f"rates.{r}", t) for r, t in spec.rates.items()] + [(f"outputs.{o}", t) for o, t in spec.outputs.items()]
    out = []
    for where, text in texts:
        num, den = sp.fraction(sp.together(parse_raw(spec, text, where)))
        if isinstance(den, sp.Symbol) and den.name in states and num.free_symbols & state_symbols:
            out.append(den.name)
    return list(dict.fromkeys(out))


def inert_states(spec: ModelSpec, biomass: str) -> list[str]:
    """Compounds the model carries but no kinetics act on: states other than the biomass and the
    volumes whose derivative has neither the biomass nor a parameter in it (``0``, or a feed term)
    — a second sugar the model does not consume, an inhibitor it only carries along."""
    _, derivs = substituted(spec)
    params = {sp.Symbol(p, real=True) for p in spec.parameter_names}
    xs, volumes = sp.Symbol(biomass, real=True), set(volume_states(spec))
    return [
        s for s, d in derivs.items()
        if s != biomass and s not in volumes and not d.has(xs) and not d.free_symbols & params
    ]


def roles(spec: ModelSpec) -> dict[str, list[str]]:
    """The states' roles found from the equations: ``biomass`` (X' = r·X), ``substrates`` (consumed
    by a biomass) and ``products`` (formed by a biomass), plus the ``growth_rates``."""
    biomass = biomass_states(spec)
    subs = list(dict.fromkeys(s for x in biomass for s in substrate_states(spec, x)))
    prods = list(dict.fromkeys(s for x in biomass for s in product_states(spec, x)))
    return {"biomass": biomass, "substrates": subs, "products": prods, "growth_rates": growth_rates(spec)}


def pick(options: Mapping[str, Any], key: str, found: Sequence[str], what: str) -> str:
    given = options.get(key)
    if given is not None:
        return str(given)
    if len(found) == 1:
        return found[0]
    if not found:
        raise SpecError(f"the model has no {what}; name it with options.{key}", field=f"options.{key}")
    raise SpecError(f"several {what}s ({', '.join(found)}); choose one with options.{key}", field=f"options.{key}")


def choose_biomass(spec: ModelSpec, options: Mapping[str, Any]) -> str:
    x = pick(options, "biomass", biomass_states(spec), "biomass state (X' = r·X)")
    if x not in spec.state_names:
        raise SpecError(f"{x!r} is not a state", field="options.biomass", token=x)
    return x


def concentration(spec: ModelSpec, state: str, before_rate: str | None = None) -> str:
    """An expression string for the concentration of ``state`` usable inside rates.

    A rate ``state/V`` (defined before ``before_rate``) is used by name; else an output with
    numerator ``state``, inlined; else the state itself (a concentration-based model).
    """
    xs = sp.Symbol(state, real=True)
    rate_names = list(spec.rates)
    limit = rate_names.index(before_rate) if before_rate in rate_names else len(rate_names)
    for r in rate_names[:limit]:
        num, den = sp.fraction(sp.together(parse_raw(spec, spec.rates[r], f"rates.{r}")))
        if num == xs and (den == 1 or isinstance(den, sp.Symbol)):
            return r
    for o, text in spec.outputs.items():
        e = parse_raw(spec, text, f"outputs.{o}")
        num, den = sp.fraction(sp.together(e))
        if num == xs and isinstance(den, sp.Symbol) and den.name in spec.state_names:
            return f"({expression_string(e)})"
    return state


def symbol_or_expression(spec: ModelSpec, name: str, key: str, before_rate: str | None) -> str:
    """A rate/state name usable in a rate expression, or an output's expression inlined."""
    if name in spec.state_names:
        return concentration(spec, name, before_rate)
    if name in spec.rates:
        names = list(spec.rates)
        if before_rate in names and names.index(name) >= names.index(before_rate):
            raise SpecError(f"rate {name!r} is defined after {before_rate!r}", field=f"options.{key}", token=name)
        return name
    if name in spec.outputs:
        return f"({expression_string(parse_raw(spec, spec.outputs[name], f'outputs.{name}'))})"
    raise SpecError(f"{name!r} is not a state, rate or output", field=f"options.{key}", token=name)


def choose_product(spec: ModelSpec, target_rate: str, options: Mapping[str, Any]) -> str:
    if options.get("product") is not None:
        return symbol_or_expression(spec, str(options["product"]), "product", target_rate)
    x = choose_biomass(spec, options)
    p = pick({}, "product", product_states(spec, x), "product state")
    return concentration(spec, p, target_rate)


def monod_factors(expr: sp.Expr, spec: ModelSpec) -> list[tuple[sp.Symbol, sp.Symbol, sp.Expr]]:
    """Factors ``1/(c + K)`` of a product with ``c`` also in the numerator: (c, K, the factor)."""
    params = {sp.Symbol(p, real=True) for p in spec.parameter_names}
    factors = sp.Mul.make_args(expr)
    numer = {f for f in factors if isinstance(f, sp.Symbol)}
    found = []
    for f in factors:
        if not (isinstance(f, sp.Pow) and f.exp == -1 and isinstance(f.base, sp.Add)):
            continue
        terms = sp.Add.make_args(f.base)
        if len(terms) != 2 or not all(isinstance(t, sp.Symbol) for t in terms):
            continue
        ks = [t for t in terms if t in params]
        cs = [t for t in terms if t not in params and t in numer]
        if len(ks) == 1 and len(cs) == 1:
            found.append((cs[0], ks[0], f))
    return found


def inhibition_factors(expr: sp.Expr, spec: ModelSpec) -> set[sp.Symbol]:
    """Inhibitors ``I`` of factors ``K/(K + I)`` (non-competitive inhibition already present)."""
    params = {sp.Symbol(p, real=True) for p in spec.parameter_names}
    factors = sp.Mul.make_args(expr)
    numer = {f for f in factors if isinstance(f, sp.Symbol)}
    found: set[sp.Symbol] = set()
    for f in factors:
        if isinstance(f, sp.Pow) and f.exp == -1 and isinstance(f.base, sp.Add):
            terms = sp.Add.make_args(f.base)
            ks = [t for t in terms if t in params and t in numer]
            if len(terms) == 2 and len(ks) == 1:
                found.update(t for t in terms if t not in ks)
    return found


def check_rate(spec: ModelSpec, target: str) -> sp.Expr:
    if target not in spec.rates:
        raise SpecError("not a rate of the model", field=f"rates.{target}", token=target)
    if target not in kinetic_rates(spec):
        raise SpecError("contains no parameter: not a kinetic rate", field=f"rates.{target}", token=target)
    return parse_raw(spec, spec.rates[target], f"rates.{target}")


def check_growth_rate(spec: ModelSpec, target: str) -> sp.Expr:
    expr = check_rate(spec, target)
    if target not in growth_rates(spec):
        raise SpecError("not a growth rate (no state X with X' = rate·X)", field=f"rates.{target}", token=target)
    return expr


def choose_monod(
    spec: ModelSpec, target: str, opts: Mapping[str, Any]
) -> tuple[sp.Expr, sp.Symbol, sp.Symbol, sp.Expr]:
    expr = check_rate(spec, target)
    found = monod_factors(expr, spec)
    if opts.get("substrate") is not None:
        found = [f for f in found if f[0].name == opts["substrate"]]
        if not found:
            raise SpecError(
                f"no Monod factor {opts['substrate']}/(K + {opts['substrate']}) in rates.{target}",
                field="options.substrate",
                token=str(opts["substrate"]),
            )
    if not found:
        raise SpecError(
            "no Monod factor c/(K + c) with a parameter K (substrate inhibition or another form already present?)",
            field=f"rates.{target}",
            token=target,
        )
    if len(found) > 1:
        names = ", ".join(f[0].name for f in found)
        raise SpecError(
            f"several Monod factors ({names}); choose one with options.substrate", field="options.substrate"
        )
    c, K, f = found[0]
    return expr, c, K, f
