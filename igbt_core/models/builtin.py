"""Built-in model specs: the paper's candidate (eqs 11–17) and plant (eq 18)."""

from __future__ import annotations

from collections.abc import Callable

from igbt_core.models.spec import ModelSpec, Parameter, SpecError, State

__all__ = ["fedbatch", "fedbatch_haldane", "get_builtin", "BUILTIN_MODELS", "TABLE3_M_ID"]

# The paper's Table III for ``fedbatch``: rows c_S, c_X, c_P; columns the parameters in the
# order of ``fedbatch().parameter_names`` (the pinned case study's protocol.json holds the same).
TABLE3_M_ID: tuple[tuple[int, ...], ...] = (
    (0, 1, 1, 0, 0, 0, 1, 1),
    (1, 1, 1, 0, 0, 0, 1, 1),
    (0, 0, 0, 1, 1, 1, 1, 1),
)

# Table I prior bounds (linear units)
_PARAMS = (
    Parameter("Y_SX", 1e-2, 1e1, "g_S/g_X", description="substrate consumed per biomass formed"),
    Parameter("mu_maxX", 1e-3, 1.0, "1/h", description="maximum specific growth rate"),
    Parameter("K_SX", 1e-3, 1e2, "g/L", description="Monod constant of growth"),
    Parameter("K_PX", 1e-3, 1e2, "g/L", description="product inhibition constant of growth"),
    Parameter("Y_SP", 1e-2, 1e1, "g_S/g_P", description="substrate consumed per product formed"),
    Parameter("mu_maxP", 1e-4, 0.5, "1/h", description="maximum specific production rate"),
    Parameter("k_m", 1e-3, 1e2, "g/L", description="saturation constant of production"),
    Parameter("k_i", 1e-3, 1e2, "g/L", description="substrate inhibition constant of production"),
)

_STATES = (
    State("m_S", "g", description="substrate mass"),
    State("m_X", "g", description="biomass"),
    State("m_P", "g", description="product mass"),
    State("V", "L", description="broth volume"),
)

_DERIVATIVES = {
    "m_S": "(-Y_SP*r_P - Y_SX*r_X)*m_X + u_S*c_S_in",  # eq 12
    "m_X": "r_X*m_X",  # eq 13
    "m_P": "r_P*m_X",  # eq 14
    "V": "u_S",  # eq 15
}

_OUTPUTS = {"c_S": "m_S/V", "c_X": "m_X/V", "c_P": "m_P/V"}


def fedbatch() -> ModelSpec:
    """The paper's candidate model: Monod growth with product inhibition (eqs 11–17)."""
    return ModelSpec(
        name="fedbatch",
        description="Unstructured fed-batch model, Monod growth with product inhibition (paper eqs 11-17).",
        states=_STATES,
        parameters=_PARAMS,
        inputs=("u_S",),
        constants={"c_S_in": 200.0},
        rates={
            "c_S": "m_S/V",
            "c_P": "m_P/V",
            "r_X": "mu_maxX*c_S/(c_S + K_SX)*K_PX/(c_P + K_PX)",  # eq 16
            "r_P": "mu_maxP*c_S/(k_m + c_S + c_S**2/k_i)",  # eq 17
        },
        derivatives=_DERIVATIVES,
        outputs=_OUTPUTS,
    ).validate()


def fedbatch_haldane(K_IS: float = 10.0) -> ModelSpec:
    """The plant: Haldane substrate inhibition of growth with fixed ``K_IS`` (eq 18)."""
    base = fedbatch()
    rates = dict(base.rates)
    rates["r_X"] = "mu_maxX*c_S/(K_SX + c_S + c_S**2/K_IS)*K_PX/(c_P + K_PX)"  # eq 18
    return ModelSpec(
        name="fedbatch_haldane",
        description=f"Plant model: Haldane substrate inhibition of growth, K_IS = {K_IS} g/L fixed (paper eq 18).",
        states=base.states,
        parameters=base.parameters,
        inputs=base.inputs,
        constants={"c_S_in": 200.0, "K_IS": float(K_IS)},
        rates=rates,
        derivatives=base.derivatives,
        outputs=base.outputs,
    ).validate()


BUILTIN_MODELS: dict[str, Callable[[], ModelSpec]] = {
    "fedbatch": fedbatch,
    "fedbatch_haldane": fedbatch_haldane,
}


def get_builtin(name: str) -> ModelSpec:
    try:
        return BUILTIN_MODELS[name]()
    except KeyError:
        raise SpecError(
            f"unknown built-in model {name!r}; known: {', '.join(sorted(BUILTIN_MODELS))}",
            field="model",
            token=name,
        ) from None
