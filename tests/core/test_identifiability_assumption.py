"""The identifiability assumption: time-varying inputs, known values in the text, the study setting.

References are independent of the Taylor/Z_p engine: STRIKE-GOLDD's extended Lie derivatives
computed symbolically by sympy (``d/dt = Σ f_i ∂/∂x_i + Σ_k u^(k+1) ∂/∂u^(k)``), their Jacobian
evaluated exactly at a random rational point, and the drop-one-column rank test.
"""

from __future__ import annotations

import random

import numpy as np
import pytest
import sympy as sp

from igbt_core.errors import ConfigError
from igbt_core.estimation.config import StudyConfig
from igbt_core.estimation.noise import NoiseModel
from igbt_core.identifiability import IdentifiabilityAssumption, structural_identifiability
from igbt_core.models import ModelSpec
from igbt_core.models.builtin import fedbatch
from igbt_core.models.symbolic import SymbolicSystem

x, x2, k, b, c, u = sp.symbols("x x2 k b c u")


def _system(name: str, states: tuple[sp.Symbol, ...], params: tuple[sp.Symbol, ...],
            rhs: tuple[sp.Expr, ...], output: sp.Expr) -> SymbolicSystem:
    return SymbolicSystem(name, states, params, (u,), (), rhs, ("y",), (output,), (False,) * len(states))


LINEAR_QUADRATIC = _system("lq", (x,), (k, b, c), (-k * x + b * u + c * u**2,), x)
# a mass-action conversion fed by u and diluted by it (polynomial, so the sympy reference stays fast)
UPTAKE = _system("uptake", (x, x2), (k, b, c), (-k * x * x2 + c * u, k * x * x2 - b * x2 * u), x2)


def _lie_reference(system: SymbolicSystem, known_x0: bool, varying: bool, order: int) -> set[str]:
    """Identifiable parameters by symbolic extended Lie derivatives (sympy, exact rationals)."""
    n_u = order + 1 if varying else 1
    jets = [sp.Symbol(f"u_{i}") for i in range(n_u)]
    rhs = [e.subs(u, jets[0]) for e in system.rhs]
    h = system.outputs[0].subs(u, jets[0])
    rows = [h]
    for _ in range(order):
        dh = sum(sp.diff(h, s) * f for s, f in zip(system.states, rhs, strict=True))
        if varying:
            dh += sum(sp.diff(h, jets[i]) * jets[i + 1] for i in range(n_u - 1))
        h = sp.expand(dh)
        rows.append(h)
    unknowns = list(system.parameters) + ([] if known_x0 else list(system.states))
    rnd = random.Random(7)
    point = {s: sp.Rational(rnd.randint(2, 97), rnd.randint(2, 97))
             for s in (*system.states, *system.parameters, *jets)}
    jac = sp.Matrix([[sp.diff(r, z).subs(point) for z in unknowns] for r in rows])
    full = jac.rank()
    found = set()
    for j, p in enumerate(system.parameters):
        reduced = jac.copy()
        reduced.col_del(j)
        if reduced.rank() < full:
            found.add(p.name)
    return found


def test_issue_example_only_k_with_constant_inputs_all_three_with_time_courses() -> None:
    const = structural_identifiability(LINEAR_QUADRATIC, initial_conditions="known")
    varying = structural_identifiability(LINEAR_QUADRATIC, initial_conditions="known", inputs="time_varying")
    assert const.identifiable["y"] == ("k",)
    assert set(varying.identifiable["y"]) == {"k", "b", "c"}
    assert varying.inputs == "time_varying" and varying.to_json()["inputs"] == "time_varying"
    assert "generic time courses" in varying.assumption and "u' = 0" in const.assumption


@pytest.mark.parametrize("system", [LINEAR_QUADRATIC, UPTAKE], ids=lambda s: s.name)
@pytest.mark.parametrize("known_x0", [True, False], ids=["x0-known", "x0-unknown"])
@pytest.mark.parametrize("inputs", ["constant", "time_varying"])
def test_matches_symbolic_extended_lie_derivatives(system: SymbolicSystem, known_x0: bool, inputs: str) -> None:
    result = structural_identifiability(system, initial_conditions="known" if known_x0 else "unknown",
                                        inputs=inputs, rng=np.random.default_rng(3))
    order = len(system.states) + len(system.parameters) + 1
    reference = _lie_reference(system, known_x0, inputs == "time_varying", order)
    assert set(result.identifiable["y"]) == reference


def test_known_values_are_named_in_the_assumption_text() -> None:
    r = structural_identifiability(LINEAR_QUADRATIC, initial_conditions="known", inputs="time_varying",
                                   known_values={"u": 0, "x": 0})
    assert r.identifiable["y"] == ()  # x stays 0 without input: nothing can be learnt
    assert "x(0) = 0" in r.assumption and "u = 0 held constant" in r.assumption
    r = structural_identifiability(LINEAR_QUADRATIC, initial_conditions="known", known_values={"u": 0.5})
    assert "u = 1/2" in r.assumption and "generic nonzero" not in r.assumption
    r = structural_identifiability(LINEAR_QUADRATIC, known_values={"x": 2})
    assert "initial conditions unknown" in r.assumption and "analysed at x(0) = 2" in r.assumption


