"""Effect library: named bioprocess effects as pure transformations ``ModelSpec → ModelSpec``.

Each :class:`Effect` has a ``name``, a plain-words ``description``, the ``equation`` it applies,
``targets(spec)`` (the rates or state derivatives of *any* spec it applies to, found from the
equations' structure) and ``apply(spec, target, options)``. Applying an effect adds parameters with
log10-wide prior bounds and a neutral ``nominal`` (the effect switched off or nearly so, e.g. an
inhibition constant at its upper bound), records provenance in ``spec.effects`` and returns a
validated spec; a target that does not fit raises :class:`~igbt_core.models.spec.SpecError`
naming the field (``rates.r_P``, ``derivatives.V``, ``options.substrate``, …).

==========================  ===========  ==================================================
effect                      target       transformation
==========================  ===========  ==================================================
haldane                     rate         c/(K + c)  →  c/(K + c + c²/K_I)
contois                     rate         c/(K + c)  →  c/(K_C·X + c)   (replacement)
product_inhibition          rate         r  →  r · K_P/(K_P + P)
product_inhibition_exp      rate         r  →  r · exp(−P/K_PE)
crowding                    growth rate  r  →  r · K_XI/(K_XI + X)
lag                         growth rate  r  →  r · a,  a' = (1 − a)/τ_lag, a(0) = a_0
maintenance                 substrate    S' →  S' − m_s·X·c_S/(c_S + ε)   (Pirt, guarded)
death                       biomass      X' →  X' − k_d·X
growth_associated_product   product      P' →  P' + α·r_X·X   (Luedeking–Piret α-term)
==========================  ===========  ==================================================

``c`` is a substrate concentration, ``X`` the biomass (a state ``X`` with ``X' = r·X + …``; in
rates its concentration), ``P`` a product concentration. New expression strings are printed from
sympy with a printer that emits only what :func:`~igbt_core.models.expr.parse_expression`
accepts and are re-parsed by :meth:`ModelSpec.validate` — never ``eval``/``sympify``.

Added states (``lag``) get their default initial value from the constant ``<state>_0`` of the
spec (``a_X_0 = 0``: a fully unadapted inoculum); :func:`extend_experiments` fills it into
experiments that do not give it, and an experiment may override it with ``constants``.
:func:`custom_term` adds a user's own term, parsed by the same whitelist.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import sympy as sp
from sympy.printing.str import StrPrinter

from igbt_core.models.expr import ExpressionError, parse_expression
from igbt_core.models.spec import ModelSpec, Parameter, SpecError, State

__all__ = [
    "EFFECTS",
    "roles",
    "Effect",
    "apply_effect",
    "apply_request",
    "custom_effect",
    "custom_term",
    "expression_string",
]


# --------------------------------------------------------------------------------------------
# Printing and structural analysis helpers
# --------------------------------------------------------------------------------------------


class _SafePrinter(StrPrinter):
    """``str`` printing restricted to the parser's whitelist (abs/min/max/exp(1) spelled out)."""

    def _print_Abs(self, expr: sp.Expr) -> str:
        return f"abs({self._print(expr.args[0])})"

    def _print_Min(self, expr: sp.Expr) -> str:
        return "min(" + ", ".join(self._print(a) for a in expr.args) + ")"

    def _print_Max(self, expr: sp.Expr) -> str:
        return "max(" + ", ".join(self._print(a) for a in expr.args) + ")"

    def _print_Exp1(self, expr: sp.Expr) -> str:
        return "exp(1)"

    def _print_Pi(self, expr: sp.Expr) -> str:  # never produced by the parser
        raise SpecError("pi cannot be written in a model expression", field="expression")


def expression_string(expr: sp.Expr) -> str:
    """A parser-compatible string for a sympy expression built from parsed model symbols."""
    return _SafePrinter().doprint(expr)


def _all_names(spec: ModelSpec) -> set[str]:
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
    names = _all_names(spec) - set(spec.outputs) | set(spec.rates) | set(extra)
    return {n: sp.Symbol(n, real=True) for n in names}


def _raw(spec: ModelSpec, text: str, where: str, extra: Iterable[str] = ()) -> sp.Expr:
    try:
        return parse_expression(text, _raw_scope(spec, extra), field=where)  # type: ignore[arg-type]
    except ExpressionError as exc:
        raise SpecError(str(exc).split(": ", 1)[-1], field=where, token=exc.token) from None


