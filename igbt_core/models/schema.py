"""The model format as a JSON Schema (draft 2020-12), and a commented starting file.

One home for what each field of a model means: :func:`model_json_schema` is served as
``GET /model/schema``, shown in the OpenAPI document and described in docs/models.md. The schema
checks the shape (fields, types, name rules, bounds > 0, the scales); :meth:`ModelSpec.from_json`
stays the validator: it also parses every expression and checks what a schema cannot say (names
unique across groups, every state with a derivative, lower < upper, nominal within the bounds).

Keys that begin with ``_`` are comments (``"_comment": "…"``): the loader ignores them, so a model
file can carry its own documentation (:func:`starter_spec` writes one).
"""

from __future__ import annotations

import keyword
from typing import Any

from igbt_core.models.expr import ALLOWED_FUNCTIONS, LIMITS
from igbt_core.models.spec import NAME_PATTERN, SCALES, SPEC_LIMITS, TIME

__all__ = ["SCHEMA_ID", "model_json_schema", "refused_names", "starter_spec"]

SCHEMA_ID = "https://igbt.invalid/schemas/model-spec.json"
_COMMENT = "^_"


def refused_names() -> list[str]:
    """Every name that matches the name pattern and is still refused (time, functions, keywords)."""
    return sorted({TIME, *ALLOWED_FUNCTIONS, *keyword.kwlist})


def _name(what: str) -> dict[str, Any]:
    return {
        "type": "string",
        "pattern": NAME_PATTERN,
        "not": {"enum": refused_names()},
        "description": f"{what}. A letter, then up to 39 letters, digits or underscores; any such name except "
        f"the time variable {TIME!r}, the functions of the expression language "
        f"({', '.join(ALLOWED_FUNCTIONS)}) and Python keywords. Unique across states, parameters, inputs, "
        "constants and rates (an output may repeat a rate's name).",
    }


def _expression(what: str) -> dict[str, Any]:
    return {
        "type": "string",
        "minLength": 1,
        "maxLength": LIMITS["max_chars"],
        "description": f"{what}. An expression over the model's names: numbers, + - * / **, unary minus, "
        f"parentheses and the functions {', '.join(ALLOWED_FUNCTIONS)} (min and max take two or more "
        f"arguments). Exponents that are numbers stay within ±{LIMITS['max_abs_exponent']}. Never evaluated "
        "as code: parsed by a whitelist.",
    }