def test_an_input_held_at_a_known_value_is_constant_in_the_time_course_mode() -> None:
    fixed = structural_identifiability(UPTAKE, inputs="time_varying", known_values={"u": 3})
    const = structural_identifiability(UPTAKE, known_values={"u": 3})
    np.testing.assert_array_equal(fixed.m_id, const.m_id)
    assert fixed.rank_history == const.rank_history


def test_case_study_known_initial_conditions_identify_more() -> None:
    unknown = IdentifiabilityAssumption().analyse(fedbatch().to_symbolic())
    known = IdentifiabilityAssumption("known").analyse(fedbatch().to_symbolic())
    assert (known.m_id >= unknown.m_id).all() and known.m_id.sum() > unknown.m_id.sum()
    assert unknown.assumption.startswith("initial conditions unknown")
    assert known.assumption.startswith("initial conditions known")


def test_study_setting_round_trips_and_drives_the_computed_m_id() -> None:
    raw = {"model": "fedbatch", "identifiability": {"initial_conditions": ["m_P"], "inputs": "time_varying",
                                                      "known_values": {"m_P": 0}}}
    config = StudyConfig.from_json(raw)
    assert config.identifiability == IdentifiabilityAssumption(("m_P",), "time_varying", (("m_P", 0.0),))
    assert StudyConfig.from_json(config.to_json()) == config
    m_id, text = config.computed_m_id()
    reference = structural_identifiability(fedbatch().to_symbolic(), initial_conditions=["m_P"],
                                           inputs="time_varying", known_values={"m_P": 0},
                                           rng=np.random.default_rng(0))
    np.testing.assert_array_equal(m_id, reference.m_id)
    assert text == reference.assumption and "m_P(0) = 0" in text
    assert StudyConfig.default().to_json()["identifiability"] == {
        "initial_conditions": "unknown", "inputs": "constant", "known_values": {}}


@pytest.mark.parametrize(("setting", "field"), [
    ({"initial_conditions": "sometimes"}, "identifiability.initial_conditions"),
    ({"initial_conditions": ["c_S"]}, "identifiability.initial_conditions"),
    ({"inputs": "wiggly"}, "identifiability.inputs"),
    ({"known_values": {"nope": 1.0}}, "identifiability.known_values.nope"),
    ({"known_values": {"m_P": "0"}}, "identifiability.known_values.m_P"),
    ({"known_values": {"m_P": float("inf")}}, "identifiability.known_values.m_P"),
    ({"guess": True}, "identifiability.guess"),
    ([1, 2], "identifiability"),
])
def test_bad_settings_name_the_field(setting: object, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        StudyConfig.from_json({"model": "fedbatch", "identifiability": setting})
    assert info.value.field == field


def test_with_model_keeps_the_assumption_for_the_symbols_that_remain() -> None:
    config = StudyConfig(model=fedbatch(), noise=NoiseModel.case_study(),
                         identifiability=IdentifiabilityAssumption("known", "time_varying", (("m_P", 0.0),)))
    spec = fedbatch()
    other = config.with_model(spec)
    assert other.identifiability == config.identifiability and other.m_id == "computed"


def test_a_negative_known_value_of_a_non_negative_state_is_refused() -> None:
    with pytest.raises(ConfigError) as info:
        StudyConfig.from_json({"model": "fedbatch", "identifiability": {"known_values": {"m_P": -1.0}}})
    assert info.value.field == "identifiability.known_values.m_P" and "non-negative" in info.value.message


@pytest.mark.parametrize("term", ["sqrt(c_S)", "abs(c_S - 1)", "min(c_S, 50)", "max(c_S, 0.5)"])
def test_a_model_the_rank_test_cannot_analyse_gets_the_conservative_m_id(term: str) -> None:
    """Such a model simulates and has sensitivities (tests/core/test_functions_simulate.py); its jobs must
    run, with no output tightening any parameter, and the text must say why."""
    data = fedbatch().to_json()
    data["rates"] = {**data["rates"], "r_X": f"mu_maxX*{term}/(c_S + K_SX)*K_PX/(c_P + K_PX)"}
    spec = ModelSpec.from_json(data)
    with pytest.raises(ValueError, match="unsupported term"):
        structural_identifiability(spec.to_symbolic())
    m_id, text = StudyConfig(model=spec, noise=NoiseModel.case_study()).computed_m_id()
    assert m_id.shape == (3, 8) and m_id.dtype == np.int8 and not m_id.any()
    assert text.startswith("not analysed (unsupported term") and "prior bounds kept" in text