def _unique(spec: ModelSpec, base: str, taken: set[str] | None = None) -> str:
    used = _all_names(spec) | (taken or set())
    name, k = base, 2
    while name in used:
        name, k = f"{base}_{k}", k + 1
    return name


def _suffix(target: str) -> str:
    """``r_X`` → ``X``, ``m_S`` → ``S``, ``mu`` → ``mu``."""
    head, _, tail = target.partition("_")
    return tail if tail and head in ("r", "m", "mu", "q", "c") else target


def _substituted(spec: ModelSpec) -> tuple[dict[str, sp.Expr], dict[str, sp.Expr]]:
    """Rates and derivatives with earlier rates substituted (sympy), from the validated spec."""
    sym = spec.to_symbolic()
    return spec.rate_expressions(), dict(zip(spec.state_names, sym.rhs, strict=True))


def _generic_point(spec: ModelSpec, seed: int) -> dict[sp.Symbol, float]:
    """Random positive values in [0.5, 2] for every symbol (deterministic)."""
    rng = np.random.default_rng(seed)
    names = sorted(set(spec.state_names) | set(spec.parameter_names) | set(spec.inputs) | set(spec.constants))
    return {sp.Symbol(n, real=True): float(rng.uniform(0.5, 2.0)) for n in names}


def _sign_at_points(expr: sp.Expr, spec: ModelSpec) -> int:
    """+1/−1 if ``expr`` has that sign at three generic positive points, else 0."""
    signs = set()
    for seed in (11, 12, 13):
        v = float(expr.subs(_generic_point(spec, seed)))
        signs.add(0 if abs(v) < 1e-12 or not math.isfinite(v) else int(math.copysign(1, v)))
    return signs.pop() if len(signs) == 1 else 0


def _kinetic_rates(spec: ModelSpec) -> list[str]:
    """Rates that contain a parameter (kinetics, not concentration definitions like m_S/V)."""
    params = {sp.Symbol(p, real=True) for p in spec.parameter_names}
    rates, _ = _substituted(spec)
    return [r for r, e in rates.items() if e.free_symbols & params]


def _growth_pairs(spec: ModelSpec) -> list[tuple[str, str]]:
    """(rate, state) pairs with ``state' = rate·state + …`` (autocatalytic growth)."""
    pairs = []
    kinetic = set(_kinetic_rates(spec))
    for s in spec.state_names:
        d = _raw(spec, spec.derivatives[s], f"derivatives.{s}")
        xs = sp.Symbol(s, real=True)
        for r in spec.rates:
            if r not in kinetic:
                continue
            dr = sp.diff(d, sp.Symbol(r, real=True))
            if dr != 0 and dr.has(xs) and sp.simplify(dr.subs(xs, 0)) == 0:
                pairs.append((r, s))
    return pairs


def _growth_rates(spec: ModelSpec) -> list[str]:
    return list(dict.fromkeys(r for r, _ in _growth_pairs(spec)))


def _biomass_states(spec: ModelSpec) -> list[str]:
    return list(dict.fromkeys(s for _, s in _growth_pairs(spec)))


def _substrate_states(spec: ModelSpec, biomass: str) -> list[str]:
    """States other than the biomass that the biomass consumes (∂f/∂X < 0)."""
    _, derivs = _substituted(spec)
    xs = sp.Symbol(biomass, real=True)
    return [s for s, d in derivs.items() if s != biomass and d.has(xs) and _sign_at_points(sp.diff(d, xs), spec) < 0]


def roles(spec: ModelSpec) -> dict[str, list[str]]:
    """The states' roles found from the equations: ``biomass`` (X' = r·X), ``substrates`` (consumed
    by a biomass) and ``products`` (formed by a biomass), plus the ``growth_rates``."""
    biomass = _biomass_states(spec)
    subs = list(dict.fromkeys(s for x in biomass for s in _substrate_states(spec, x)))
    prods = list(dict.fromkeys(s for x in biomass for s in _product_states(spec, x)))
    return {"biomass": biomass, "substrates": subs, "products": prods, "growth_rates": _growth_rates(spec)}


