"""``ModelSpec``: a model as data (JSON-serialisable), validated and parsed safely.

A spec names states, inputs, constants, parameters (unit, prior bounds, log10 scale), named
intermediate rates, state derivatives and outputs as expression strings. ``to_symbolic()`` turns it
into a :class:`~igbt_core.models.symbolic.SymbolicSystem` with the rates substituted.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import sympy as sp

from igbt_core.errors import ExpressionError, SpecError
from igbt_core.models.expr import language_name_fault, parse_expression
from igbt_core.models.symbolic import SymbolicSystem

__all__ = [
    "GROUP_PATTERN", "NAME_PATTERN", "SCALES", "SPEC_LIMITS", "TIME", "ModelSpec", "Parameter", "SpecError", "State",
    "name_fault",
]

SPEC_LIMITS = {"max_states": 30, "max_parameters": 60, "max_rates": 60, "max_inputs": 10, "max_json_bytes": 200_000}
#: what every name of a model (state, parameter, input, constant, rate, output) must match
NAME_PATTERN = r"^[A-Za-z][A-Za-z0-9_]{0,39}$"
_NAME = re.compile(NAME_PATTERN)
#: what a group label must match (an experiment's ``group``: a strain, a replicate series)
GROUP_PATTERN = r"^[A-Za-z][A-Za-z0-9_]{0,19}$"
#: the parameter scales the estimation supports (sampling and optimisation in log10 of the value)
SCALES = ("log10",)
#: the name of the time variable (the models are autonomous: expressions cannot use it)
TIME = "t"


def name_fault(name: object) -> str | None:
    """Which rule refuses ``name`` as the name of a model quantity (``None``: it is a legal name).

    Three rules: the pattern :data:`NAME_PATTERN`; not the time variable ``t``; not what the
    expression language uses itself (its functions, Python keywords). Everything else is legal,
    ``S``, ``N``, ``I``, ``E``, ``Q``, ``O`` and ``pi`` included.
    """
    if not isinstance(name, str):
        return f"names must be strings, not {type(name).__name__}"
    if not _NAME.fullmatch(name):
        return "names must match " + NAME_PATTERN + " (a letter, then up to 39 letters, digits or underscores)"
    if name == TIME:
        return f"{TIME!r} is the time variable"
    return language_name_fault(name)


@dataclass(frozen=True)
class Parameter:
    """An estimated parameter with prior bounds (linear units); sampled/optimised in log10."""

    name: str
    lower: float
    upper: float
    unit: str = ""
    scale: str = "log10"
    nominal: float | None = None  # a neutral or reference value, e.g. an effect switched off
    description: str = ""


@dataclass(frozen=True)
class State:
    name: str
    unit: str = ""
    nonnegative: bool = True
    description: str = ""
    intensive: bool = False  # a concentration-form state (g/L, DO %): a sample withdrawal leaves it unchanged


@dataclass(frozen=True)
class ModelSpec:
    """A model: ``x' = f(x, θ, u, c)``, ``y = h(x, θ, u, c)`` with named intermediate rates.

    ``derivatives`` maps each state to its right-hand side; ``rates`` are evaluated in order and
    may use earlier rates; ``outputs`` map output names to expressions. All expressions are strings
    parsed by :func:`~igbt_core.models.expr.parse_expression` (never eval).
    """

    name: str
    states: tuple[State, ...]
    parameters: tuple[Parameter, ...]
    derivatives: Mapping[str, str]
    outputs: Mapping[str, str]
    inputs: tuple[str, ...] = ()
    constants: Mapping[str, float] = field(default_factory=dict)  # name -> default value
    rates: Mapping[str, str] = field(default_factory=dict)
    description: str = ""
    effects: tuple[str, ...] = ()  # provenance: effects applied to the base model
    volume: str | None = None  # the volume state: sample withdrawals reduce it and the extensive states

    def __post_init__(self) -> None:
        self._validate_names()

    # ------------------------------------------------------------------ validation
    def _validate_names(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise SpecError("must be a non-empty string", field="name")
        groups: list[tuple[str, list[str]]] = [
            ("states", [s.name for s in self.states]),
            ("parameters", [p.name for p in self.parameters]),
            ("inputs", list(self.inputs)),
            ("constants", list(self.constants)),
            ("rates", list(self.rates)),
            ("outputs", list(self.outputs)),
        ]
        limits = {
            "states": SPEC_LIMITS["max_states"],
            "parameters": SPEC_LIMITS["max_parameters"],
            "rates": SPEC_LIMITS["max_rates"],
            "inputs": SPEC_LIMITS["max_inputs"],
        }
        seen: dict[str, str] = {}
        for group, names in groups:
            if group in limits and len(names) > limits[group]:
                raise SpecError(f"more than {limits[group]} entries", field=group)
            for name in names:
                fault = name_fault(name)
                if fault is not None:
                    raise SpecError(fault, field=f"{group}.{name}", token=str(name))
                # outputs may share a name with nothing else; rates/params/states must be unique
                if name in seen and not (group == "outputs" and seen[name] == "rates"):
                    raise SpecError(f"name already used in {seen[name]}", field=f"{group}.{name}", token=name)
                seen.setdefault(name, group)
        if not self.states:
            raise SpecError("a model needs at least one state", field="states")
        if not self.outputs:
            raise SpecError("a model needs at least one output", field="outputs")
        state_names = {s.name for s in self.states}
        missing = state_names - set(self.derivatives)
        extra = set(self.derivatives) - state_names
        if missing:
            raise SpecError("no derivative given", field=f"derivatives.{sorted(missing)[0]}")
        if extra:
            raise SpecError("not a state", field=f"derivatives.{sorted(extra)[0]}", token=sorted(extra)[0])
        for p in self.parameters:
            where = f"parameters.{p.name}"
            for attr in ("lower", "upper"):
                v = getattr(p, attr)
                if not _finite(v) or v <= 0:
                    raise SpecError(f"{attr} must be a finite positive number", field=f"{where}.{attr}")
            if p.upper <= p.lower:
                raise SpecError("upper must exceed lower", field=f"{where}.upper")
            if p.scale not in SCALES:
                raise SpecError(f"scale must be one of {', '.join(map(repr, SCALES))}", field=f"{where}.scale",
                                token=str(p.scale))
            if p.nominal is not None and (not _finite(p.nominal) or not (p.lower <= p.nominal <= p.upper)):
                raise SpecError("nominal must be a number within [lower, upper]", field=f"{where}.nominal")
        for c, v in self.constants.items():
            if not _finite(v):
                raise SpecError("must be a finite number", field=f"constants.{c}")
        if self.volume is not None and self.volume not in state_names:
            raise SpecError("must name a state (the volume state)", field="volume", token=str(self.volume))
        for s in self.states:
            if s.intensive and s.name == self.volume:
                raise SpecError("the volume state cannot be intensive", field=f"states.{s.name}.intensive")

    # ------------------------------------------------------------------ parsing
    @cached_property
    def _parsed(self) -> tuple[dict[str, sp.Expr], dict[str, sp.Expr], dict[str, sp.Expr]]:
        base: dict[str, sp.Expr] = {}
        for name in (
            [s.name for s in self.states] + [p.name for p in self.parameters] + list(self.inputs) + list(self.constants)
        ):
            base[name] = sp.Symbol(name, real=True)
        scope: dict[str, sp.Expr] = dict(base)
        rates: dict[str, sp.Expr] = {}
        for rname, text in self.rates.items():
            expr = self._parse(text, scope, f"rates.{rname}")
            rates[rname] = expr
            scope[rname] = expr
        derivs = {s: self._parse(self.derivatives[s], scope, f"derivatives.{s}") for s in self.derivatives}
        outs = {o: self._parse(text, scope, f"outputs.{o}") for o, text in self.outputs.items()}
        return rates, derivs, outs

    @staticmethod
    def _parse(text: str, scope: Mapping[str, sp.Expr], where: str) -> sp.Expr:
        try:
            expr = parse_expression(text, scope, field=where)  # type: ignore[arg-type]
        except ExpressionError as exc:
            raise SpecError(exc.message, field=where, token=exc.token) from None
        if expr.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
            raise SpecError("expression is undefined (division by zero?)", field=where)
        if sp.count_ops(expr) > 5000:
            raise SpecError("expression too large after substituting rates", field=where)
        return expr

    def validate(self) -> ModelSpec:
        """Parse every expression; raise :class:`SpecError` naming the first fault."""
        _ = self._parsed
        return self

    def to_symbolic(self) -> SymbolicSystem:
        rates, derivs, outs = self._parsed
        sym = {s.name: sp.Symbol(s.name, real=True) for s in self.states}
        return SymbolicSystem(
            name=self.name,
            states=tuple(sym[s.name] for s in self.states),
            parameters=tuple(sp.Symbol(p.name, real=True) for p in self.parameters),
            inputs=tuple(sp.Symbol(u, real=True) for u in self.inputs),
            constants=tuple(sp.Symbol(c, real=True) for c in self.constants),
            rhs=tuple(derivs[s.name] for s in self.states),
            output_names=tuple(self.outputs),
            outputs=tuple(outs[o] for o in self.outputs),
            nonnegative=tuple(s.nonnegative for s in self.states),
            volume=self.volume,
            intensive=tuple(s.intensive for s in self.states) if self.volume is not None else (),
        )

    def rate_expressions(self) -> dict[str, sp.Expr]:
        """The intermediate rates with earlier rates substituted (for effects and diagnostics)."""
        return dict(self._parsed[0])

    # ------------------------------------------------------------------ accessors
    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.states)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(self.outputs)

    @property
    def lower_bounds(self) -> tuple[float, ...]:
        return tuple(float(p.lower) for p in self.parameters)

    @property
    def upper_bounds(self) -> tuple[float, ...]:
        return tuple(float(p.upper) for p in self.parameters)

    def with_bounds(self, bounds: Mapping[str, tuple[float, float]]) -> ModelSpec:
        """A copy with some parameters' prior bounds replaced."""
        unknown = set(bounds) - set(self.parameter_names)
        if unknown:
            name = sorted(unknown)[0]
            raise SpecError("not a parameter", field=f"bounds.{name}", token=name)
        params = tuple(
            replace(p, lower=float(bounds[p.name][0]), upper=float(bounds[p.name][1])) if p.name in bounds else p
            for p in self.parameters
        )
        return replace(self, parameters=params)

    # ------------------------------------------------------------------ serialisation
    def to_json(self) -> dict[str, Any]:
        # "volume" and a state's "intensive" are written only when set, so that the JSON (and the
        # content hash) of a model without withdrawals is what it was before they existed
        return {
            "name": self.name,
            "description": self.description,
            **({"volume": self.volume} if self.volume is not None else {}),
            "states": [
                {"name": s.name, "unit": s.unit, "nonnegative": s.nonnegative, "description": s.description}
                | ({"intensive": True} if s.intensive else {})
                for s in self.states
            ],
            "inputs": list(self.inputs),
            "constants": dict(self.constants),
            "parameters": [
                {
                    "name": p.name,
                    "lower": p.lower,
                    "upper": p.upper,
                    "unit": p.unit,
                    "scale": p.scale,
                    "nominal": p.nominal,
                    "description": p.description,
                }
                for p in self.parameters
            ],
            "rates": dict(self.rates),
            "derivatives": dict(self.derivatives),
            "outputs": dict(self.outputs),
            "effects": list(self.effects),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any] | str) -> ModelSpec:
        """Build and validate a spec from a JSON object (or string); errors name the field.

        Keys that begin with ``_`` are comments and ignored: in the object, in state and parameter
        objects and in the ``constants``/``rates``/``derivatives``/``outputs`` maps (no name starts
        with ``_``). The format: :func:`igbt_core.models.schema.model_json_schema`, docs/models.md.
        """
        if isinstance(data, str):
            if len(data.encode()) > SPEC_LIMITS["max_json_bytes"]:
                raise SpecError(f"spec larger than {SPEC_LIMITS['max_json_bytes']} bytes", field="spec")
            try:
                data = json.loads(data)
            except json.JSONDecodeError as exc:
                raise SpecError(f"invalid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}",
                                field="spec") from None
        if not isinstance(data, Mapping):
            raise SpecError("must be a JSON object", field="spec")
        data = _fields(data, "", FIELDS, ("name", "states", "parameters", "derivatives", "outputs"))
        spec = cls(
            name=data["name"],
            description=str(data.get("description", "")),
            states=tuple(_state(s, i) for i, s in enumerate(_list(data, "states"))),
            parameters=tuple(_parameter(p, i) for i, p in enumerate(_list(data, "parameters"))),
            inputs=tuple(_list(data, "inputs")),
            constants=_map(data, "constants"),
            rates=_dependency_order(_map(data, "rates")),
            derivatives=_map(data, "derivatives"),
            outputs=_map(data, "outputs"),
            effects=tuple(_list(data, "effects")),
            volume=_volume(data),
        )
        return spec.validate()

    def content_hash(self) -> str:
        """A stable hash of everything that affects the numerics (not names of docs/units)."""
        payload = self.to_json()
        payload.pop("description", None)
        for s in payload["states"]:
            s.pop("description", None)
        for p in payload["parameters"]:
            p.pop("description", None)
        # key order is meaningful (output and rate order), so do not sort keys
        text = json.dumps(payload, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def kernel_hash(self) -> str:
        """Hash of what the compiled kernels depend on (equations and symbol order, not bounds)."""
        payload = {
            "states": [s.name for s in self.states],
            "nonneg": [s.nonnegative for s in self.states],
            "parameters": [p.name for p in self.parameters],
            "inputs": list(self.inputs),
            "constants": list(self.constants),
            "rates": dict(self.rates),
            "derivatives": dict(self.derivatives),
            "outputs": dict(self.outputs),
        }
        if self.volume is not None:  # the withdrawal layout travels with the compiled model's system
            payload["volume"] = self.volume
            payload["intensive"] = [s.intensive for s in self.states]
        text = json.dumps(payload, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _finite(v: object) -> bool:
    """A finite real number (not a bool)."""
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


# ---------------------------------------------------------------------------------- from_json
#: the fields of a spec object, of a state object and of a parameter object (``to_json`` writes them)
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _dependency_order(rates: dict[str, str]) -> dict[str, str]:
    """The rates in an order where each uses only earlier ones, as close to the given order as
    possible (unchanged when it already is one). JSON objects are unordered, and some stores do
    reorder keys (PostgreSQL's JSONB sorts them by length), so the order in a file cannot be
    relied on. A cycle keeps its given order; parsing then names the rate that uses a later one."""
    uses = {name: {t for t in _IDENTIFIER.findall(text) if t in rates and t != name} for name, text in rates.items()}
    ordered: list[str] = []
    pending = list(rates)
    while pending:
        ready = next((n for n in pending if uses[n] <= set(ordered)), None)
        if ready is None:  # a cycle: keep the rest as given
            ordered += pending
            break
        ordered.append(ready)
        pending.remove(ready)
    return {name: rates[name] for name in ordered}


FIELDS = ("name", "description", "volume", "states", "inputs", "constants", "parameters", "rates", "derivatives",
          "outputs", "effects")
STATE_FIELDS = ("name", "unit", "nonnegative", "intensive", "description")
PARAMETER_FIELDS = ("name", "lower", "upper", "unit", "scale", "nominal", "description")


def _is_comment(key: object) -> bool:
    return isinstance(key, str) and key.startswith("_")


def _fields(obj: Mapping[str, Any], where: str, allowed: tuple[str, ...], required: tuple[str, ...]) -> dict[str, Any]:
    """``obj`` without comment keys; an unknown or missing field is a SpecError naming it."""
    out = {k: v for k, v in obj.items() if not _is_comment(k)}
    prefix = f"{where}." if where else ""
    extra = sorted(str(k) for k in set(out) - set(allowed))
    if extra:
        raise SpecError(f"unknown field (known: {', '.join(allowed)})", field=prefix + extra[0], token=extra[0])
    for req in required:
        if req not in out:
            raise SpecError("required", field=prefix + req)
    return out


def _list(data: Mapping[str, Any], key: str) -> list[Any]:
    v = data.get(key, [])
    if not isinstance(v, list):
        raise SpecError("must be a list", field=key)
    return v


def _map(data: Mapping[str, Any], key: str) -> dict[str, Any]:
    v = data.get(key, {})
    if not isinstance(v, Mapping):
        raise SpecError("must be an object", field=key)
    out = {k: val for k, val in v.items() if not _is_comment(k)}
    if key in ("rates", "derivatives", "outputs"):
        for k, val in out.items():
            if not isinstance(val, str):
                raise SpecError("must be an expression string", field=f"{key}.{k}")
    return out


def _state(s: Any, i: int) -> State:
    if isinstance(s, str):
        s = {"name": s}
    if not isinstance(s, Mapping) or "name" not in s:
        raise SpecError("must be a name or an object with 'name'", field=f"states[{i}]")
    s = _fields(s, f"states.{s['name']}", STATE_FIELDS, ("name",))
    flags = {}
    for key, default in (("nonnegative", True), ("intensive", False)):
        flags[key] = s.get(key, default)
        if not isinstance(flags[key], bool):
            raise SpecError("must be true or false", field=f"states.{s['name']}.{key}")
    return State(name=s["name"], unit=str(s.get("unit", "")), nonnegative=flags["nonnegative"],
                 intensive=flags["intensive"], description=str(s.get("description", "")))


def _volume(data: Mapping[str, Any]) -> str | None:
    v = data.get("volume")
    if v is not None and not isinstance(v, str):
        raise SpecError("must be the name of the volume state", field="volume")
    return v


def _parameter(p: Any, i: int) -> Parameter:
    if not isinstance(p, Mapping) or "name" not in p:
        raise SpecError("must be an object with 'name'", field=f"parameters[{i}]")
    p = _fields(p, f"parameters.{p['name']}", PARAMETER_FIELDS, ("name", "lower", "upper"))
    return Parameter(name=p["name"], lower=p["lower"], upper=p["upper"], unit=str(p.get("unit", "")),
                     scale=p.get("scale", "log10"), nominal=p.get("nominal"),
                     description=str(p.get("description", "")))