def _names_map(what: str, value: dict[str, Any], max_entries: int | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {
        "type": "object",
        "description": what,
        "propertyNames": {"anyOf": [_name("a name"), {"pattern": _COMMENT}]},
        "patternProperties": {_COMMENT: {"description": "a comment (ignored)"}},
        "additionalProperties": value,
        "default": {},
    }
    if max_entries is not None:
        out["maxProperties"] = max_entries
    return out


def _object(description: str, properties: dict[str, Any], required: list[str]) -> dict[str, Any]:
    return {
        "type": "object",
        "description": description,
        "properties": properties,
        "required": required,
        "patternProperties": {_COMMENT: {"description": "a comment (ignored)"}},
        "additionalProperties": False,
    }


def _state() -> dict[str, Any]:
    obj = _object(
        "A state variable x_i: what the model integrates. Write balances in mass form (g, with the volume V "
        "as a state) for fed-batch processes, or in concentrations when the volume is constant.",
        {
            "name": _name("the state's name, e.g. S, X, m_S, V"),
            "unit": {"type": "string", "default": "", "description": "unit of the state, e.g. g, g/L, L (shown, "
                     "not checked)"},
            "nonnegative": {"type": "boolean", "default": True, "description": "true: a negative value is "
                            "unphysical (a mass, a volume); a simulation in which the state falls below zero "
                            "(beyond 1e-6) fails, and screening counts that parameter sample as infeasible"},
            "intensive": {"type": "boolean", "default": False, "description": "true: the state is in "
                          "concentration form (g/L, a DO %), which a sample withdrawal leaves unchanged; false: "
                          "extensive (a mass), which a withdrawal of v from the volume V scales by 1 − v/V. "
                          "Matters only in a model with a 'volume'; the volume state itself cannot be intensive"},
            "description": {"type": "string", "default": "", "description": "what the state is"},
        },
        ["name"],
    )
    return {
        "oneOf": [_name("a state given by its name alone (unit '', nonnegative true)"), obj],
        "description": "a state: its name, or an object",
    }


def _parameter() -> dict[str, Any]:
    return _object(
        "An unknown parameter θ_j to estimate. Its prior bounds are the search box of the method (Latin "
        "hypercube sampling in log10, then bound tightening).",
        {
            "name": _name("the parameter's name, e.g. mu_max, K_S, Y_XS"),
            "lower": {"type": "number", "exclusiveMinimum": 0, "description": "prior lower bound, in the "
                      "parameter's unit (linear, not log10); finite and > 0; below upper"},
            "upper": {"type": "number", "exclusiveMinimum": 0, "description": "prior upper bound, in the "
                      "parameter's unit (linear); finite and > lower"},
            "unit": {"type": "string", "default": "", "description": "unit, e.g. 1/h, g/L, g_X/g_S (shown in "
                     "estimates and reports, not checked)"},
            "scale": {"enum": list(SCALES), "default": SCALES[0], "description": "the scale of sampling and "
                      "optimisation: 'log10' (the value's log10 is uniform between log10(lower) and log10(upper)); "
                      "the only scale supported"},
            "nominal": {"type": ["number", "null"], "description": "a reference value within "
                        "[lower, upper], e.g. the value that switches an added effect off (then a "
                        "likelihood-ratio test applies); null for none"},
            "description": {"type": "string", "default": "", "description": "what the parameter means"},
        },
        ["name", "lower", "upper"],
    )


def model_json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a model (``ModelSpec.to_json()`` / ``from_json``); a new dict."""
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": SCHEMA_ID,
        "title": "ModelSpec",
        "description": "An ODE model of a bioprocess as data: x' = f(x, θ, u, c), y = h(x, θ, u, c). States x "
        "(with derivatives), parameters θ (estimated, with prior bounds), inputs u (piecewise constant, set "
        "per experiment), constants c (defaults, overridable per experiment), named intermediate rates and "
        "measured outputs y. Keys that begin with '_' are comments and ignored. Documented in docs/models.md.",
        "type": "object",
        "required": ["name", "states", "parameters", "derivatives", "outputs"],
        "properties": {
            "name": {"type": "string", "minLength": 1, "description": "the model's name (any non-empty text)"},
            "description": {"type": "string", "default": "", "description": "what the model describes"},
            "volume": {**_name("the volume state"), "description": "the name of the volume state (e.g. 'V'). "
                       "Needed for sample withdrawals (an experiment's 'withdrawals': [[t, volume], …]): at t the "
                       "volume state falls by the volume withdrawn and every other state that is not 'intensive' "
                       "(a mass) by the same fraction, so concentrations are unchanged. Omit it for none"},
            "states": {"type": "array", "minItems": 1, "maxItems": SPEC_LIMITS["max_states"], "items": _state(),
                       "description": "the state variables, in order (the order of initial states and kernels)"},
            "inputs": {"type": "array", "maxItems": SPEC_LIMITS["max_inputs"], "default": [],
                       "items": _name("an input's name, e.g. F or u_S"),
                       "description": "manipulated inputs u, e.g. a feed rate in L/h: each experiment gives them "
                       "as piecewise-constant pieces [[t_start, t_end, value], …] (0 outside the pieces)"},
            "constants": _names_map("known constants c with default values (e.g. the feed concentration S_in in "
                                    "g/L); an experiment may override them", {"type": "number"}),
            "parameters": {"type": "array", "maxItems": SPEC_LIMITS["max_parameters"], "items": _parameter(),
                           "description": "the parameters to estimate, in order (the columns of M_id)"},
            "rates": _names_map("named intermediate quantities (concentrations, specific rates), evaluated in "
                                "order: a rate may use the names and the rates before it. The effect library "
                                "modifies rates (e.g. Haldane on a Monod rate)",
                                _expression("the rate's expression"), SPEC_LIMITS["max_rates"]),
            "derivatives": _names_map("the right-hand side of every state: dx/dt in the state's unit per time "
                                      "unit (the unit of the experiments' times, h in the case study); exactly "
                                      "one per state",
                                      _expression("dx/dt of the state with this name")),
            "outputs": _names_map("measured outputs y = h(x, θ, u, c): the names measurements refer to; at "
                                  "least one", _expression("the output's expression")),
            "effects": {"type": "array", "items": {"type": "string"}, "default": [],
                        "description": "provenance written by the service: the effects applied so far, e.g. "
                        "'haldane(r_X)'; leave empty in a model of your own"},
        },
        "patternProperties": {_COMMENT: {"description": "a comment (ignored)"}},
        "additionalProperties": False,
    }


def starter_spec(name: str = "my_process") -> dict[str, Any]:
    """A commented, complete starting model (Monod fed-batch in mass form) that ``from_json`` accepts."""
    return {
        "_comment": "A model of your process for igbt. Keys beginning with '_' are comments and ignored. "
        "Check it with: igbt model check FILE. The format: docs/models.md (or GET /model/schema).",
        "name": name,
        "description": "Fed-batch culture: Monod growth on substrate S, product P, feed F (mass form).",
        "_states": "What is integrated. Mass form (g) with the volume V (L) as a state suits fed-batch.",
        "states": [
            {"name": "S", "unit": "g", "description": "substrate mass"},
            {"name": "X", "unit": "g", "description": "biomass"},
            {"name": "P", "unit": "g", "description": "product mass"},
            {"name": "V", "unit": "L", "description": "broth volume"},
        ],
        "_inputs": "Manipulated inputs, piecewise constant per experiment: here the feed rate F in L/h.",
        "inputs": ["F"],
        "_constants": "Known values with defaults; an experiment may override them.",
        "constants": {"S_in": 300.0},
        "_parameters": "Unknowns to estimate: prior bounds (linear units, > 0), searched in log10.",
        "parameters": [
            {"name": "mu_max", "lower": 0.01, "upper": 2.0, "unit": "1/h", "description": "maximum specific "
             "growth rate"},
            {"name": "K_S", "lower": 0.001, "upper": 10.0, "unit": "g/L", "description": "Monod constant"},
            {"name": "Y_XS", "lower": 0.05, "upper": 1.0, "unit": "g_X/g_S", "description": "biomass yield on "
             "substrate"},
            {"name": "Y_PX", "lower": 0.01, "upper": 10.0, "unit": "g_P/g_X", "description": "product formed "
             "per biomass formed"},
        ],
        "rates": {
            "_comment": "Named intermediate rates, evaluated in order; later ones may use earlier ones.",
            "c_S": "S/V",
            "mu": "mu_max*c_S/(K_S + c_S)",
        },
        "derivatives": {
            "_comment": "dx/dt of every state, in its unit per hour.",
            "S": "-mu*X/Y_XS + F*S_in",
            "X": "mu*X",
            "P": "Y_PX*mu*X",
            "V": "F",
        },
        "outputs": {
            "_comment": "What is measured (concentrations, g/L): measurements name these outputs.",
            "c_S": "S/V",
            "c_X": "X/V",
            "c_P": "P/V",
        },
    }