def _pick(options: Mapping[str, Any], key: str, found: Sequence[str], what: str) -> str:
    given = options.get(key)
    if given is not None:
        return str(given)
    if len(found) == 1:
        return found[0]
    if not found:
        raise SpecError(f"the model has no {what}; name it with options.{key}", field=f"options.{key}")
    raise SpecError(f"several {what}s ({', '.join(found)}); choose one with options.{key}", field=f"options.{key}")


def _biomass(spec: ModelSpec, options: Mapping[str, Any]) -> str:
    x = _pick(options, "biomass", _biomass_states(spec), "biomass state (X' = r·X)")
    if x not in spec.state_names:
        raise SpecError(f"{x!r} is not a state", field="options.biomass", token=x)
    return x


def _concentration(spec: ModelSpec, state: str, before_rate: str | None = None) -> str:
    """An expression string for the concentration of ``state`` usable inside rates.

    A rate ``state/V`` (defined before ``before_rate``) is used by name; else an output with
    numerator ``state``, inlined; else the state itself (a concentration-based model).
    """
    xs = sp.Symbol(state, real=True)
    rate_names = list(spec.rates)
    limit = rate_names.index(before_rate) if before_rate in rate_names else len(rate_names)
    for r in rate_names[:limit]:
        num, den = sp.fraction(sp.together(_raw(spec, spec.rates[r], f"rates.{r}")))
        if num == xs and (den == 1 or isinstance(den, sp.Symbol)):
            return r
    for o, text in spec.outputs.items():
        e = _raw(spec, text, f"outputs.{o}")
        num, den = sp.fraction(sp.together(e))
        if num == xs and isinstance(den, sp.Symbol) and den.name in spec.state_names:
            return f"({expression_string(e)})"
    return state


def _product_states(spec: ModelSpec, biomass: str) -> list[str]:
    """States other than the biomass that the biomass produces (∂f/∂X > 0)."""
    _, derivs = _substituted(spec)
    xs = sp.Symbol(biomass, real=True)
    out = []
    for s, d in derivs.items():
        if s == biomass or not d.has(xs):
            continue
        if _sign_at_points(sp.diff(d, xs), spec) > 0:
            out.append(s)
    return out


def _symbol_or_expression(spec: ModelSpec, name: str, key: str, before_rate: str | None) -> str:
    """A rate/state name usable in a rate expression, or an output's expression inlined."""
    if name in spec.state_names:
        return _concentration(spec, name, before_rate)
    if name in spec.rates:
        names = list(spec.rates)
        if before_rate in names and names.index(name) >= names.index(before_rate):
            raise SpecError(f"rate {name!r} is defined after {before_rate!r}", field=f"options.{key}", token=name)
        return name
    if name in spec.outputs:
        return f"({expression_string(_raw(spec, spec.outputs[name], f'outputs.{name}'))})"
    raise SpecError(f"{name!r} is not a state, rate or output", field=f"options.{key}", token=name)


def _product(spec: ModelSpec, target_rate: str, options: Mapping[str, Any]) -> str:
    if options.get("product") is not None:
        return _symbol_or_expression(spec, str(options["product"]), "product", target_rate)
    x = _biomass(spec, options)
    p = _pick({}, "product", _product_states(spec, x), "product state")
    return _concentration(spec, p, target_rate)


def _monod_factors(expr: sp.Expr, spec: ModelSpec) -> list[tuple[sp.Symbol, sp.Symbol, sp.Expr]]:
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


def _inhibition_factors(expr: sp.Expr, spec: ModelSpec) -> set[sp.Symbol]:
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


# --------------------------------------------------------------------------------------------
# The Effect object
# --------------------------------------------------------------------------------------------

ApplyFn = Callable[[ModelSpec, str, dict[str, Any]], ModelSpec]
StartFn = Callable[[ModelSpec, ModelSpec, str, Mapping[str, float], Mapping[str, float]], dict[str, float]]
LabelFn = Callable[[str, Mapping[str, Any]], str]
NestedFn = Callable[[ModelSpec, ModelSpec], bool]

_COMMON = {"name": None, "lower": None, "upper": None, "nominal": None}


