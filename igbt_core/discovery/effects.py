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
sequential_uptake           compound     Z' →  Z' − q_Z·X·c_Z/(K_Z + c_Z)·K_RZ/(K_RZ + c_S)
inhibition_by               compound     r  →  r · K_IZ/(K_IZ + c_Z)   (on the growth rate)
==========================  ===========  ==================================================

The last two target a *compound*'s state. ``sequential_uptake`` makes a compound the model carries
but no kinetics act on (:func:`~igbt_core.discovery.structure.inert_states`: its derivative has
neither the biomass nor a parameter, e.g. ``Z' = 0``) a second substrate, consumed by the biomass
and repressed by the growth substrate ``S`` (glucose before xylose). ``inhibition_by`` lets any
state that is not the biomass, a volume, a product or already in the rate inhibit it (furfural,
acetate, a second substrate); the rate is ``options.rate`` (default: the biomass's one growth rate).

The structural analysis lives in :mod:`~igbt_core.discovery.structure`, the spec-editing helpers in
:mod:`~igbt_core.discovery.spec_edit`, the :class:`Effect` object in :mod:`~igbt_core.discovery.effect`.

``c`` is a substrate concentration, ``X`` the biomass (a state ``X`` with ``X' = r·X + …``; in
rates its concentration), ``P`` a product concentration. New expression strings are printed from
sympy with a printer that emits only what :func:`~igbt_core.models.expr.parse_expression`
accepts and are re-parsed by :meth:`ModelSpec.validate` — never ``eval``/``sympify``.

Added states (``lag``) get their default initial value from the constant ``<state>_0`` of the
spec (``a_X_0 = 0``: a fully unadapted inoculum); :func:`extend_experiments` fills it into
experiments that do not give it, and an experiment may override it with ``constants``.
:func:`~igbt_core.discovery.custom.custom_term` adds a user's own term, parsed by the same whitelist;
:func:`apply_request` is the body of ``POST /model/effects`` (a library effect or a custom term).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import sympy as sp

from igbt_core.discovery.custom import custom_term
from igbt_core.discovery.effect import ApplyFn, Effect, StartFn
from igbt_core.discovery.spec_edit import (
    all_names,
    expression_string,
    parse_raw,
    target_suffix,
    times_factor,
    unique_name,
    with_changes,
)
from igbt_core.discovery.structure import (
    biomass_states,
    check_growth_rate,
    check_rate,
    choose_biomass,
    choose_monod,
    choose_product,
    concentration,
    growth_pairs,
    inert_states,
    inhibition_factors,
    kinetic_rates,
    pick,
    product_states,
    substrate_states,
    symbol_or_expression,
    volume_states,
)
from igbt_core.errors import SpecError
from igbt_core.models.spec import ModelSpec, Parameter, State

__all__ = ["EFFECTS", "apply_effect", "apply_request"]

_COMMON = {"name": None, "lower": None, "upper": None, "nominal": None}


#: new parameter of each effect: (name pattern, lower, upper, neutral bound, unit, description);
#: ``{s}`` is the target's suffix (r_X → X), ``{t}`` the target; ``{u}`` in a unit is the target
#: state's own suffix (a yield of ethanol m_E is g_E/g_X, not g_P/g_X)
_NEW: dict[str, tuple[str, float, float, str, str, str]] = {
    "haldane": ("K_IS{s}", 0.1, 1e5, "upper", "g/L", "substrate inhibition constant of {t} (Haldane)"),
    "contois": ("K_C{s}", 1e-4, 1e2, "none", "g_S/g_X", "Contois saturation constant of {t} (per biomass)"),
    "product_inhibition": ("K_PI{s}", 1e-2, 1e5, "upper", "g/L", "non-competitive product inhibition of {t}"),
    "product_inhibition_exp": ("K_PE{s}", 1e-2, 1e5, "upper", "g/L", "exponential product inhibition of {t}"),
    "crowding": ("K_XI{s}", 1e-1, 1e5, "upper", "g/L", "biomass (crowding) inhibition constant of {t}"),
    "lag": ("tau_lag{s}", 1e-3, 1e2, "lower", "h", "adaptation (lag) time constant of {t}"),
    "maintenance": ("m_s{s}", 1e-6, 1.0, "lower", "g_{u}/(g_X h)", "maintenance coefficient on {t} (Pirt)"),
    "death": ("k_d{s}", 1e-6, 1.0, "lower", "1/h", "specific death (lysis) rate of {t}"),
    "growth_associated_product": ("alpha_{s}", 1e-6, 10.0, "lower", "g_{u}/g_X", "growth-associated yield of {t}"),
    "sequential_uptake": ("q_{s}", 1e-6, 10.0, "lower", "g_{u}/(g_X h)", "maximum specific uptake rate of {t}"),
    "inhibition_by": ("K_I{s}", 1e-3, 1e5, "upper", "g/L", "inhibition constant of {t} (non-competitive)"),
}


_PLAIN_SUFFIX = {"maintenance": "S", "death": "X"}  # m_s and k_d without a suffix for the usual targets


def _parameter(spec: ModelSpec, opts: Mapping[str, Any], effect: str, target: str) -> Parameter:
    """The effect's new parameter (table :data:`_NEW`) with the option overrides applied."""
    pattern, lower, upper, neutral, unit, description = _NEW[effect]
    sfx = target_suffix(target)
    base_name = pattern.format(s="" if _PLAIN_SUFFIX.get(effect) == sfx else sfx)
    name = opts.get("name") or unique_name(spec, base_name)
    if name in all_names(spec):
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
    return Parameter(name, lo, hi, unit.format(u=sfx or target), "log10", nominal, description.format(t=target))


def _haldane(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """c/(K + c) → c/(K + c + c²/K_I); neutral K_I at its upper bound."""
    expr, c, K, f = choose_monod(spec, target, opts)
    p = _parameter(spec, opts, "haldane", target)
    KI = sp.Symbol(p.name, real=True)
    new = expr.subs(f, 1 / (c + K + c**2 / KI))
    return with_changes(spec, rates={target: expression_string(new)}, parameters=[p])


def _contois(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """c/(K + c) → c/(K_C·X + c): the saturation constant scales with the biomass (replacement)."""
    expr, c, K, f = choose_monod(spec, target, opts)
    x = choose_biomass(spec, opts)
    X = parse_raw(spec, concentration(spec, x, target), "options.biomass")
    p = _parameter(spec, opts, "contois", target)
    KC = sp.Symbol(p.name, real=True)
    new = expr.subs(f, 1 / (c + KC * X))
    rates = {**spec.rates, target: expression_string(new)}
    still_used = (
        any(K in parse_raw(spec, t, "rates").free_symbols for r, t in rates.items() if r != target)
        or any(K in parse_raw(spec, t, "derivatives").free_symbols for t in spec.derivatives.values())
        or any(K in parse_raw(spec, t, "outputs").free_symbols for t in spec.outputs.values())
    )
    drop = () if still_used else (K.name,)
    return with_changes(spec, rates={target: expression_string(new)}, parameters=[p], drop=drop)


def _contois_start(
    base: ModelSpec, ext: ModelSpec, target: str, est: Mapping[str, float], typical: Mapping[str, float]
) -> dict[str, float]:
    """K_C ≈ K/X̄: the same saturation at the typical biomass concentration X̄ (``typical``: mean
    predicted values of the states)."""
    _, _, K, _ = choose_monod(base, target, {})
    new = [p.name for p in ext.parameters if p.name not in base.parameter_names]
    X = parse_raw(base, concentration(base, choose_biomass(base, {}), target), "biomass")
    try:
        xbar = float(X.subs({sp.Symbol(k, real=True): v for k, v in typical.items()}))
    except (TypeError, ValueError):
        return {}
    k = est.get(K.name)
    return {new[0]: k / xbar} if k and math.isfinite(xbar) and xbar > 0 else {}


def _product_inhibition(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """r → r·K_P/(K_P + P) (non-competitive); neutral K_P at its upper bound."""
    expr = check_rate(spec, target)
    P = choose_product(spec, target, opts)
    Psym = parse_raw(spec, P, "options.product")
    if isinstance(Psym, sp.Symbol) and Psym in inhibition_factors(expr, spec):
        raise SpecError(f"already inhibited non-competitively by {P}", field=f"rates.{target}", token=target)
    p = _parameter(spec, opts, "product_inhibition", target)
    return with_changes(spec, rates=times_factor(spec, target, f"{p.name}/({p.name} + {P})"), parameters=[p])


def _product_inhibition_exp(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """r → r·exp(−P/K_PE); neutral K_PE at its upper bound."""
    check_rate(spec, target)
    P = choose_product(spec, target, opts)
    p = _parameter(spec, opts, "product_inhibition_exp", target)
    return with_changes(spec, rates=times_factor(spec, target, f"exp(-{P}/{p.name})"), parameters=[p])


def _crowding(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """r → r·K_XI/(K_XI + X): growth slows at high biomass; neutral K_XI at its upper bound."""
    check_growth_rate(spec, target)
    x = choose_biomass(spec, opts)
    X = concentration(spec, x, target)
    p = _parameter(spec, opts, "crowding", target)
    return with_changes(spec, rates=times_factor(spec, target, f"{p.name}/({p.name} + {X})"), parameters=[p])


def _lag(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """r → r·a with a physiological state a' = (1 − a)/τ_lag, a(0) = a_0 (constant ``a_*_0``)."""
    check_growth_rate(spec, target)
    a = opts.get("state") or unique_name(spec, f"a_{target_suffix(target)}")
    if a in all_names(spec):
        raise SpecError("name already used in the model", field="options.state", token=a)
    a0_name = unique_name(spec, f"{a}_0", {a})
    a0 = float(opts.get("initial", 0.0))
    if not 0.0 <= a0 <= 1.0:
        raise SpecError("must lie in [0, 1]", field="options.initial")
    p = _parameter(spec, opts, "lag", target)
    return with_changes(
        spec,
        rates=times_factor(spec, target, a),
        derivatives={a: f"(1 - {a})/{p.name}"},
        parameters=[p],
        # intensive: a fraction per cell, which a sample withdrawal leaves unchanged (set only in a model
        # with a volume, so the JSON of other models stays as it was)
        states=[State(a, "-", True, f"physiological adaptation state of {target}; a(0) = constant {a0_name}",
                      intensive=spec.volume is not None)],
        constants={a0_name: a0},
    )


def _substrate_state(spec: ModelSpec, target: str, biomass: str) -> None:
    if target == biomass:
        raise SpecError("is the biomass; maintenance applies to a substrate", field=f"derivatives.{target}")
    if target not in substrate_states(spec, biomass):
        raise SpecError(f"is not consumed by the biomass {biomass}", field=f"derivatives.{target}", token=target)


def _maintenance(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """S' → S' − m_s·X·c/(c + ε) (Pirt maintenance with a substrate-availability guard)."""
    x = choose_biomass(spec, opts)
    _substrate_state(spec, target, x)
    c = (
        symbol_or_expression(spec, opts["substrate"], "substrate", None)
        if opts.get("substrate")
        else concentration(spec, target)
    )
    p = _parameter(spec, opts, "maintenance", target)
    eps = unique_name(spec, f"eps_m{target_suffix(target)}")
    term = f" - {p.name}*{x}*{c}/({c} + {eps})"
    return with_changes(
        spec,
        derivatives={target: f"{spec.derivatives[target]}{term}"},
        parameters=[p],
        constants={eps: float(opts["epsilon"])},
    )


def _death(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """X' → X' − k_d·X (first-order death/lysis); neutral k_d at its lower bound."""
    if target not in biomass_states(spec):
        raise SpecError("not a biomass state (X' = r·X)", field=f"derivatives.{target}", token=target)
    p = _parameter(spec, opts, "death", target)
    return with_changes(spec, derivatives={target: f"{spec.derivatives[target]} - {p.name}*{target}"}, parameters=[p])


def _growth_associated(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """P' → P' + α·r_X·X (the growth-associated Luedeking–Piret term); neutral α at its lower bound."""
    x = choose_biomass(spec, opts)
    if target not in product_states(spec, x):
        raise SpecError(f"not a product of the biomass {x}", field=f"derivatives.{target}", token=target)
    growth = [r for r, s in growth_pairs(spec) if s == x]
    r = pick(opts, "growth_rate", growth, f"growth rate of {x}")
    if r not in spec.rates:
        raise SpecError("not a rate", field="options.growth_rate", token=r)
    p = _parameter(spec, opts, "growth_associated_product", target)
    return with_changes(spec, derivatives={target: f"{spec.derivatives[target]} + {p.name}*{r}*{x}"}, parameters=[p])


def _compound(spec: ModelSpec, target: str, biomass: str) -> None:
    if target not in inert_states(spec, biomass):
        raise SpecError(
            f"not a compound the model carries unconsumed (its derivative has the biomass {biomass} or a parameter)",
            field=f"derivatives.{target}", token=target,
        )


def _inhibitor(spec: ModelSpec, target: str, biomass: str, rate: str) -> None:
    """A compound may inhibit ``rate`` unless it is the biomass, a volume, a product (that is
    ``product_inhibition``) or already in the rate (its substrate: ``haldane``)."""
    if target == biomass or target in volume_states(spec) or target in product_states(spec, biomass):
        raise SpecError(f"the biomass {biomass}, a volume or a product: not a compound that inhibits",
                        field=f"derivatives.{target}", token=target)
    if sp.Symbol(target, real=True) in spec.rate_expressions()[rate].free_symbols:
        raise SpecError(f"already in rates.{rate}", field=f"derivatives.{target}", token=target)


def _extra_parameter(spec: ModelSpec, taken: set[str], base: str, bounds: tuple[float, float], unit: str,
                     description: str) -> Parameter:
    name = unique_name(spec, base, taken)
    taken.add(name)
    return Parameter(name, bounds[0], bounds[1], unit, "log10", None, description)


def _sequential_uptake(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """Z' → Z' − q·X·c_Z/(K_Z + c_Z)·K_R/(K_R + c_S): the biomass takes up a second substrate Z,
    repressed by its first substrate S; neutral q at its lower bound (K_Z, K_R then do nothing)."""
    x = choose_biomass(spec, opts)
    _compound(spec, target, x)
    s = pick(opts, "substrate", _growth_substrates(spec, x), f"substrate of the growth of {x}")
    if s not in substrate_states(spec, x):
        raise SpecError(f"not a substrate consumed by {x}", field="options.substrate", token=s)
    q = _parameter(spec, opts, "sequential_uptake", target)
    taken = {q.name}
    cz, cs = concentration(spec, target), concentration(spec, s)
    kz = _extra_parameter(spec, taken, f"K_{target_suffix(target)}", (1e-2, 1e3), "g/L",
                          f"Monod constant of the uptake of {target}")
    kr = _extra_parameter(spec, taken, f"K_R{target_suffix(target)}", (1e-3, 1e3), "g/L",
                          f"repression of the uptake of {target} by {s} (K_R/(K_R + c_{s}))")
    term = f"{q.name}*{x}*{cz}/({kz.name} + {cz})*{kr.name}/({kr.name} + {cs})"
    before = spec.derivatives[target]
    new = f"-{term}" if parse_raw(spec, before, f"derivatives.{target}") == 0 else f"{before} - {term}"
    return with_changes(spec, derivatives={target: new}, parameters=[q, kz, kr])


def _growth_substrates(spec: ModelSpec, biomass: str) -> list[str]:
    """The substrates of ``biomass`` whose balance has one of its growth rates (glucose, not a
    second substrate taken up by ``sequential_uptake``); all its substrates if none has."""
    growth = {sp.Symbol(r, real=True) for r, b in growth_pairs(spec) if b == biomass}
    subs = substrate_states(spec, biomass)
    direct = [s for s in subs if parse_raw(spec, spec.derivatives[s], f"derivatives.{s}").free_symbols & growth]
    return direct or subs


def _sequential_uptake_start(
    base: ModelSpec, ext: ModelSpec, target: str, est: Mapping[str, float], typical: Mapping[str, float]
) -> dict[str, float]:
    """K_Z at the compound's typical concentration, K_R a tenth of the first substrate's (repressed
    while it is plentiful); q stays neutral."""
    new = [p.name for p in ext.parameters if p.name not in base.parameter_names]
    try:
        x = choose_biomass(base, {})
        s = pick({}, "substrate", _growth_substrates(base, x), "substrate")
    except SpecError:  # options chose them: no typical values to start from
        return {}
    out = {}
    for name, state, scale in ((new[1], target, 1.0), (new[2], s, 0.1)):
        v = typical.get(state)
        if v is not None and math.isfinite(v) and v > 0:
            out[name] = scale * v
    return out


def _inhibition_by(spec: ModelSpec, target: str, opts: dict[str, Any]) -> ModelSpec:
    """r → r·K_I/(K_I + c_Z) for a compound Z (furfural, acetate, a second substrate: see
    :func:`_inhibitor`); neutral K_I at its upper bound. ``options.rate``: the inhibited rate
    (default the biomass's growth rate)."""
    x = choose_biomass(spec, opts)
    r = pick(opts, "rate", [g for g, b in growth_pairs(spec) if b == x], f"growth rate of {x}")
    if r not in kinetic_rates(spec):
        raise SpecError("not a kinetic rate of the model", field="options.rate", token=r)
    _inhibitor(spec, target, x, r)
    cz = concentration(spec, target, r)
    p = _parameter(spec, opts, "inhibition_by", target)
    return with_changes(spec, rates=times_factor(spec, r, f"{p.name}/({p.name} + {cz})"), parameters=[p])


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
    ("sequential_uptake", "sequential uptake of a second substrate",
     "The biomass also takes up a compound the model leaves unconsumed (xylose), repressed by its first "
     "substrate (glucose): diauxie.", "Z' -> Z' - q*X*c_Z/(K_Z + c_Z)*K_R/(K_R + c_S)", "derivative", True,
     _sequential_uptake, {"biomass": None, "substrate": None}, _sequential_uptake_start),
    ("inhibition_by", "inhibition by a compound",
     "A compound the model carries (furfural, acetate) slows a rate hyperbolically.", "r -> r*K_I/(K_I + c_Z)",
     "derivative", True, _inhibition_by, {"biomass": None, "rate": None}, None),
)


EFFECTS: dict[str, Effect] = {
    name: Effect(name, title, description, equation, kind, nested, {**_COMMON, **options},
                 (lambda spec: list(spec.rates)) if kind == "rate" else (lambda spec: list(spec.state_names)),
                 apply, start)
    for name, title, description, equation, kind, nested, apply, options, start in _REGISTRY
}


def apply_effect(spec: ModelSpec, effect: str, target: str, options: Mapping[str, Any] | None = None) -> ModelSpec:
    """``EFFECTS[effect].apply(spec, target, options)`` with an error naming ``effect`` if unknown."""
    if effect not in EFFECTS:
        raise SpecError(f"unknown effect {effect!r}; known: {', '.join(EFFECTS)}", field="effect", token=str(effect))
    return EFFECTS[effect].apply(spec, target, options)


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