@dataclass(frozen=True)
class Effect:
    """A named, parameterised model transformation.

    ``kind`` is ``"rate"`` (the target names a rate), ``"derivative"`` (a state) or ``"any"``
    (custom terms). ``nested``: the new parameters at ``nominal`` give back the base model
    (likelihood-ratio tests apply); replacement effects (Contois) are not nested. ``options`` are
    the accepted option names with their defaults; ``start`` gives warm-start values of the new
    parameters from the base estimate and typical values of the model's quantities (default:
    their nominals).
    """

    name: str
    title: str
    description: str
    equation: str
    kind: str
    nested: bool
    options: Mapping[str, Any]
    _candidates: Callable[[ModelSpec], list[str]] = field(repr=False)
    _apply: ApplyFn = field(repr=False)
    start: StartFn | None = field(default=None, repr=False)
    label: LabelFn | None = field(default=None, repr=False)
    nested_check: NestedFn | None = field(default=None, repr=False)

    def targets(self, spec: ModelSpec) -> list[str]:
        """The rates/states of ``spec`` this effect applies to with default options."""
        out = []
        for t in self._candidates(spec):
            try:
                self._apply(spec, t, self._options(None))
            except SpecError:
                continue
            out.append(t)
        return out

    def apply(self, spec: ModelSpec, target: str, options: Mapping[str, Any] | None = None) -> ModelSpec:
        """The extended spec (validated); ``SpecError`` names the field when ``target`` does not fit."""
        spec.validate()
        opts = self._options(options)
        pool = {"rate": spec.rates, "derivative": spec.derivatives}.get(self.kind, {**spec.rates, **spec.derivatives})
        if not isinstance(target, str) or target not in pool:
            what = {"rate": "a rate", "derivative": "a state derivative"}.get(self.kind, "a rate or a state")
            raise SpecError(
                f"{self.name} applies to {what}; {target!r} is not one "
                f"(applicable: {', '.join(self.targets(spec)) or 'none'})",
                field="target",
                token=str(target),
            )
        new = self._apply(spec, target, opts)
        where = "rates" if target in spec.rates and self.kind != "derivative" else "derivatives"
        if self.label is not None:
            label = self.label(target, opts)
        else:
            label = f"{self.name}({target})" if not options else f"{self.name}({target}; {_fmt_options(options)})"
        new = replace(
            new,
            name=f"{spec.name}+{self.name}_{_suffix(target)}",
            description=(spec.description + f" + {self.title} on {where}.{target}").strip(),
            effects=(*spec.effects, label),
        )
        try:
            return new.validate()
        except SpecError as exc:
            raise SpecError(f"{self.name} on {target}: {exc}", field=exc.field, token=exc.token) from None

    def is_nested(self, base: ModelSpec, extended: ModelSpec) -> bool:
        """Whether ``extended`` contains ``base`` at the new parameters' nominal values."""
        return self.nested_check(base, extended) if self.nested_check is not None else self.nested

    def start_values(
        self,
        base: ModelSpec,
        extended: ModelSpec,
        target: str,
        estimate: Mapping[str, float],
        typical: Mapping[str, float],
    ) -> dict[str, float]:
        """Warm-start values (linear, within bounds) of the parameters ``extended`` adds to ``base``."""
        new = {p.name: p for p in extended.parameters if p.name not in base.parameter_names}
        values = {
            n: float(p.nominal if p.nominal is not None else math.sqrt(p.lower * p.upper)) for n, p in new.items()
        }
        if self.start is not None:
            values.update({k: v for k, v in self.start(base, extended, target, estimate, typical).items() if k in new})
        return {n: float(np.clip(v, new[n].lower, new[n].upper)) for n, v in values.items()}

    def to_json(self, spec: ModelSpec | None = None) -> dict[str, Any]:
        out: dict[str, Any] = {
            "name": self.name,
            "title": self.title,
            "description": self.description,
            "equation": self.equation,
            "kind": self.kind,
            "nested": self.nested,
            "options": dict(self.options),
        }
        if spec is not None:
            out["targets"] = self.targets(spec)
        return out

    def _options(self, options: Mapping[str, Any] | None) -> dict[str, Any]:
        if options is None:
            options = {}
        if not isinstance(options, Mapping):
            raise SpecError("must be an object", field="options")
        unknown = set(options) - set(self.options)
        if unknown:
            key = sorted(unknown)[0]
            known = ", ".join(self.options) or "none"
            raise SpecError(f"unknown option of {self.name} (known: {known})", field=f"options.{key}")
        out = dict(self.options)
        out.update({k: v for k, v in options.items() if v is not None})
        for key in ("lower", "upper", "nominal", "epsilon", "initial"):
            v = out.get(key)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise SpecError("must be a finite number", field=f"options.{key}")
            if key != "initial" and v <= 0:
                raise SpecError("must be positive", field=f"options.{key}")
        for key in ("name", "substrate", "biomass", "product", "growth_rate", "state"):
            v = out.get(key)
            if v is not None and not isinstance(v, str):
                raise SpecError("must be a name (string)", field=f"options.{key}")
        return out


def _fmt_options(options: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in sorted(options.items()))


#: new parameter of each effect: (name pattern, lower, upper, neutral bound, unit, description);
#: ``{s}`` is the target's suffix (r_X → X), ``{t}`` the target
_NEW: dict[str, tuple[str, float, float, str, str, str]] = {
    "haldane": ("K_IS{s}", 0.1, 1e5, "upper", "g/L", "substrate inhibition constant of {t} (Haldane)"),
    "contois": ("K_C{s}", 1e-4, 1e2, "none", "g_S/g_X", "Contois saturation constant of {t} (per biomass)"),
    "product_inhibition": ("K_PI{s}", 1e-2, 1e5, "upper", "g/L", "non-competitive product inhibition of {t}"),
    "product_inhibition_exp": ("K_PE{s}", 1e-2, 1e5, "upper", "g/L", "exponential product inhibition of {t}"),
    "crowding": ("K_XI{s}", 1e-1, 1e5, "upper", "g/L", "biomass (crowding) inhibition constant of {t}"),
    "lag": ("tau_lag{s}", 1e-3, 1e2, "lower", "h", "adaptation (lag) time constant of {t}"),
    "maintenance": ("m_s{s}", 1e-6, 1.0, "lower", "g_S/(g_X h)", "maintenance coefficient on {t} (Pirt)"),
    "death": ("k_d{s}", 1e-6, 1.0, "lower", "1/h", "specific death (lysis) rate of {t}"),
    "growth_associated_product": ("alpha_{s}", 1e-6, 10.0, "lower", "g_P/g_X", "growth-associated yield of {t}"),
}
_PLAIN_SUFFIX = {"maintenance": "S", "death": "X"}  # m_s and k_d without a suffix for the usual targets


def _parameter(spec: ModelSpec, opts: Mapping[str, Any], effect: str, target: str) -> Parameter:
    """The effect's new parameter (table :data:`_NEW`) with the option overrides applied."""
    pattern, lower, upper, neutral, unit, description = _NEW[effect]
    sfx = _suffix(target)
    base_name = pattern.format(s="" if _PLAIN_SUFFIX.get(effect) == sfx else sfx)
    name = opts.get("name") or _unique(spec, base_name)
    if name in _all_names(spec):
        raise SpecError("name already used in the model", field="options.name", token=name)
    lo = float(opts["lower"]) if opts.get("lower") is not None else lower
    hi = float(opts["upper"]) if opts.get("upper") is not None else upper
    if hi <= lo:
        raise SpecError("upper must exceed lower", field="options.upper")
    nominal = {"lower": lo, "upper": hi}.get(neutral)
    if opts.get("nominal") is not None:
        nominal = float(opts["nominal"])
        if not lo <= nominal <= hi:
            raise SpecError("nominal must lie within [lower, upper]", field="options.nominal")
    return Parameter(name, lo, hi, unit, "log10", nominal, description.format(t=target))


def _with(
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


def _check_rate(spec: ModelSpec, target: str) -> sp.Expr:
    if target not in spec.rates:
        raise SpecError("not a rate of the model", field=f"rates.{target}", token=target)
    if target not in _kinetic_rates(spec):
        raise SpecError("contains no parameter: not a kinetic rate", field=f"rates.{target}", token=target)
    return _raw(spec, spec.rates[target], f"rates.{target}")


def _check_growth_rate(spec: ModelSpec, target: str) -> sp.Expr:
    expr = _check_rate(spec, target)
    if target not in _growth_rates(spec):
        raise SpecError("not a growth rate (no state X with X' = rate·X)", field=f"rates.{target}", token=target)
    return expr


def _factor(spec: ModelSpec, target: str, factor: str) -> dict[str, str]:
    return {target: f"({spec.rates[target]})*{factor}"}


# --------------------------------------------------------------------------------------------
# The effects
# --------------------------------------------------------------------------------------------


def _choose_monod(
    spec: ModelSpec, target: str, opts: Mapping[str, Any]
) -> tuple[sp.Expr, sp.Symbol, sp.Symbol, sp.Expr]:
    expr = _check_rate(spec, target)
    found = _monod_factors(expr, spec)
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


def _haldane(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """c/(K + c) → c/(K + c + c²/K_I); neutral K_I at its upper bound."""
    expr, c, K, f = _choose_monod(spec, target, opts)
    p = _parameter(spec, opts, "haldane", target)
    KI = sp.Symbol(p.name, real=True)
    new = expr.subs(f, 1 / (c + K + c**2 / KI))
    return _with(spec, rates={target: expression_string(new)}, parameters=[p])


def _contois(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """c/(K + c) → c/(K_C·X + c): the saturation constant scales with the biomass (replacement)."""
    expr, c, K, f = _choose_monod(spec, target, opts)
    x = _biomass(spec, opts)
    X = _raw(spec, _concentration(spec, x, target), "options.biomass")
    p = _parameter(spec, opts, "contois", target)
    KC = sp.Symbol(p.name, real=True)
    new = expr.subs(f, 1 / (c + KC * X))
    rates = {**spec.rates, target: expression_string(new)}
    still_used = (
        any(K in _raw(spec, t, "rates").free_symbols for r, t in rates.items() if r != target)
        or any(K in _raw(spec, t, "derivatives").free_symbols for t in spec.derivatives.values())
        or any(K in _raw(spec, t, "outputs").free_symbols for t in spec.outputs.values())
    )
    drop = () if still_used else (K.name,)
    return _with(spec, rates={target: expression_string(new)}, parameters=[p], drop=drop)


def _contois_start(
    base: ModelSpec, ext: ModelSpec, target: str, est: Mapping[str, float], typical: Mapping[str, float]
) -> dict[str, float]:
    """K_C ≈ K/X̄: the same saturation at the typical biomass concentration X̄ (``typical``: mean
    predicted values of the states)."""
    _, _, K, _ = _choose_monod(base, target, {})
    new = [p.name for p in ext.parameters if p.name not in base.parameter_names]
    X = _raw(base, _concentration(base, _biomass(base, {}), target), "biomass")
    try:
        xbar = float(X.subs({sp.Symbol(k, real=True): v for k, v in typical.items()}))
    except (TypeError, ValueError):
        return {}
    k = est.get(K.name)
    return {new[0]: k / xbar} if k and math.isfinite(xbar) and xbar > 0 else {}


def _product_inhibition(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """r → r·K_P/(K_P + P) (non-competitive); neutral K_P at its upper bound."""
    expr = _check_rate(spec, target)
    P = _product(spec, target, opts)
    Psym = _raw(spec, P, "options.product")
    if isinstance(Psym, sp.Symbol) and Psym in _inhibition_factors(expr, spec):
        raise SpecError(f"already inhibited non-competitively by {P}", field=f"rates.{target}", token=target)
    p = _parameter(spec, opts, "product_inhibition", target)
    return _with(spec, rates=_factor(spec, target, f"{p.name}/({p.name} + {P})"), parameters=[p])


def _product_inhibition_exp(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """r → r·exp(−P/K_PE); neutral K_PE at its upper bound."""
    _check_rate(spec, target)
    P = _product(spec, target, opts)
    p = _parameter(spec, opts, "product_inhibition_exp", target)
    return _with(spec, rates=_factor(spec, target, f"exp(-{P}/{p.name})"), parameters=[p])


def _crowding(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """r → r·K_XI/(K_XI + X): growth slows at high biomass; neutral K_XI at its upper bound."""
    _check_growth_rate(spec, target)
    x = _biomass(spec, opts)
    X = _concentration(spec, x, target)
    p = _parameter(spec, opts, "crowding", target)
    return _with(spec, rates=_factor(spec, target, f"{p.name}/({p.name} + {X})"), parameters=[p])


def _lag(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """r → r·a with a physiological state a' = (1 − a)/τ_lag, a(0) = a_0 (constant ``a_*_0``)."""
    _check_growth_rate(spec, target)
    a = opts.get("state") or _unique(spec, f"a_{_suffix(target)}")
    if a in _all_names(spec):
        raise SpecError("name already used in the model", field="options.state", token=a)
    a0_name = _unique(spec, f"{a}_0", {a})
    a0 = float(opts.get("initial", 0.0))
    if not 0.0 <= a0 <= 1.0:
        raise SpecError("must lie in [0, 1]", field="options.initial")
    p = _parameter(spec, opts, "lag", target)
    return _with(
        spec,
        rates=_factor(spec, target, a),
        derivatives={a: f"(1 - {a})/{p.name}"},
        parameters=[p],
        states=[State(a, "-", True, f"physiological adaptation state of {target}; a(0) = constant {a0_name}")],
        constants={a0_name: a0},
    )


def _substrate_state(spec: ModelSpec, target: str, biomass: str) -> None:
    if target == biomass:
        raise SpecError("is the biomass; maintenance applies to a substrate", field=f"derivatives.{target}")
    if target not in _substrate_states(spec, biomass):
        raise SpecError(f"is not consumed by the biomass {biomass}", field=f"derivatives.{target}", token=target)


def _maintenance(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """S' → S' − m_s·X·c/(c + ε) (Pirt maintenance with a substrate-availability guard)."""
    x = _biomass(spec, opts)
    _substrate_state(spec, target, x)
    c = (
        _symbol_or_expression(spec, opts["substrate"], "substrate", None)
        if opts.get("substrate")
        else _concentration(spec, target)
    )
    p = _parameter(spec, opts, "maintenance", target)
    eps = _unique(spec, f"eps_m{_suffix(target)}")
    term = f" - {p.name}*{x}*{c}/({c} + {eps})"
    return _with(
        spec,
        derivatives={target: f"{spec.derivatives[target]}{term}"},
        parameters=[p],
        constants={eps: float(opts["epsilon"])},
    )


def _death(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """X' → X' − k_d·X (first-order death/lysis); neutral k_d at its lower bound."""
    if target not in _biomass_states(spec):
        raise SpecError("not a biomass state (X' = r·X)", field=f"derivatives.{target}", token=target)
    p = _parameter(spec, opts, "death", target)
    return _with(spec, derivatives={target: f"{spec.derivatives[target]} - {p.name}*{target}"}, parameters=[p])


def _growth_associated(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """P' → P' + α·r_X·X (the growth-associated Luedeking–Piret term); neutral α at its lower bound."""
    x = _biomass(spec, opts)
    if target not in _product_states(spec, x):
        raise SpecError(f"not a product of the biomass {x}", field=f"derivatives.{target}", token=target)
    growth = [r for r, s in _growth_pairs(spec) if s == x]
    r = _pick(opts, "growth_rate", growth, f"growth rate of {x}")
    if r not in spec.rates:
        raise SpecError("not a rate", field="options.growth_rate", token=r)
    p = _parameter(spec, opts, "growth_associated_product", target)
    return _with(spec, derivatives={target: f"{spec.derivatives[target]} + {p.name}*{r}*{x}"}, parameters=[p])


def _rates(spec: ModelSpec) -> list[str]:
    return list(spec.rates)


def _states(spec: ModelSpec) -> list[str]:
    return list(spec.state_names)


# fmt: off
_REGISTRY: tuple[tuple[str, str, str, str, str, bool, ApplyFn, dict[str, Any], StartFn | None], ...] = (
    ("haldane", "Haldane substrate inhibition", "High substrate concentrations inhibit the rate (Haldane/Andrews).",
     "c/(K + c) -> c/(K + c + c**2/K_I)", "rate", True, _haldane, {"substrate": None}, None),
    ("contois", "Contois kinetics", "Saturation depends on substrate per biomass (dense cultures); replaces Monod.",
     "c/(K + c) -> c/(K_C*X + c)", "rate", False, _contois, {"substrate": None, "biomass": None}, _contois_start),
    ("product_inhibition", "non-competitive product inhibition", "The product slows the rate hyperbolically.",
     "r -> r*K_P/(K_P + P)", "rate", True, _product_inhibition, {"product": None, "biomass": None}, None),
    ("product_inhibition_exp", "exponential product inhibition", "The product slows the rate exponentially.",
     "r -> r*exp(-P/K_PE)", "rate", True, _product_inhibition_exp, {"product": None, "biomass": None}, None),
    ("crowding", "biomass (crowding) inhibition", "Growth slows at high cell density (space, oxygen, quorum).",
     "r -> r*K_XI/(K_XI + X)", "rate", True, _crowding, {"biomass": None}, None),
    ("lag", "lag phase (physiological adaptation)", "Cells adapt after inoculation: growth ramps up with a state a.",
     "r -> r*a, a' = (1 - a)/tau_lag, a(0) = a_0", "rate", True, _lag, {"state": None, "initial": 0.0}, None),
    ("maintenance", "maintenance (Pirt)", "Biomass uses substrate for maintenance; stops when substrate runs out.",
     "S' -> S' - m_s*X*c_S/(c_S + eps)", "derivative", True, _maintenance,
     {"biomass": None, "substrate": None, "epsilon": 0.05}, None),
    ("death", "death / lysis", "Biomass dies or lyses at a first-order rate.", "X' -> X' - k_d*X", "derivative",
     True, _death, {}, None),
    ("growth_associated_product", "growth-associated product formation (Luedeking-Piret)",
     "Product is also formed in proportion to growth.", "P' -> P' + alpha*r_X*X", "derivative", True,
     _growth_associated, {"biomass": None, "growth_rate": None}, None),
)

EFFECTS: dict[str, Effect] = {
    name: Effect(name, title, description, equation, kind, nested, {**_COMMON, **options},
                 (lambda spec: list(spec.rates)) if kind == "rate" else (lambda spec: list(spec.state_names)),
                 apply, start)
    for name, title, description, equation, kind, nested, apply, options, start in _REGISTRY
}
# fmt: on


def apply_effect(spec: ModelSpec, effect: str, target: str, options: Mapping[str, Any] | None = None) -> ModelSpec:
    """``EFFECTS[effect].apply(spec, target, options)`` with an error naming ``effect`` if unknown."""
    if effect not in EFFECTS:
        raise SpecError(f"unknown effect {effect!r}; known: {', '.join(EFFECTS)}", field="effect", token=str(effect))
    return EFFECTS[effect].apply(spec, target, options)


# --------------------------------------------------------------------------------------------
# Custom terms
# --------------------------------------------------------------------------------------------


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
    existing = _all_names(spec)
    for p in params:
        if p.name in existing:
            raise SpecError("name already used in the model", field=f"custom.parameters.{p.name}", token=p.name)
    expr = _raw(spec, expression, "custom.expression", extra=[p.name for p in params])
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
            new = _with(spec, derivatives={name: new_text}, parameters=params)
        else:
            new = _with(spec, rates={name: new_text}, parameters=params)
        new.validate()
    except SpecError as exc:
        raise SpecError(str(exc).split(": ", 1)[-1], field=f"custom.{exc.field}", token=exc.token) from None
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
        name=f"{spec.name}+custom_{_suffix(name)}",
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
    _, d0 = _substituted(base)
    _, d1 = _substituted(extended)
    for seed in (21, 22):
        pt = _generic_point(extended, seed)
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


def apply_request(spec: ModelSpec, request: Mapping[str, Any]) -> ModelSpec:
    """The body of ``POST /model/effects``: ``{"effect", "target", "options"?}`` or
    ``{"custom": {"target", "expression", "parameters"?, "mode"?}}``. Errors name the field."""
    if not isinstance(request, Mapping):
        raise SpecError("must be an object", field="body")
    if "custom" in request:
        extra = set(request) - {"custom"}
        if extra:
            raise SpecError("not allowed together with 'custom'", field=sorted(extra)[0])
        c = request["custom"]
        if not isinstance(c, Mapping):
            raise SpecError("must be an object", field="custom")
        unknown = set(c) - {"target", "expression", "parameters", "mode"}
        if unknown:
            raise SpecError("unknown field", field=f"custom.{sorted(unknown)[0]}")
        for req in ("target", "expression"):
            if req not in c:
                raise SpecError("required", field=f"custom.{req}")
        params = c.get("parameters", {})
        if not isinstance(params, Mapping):
            raise SpecError("must be an object {name: {lower, upper, ...}}", field="custom.parameters")
        if not isinstance(c["expression"], str):
            raise SpecError("must be an expression string", field="custom.expression")
        return custom_term(spec, c["target"], c["expression"], params, mode=c.get("mode"))
    unknown = set(request) - {"effect", "target", "options"}
    if unknown:
        raise SpecError("unknown field", field=sorted(unknown)[0])
    for req in ("effect", "target"):
        if req not in request:
            raise SpecError("required", field=req)
    return apply_effect(spec, request["effect"], request["target"], request.get("options"))
