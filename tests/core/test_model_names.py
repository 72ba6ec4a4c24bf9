"""Names biologists use (S, N, I, E, Q, O, pi) are ordinary names, end to end: simulation against a
hand-written scipy reference, sensitivities against finite differences, structural identifiability
and the effect library; a name that is refused says which rule refused it."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from igbt_core.discovery import EFFECTS, apply_effect
from igbt_core.discovery.structure import roles
from igbt_core.errors import ExpressionError, SpecError
from igbt_core.identifiability import structural_identifiability
from igbt_core.models import ModelSpec, parse_expression
from igbt_core.models.spec import name_fault
from igbt_core.simulate import Experiment, SimOptions, simulate

# states S, X, E, V; parameters I, N, Q; input O (feed, L/h); constant pi (feed glucose, g/L)
NAMES = {"S": "m_S", "X": "m_X", "E": "m_E", "V": "vol", "I": "mu_max", "N": "K_S", "Q": "K_E", "O": "u_F",
         "pi": "c_in"}


def _spec(names: dict[str, str]) -> ModelSpec:
    n = names
    return ModelSpec.from_json({
        "name": "yeast",
        "states": [{"name": n[s], "unit": "g"} for s in ("S", "X", "E", "V")],
        "parameters": [{"name": n["I"], "lower": 0.01, "upper": 2.0}, {"name": n["N"], "lower": 0.01, "upper": 10.0},
                       {"name": n["Q"], "lower": 0.1, "upper": 100.0}],
        "inputs": [n["O"]],
        "constants": {n["pi"]: 100.0},
        "rates": {"c_S": f"{n['S']}/{n['V']}", "c_E": f"{n['E']}/{n['V']}",
                  "mu": f"{n['I']}*c_S/({n['N']} + c_S)*{n['Q']}/({n['Q']} + c_E)"},
        "derivatives": {n["S"]: f"-2*mu*{n['X']} + {n['O']}*{n['pi']}", n["X"]: f"mu*{n['X']}",
                        n["E"]: f"0.9*mu*{n['X']}", n["V"]: n["O"]},
        "outputs": {"c_S": f"{n['S']}/{n['V']}", "c_X": f"{n['X']}/{n['V']}", "c_E": f"{n['E']}/{n['V']}"},
    })


BIOLOGIST = _spec({k: k for k in NAMES})
PLAIN = _spec(NAMES)
THETA = np.array([0.4, 0.5, 5.0])  # I (1/h), N (g/L), Q (g/L)
T_OUT = (0.5, 1.0, 2.0, 3.0, 4.5, 6.0, 7.0, 8.0)
FEED = [[2.0, 6.0, 0.05]]  # O = 0.05 L/h between t = 2 and 6 h


def _experiment(names: dict[str, str]) -> Experiment:
    x0 = {"S": 5.0, "X": 0.5, "E": 0.0, "V": 1.0}
    return Experiment(id="e", initial_state={names[k]: v for k, v in x0.items()}, t_end=8.0, t_out=T_OUT,
                      inputs={names["O"]: FEED})


def _reference(theta: np.ndarray) -> np.ndarray:
    """The same model written by hand, integrated by scipy's Radau between the feed switches."""
    mu_max, K_S, K_E = theta

    def f(t: float, x: np.ndarray, feed: float) -> list[float]:
        S, X, E, V = x
        c_S, c_E = S / V, E / V
        mu = mu_max * c_S / (K_S + c_S) * K_E / (K_E + c_E)
        return [-2 * mu * X + feed * 100.0, mu * X, 0.9 * mu * X, feed]

    x = np.array([5.0, 0.5, 0.0, 1.0])
    out = []
    for a, b, feed in ((0.0, 2.0, 0.0), (2.0, 6.0, 0.05), (6.0, 8.0, 0.0)):
        t_eval = [t for t in T_OUT if a < t <= b]
        sol = solve_ivp(f, (a, b), x, method="Radau", args=(feed,), rtol=1e-12, atol=1e-14, dense_output=True)
        assert sol.success
        out += [sol.sol(t) for t in t_eval]
        x = sol.y[:, -1]
    X = np.array(out)
    return np.stack([X[:, 0] / X[:, 3], X[:, 1] / X[:, 3], X[:, 2] / X[:, 3]], axis=1)


def test_biologists_names_are_legal() -> None:
    assert BIOLOGIST.state_names == ("S", "X", "E", "V")
    assert BIOLOGIST.parameter_names == ("I", "N", "Q")
    assert BIOLOGIST.inputs == ("O",) and set(BIOLOGIST.constants) == {"pi"}
    for name in ("S", "N", "I", "E", "Q", "O", "pi", "match", "case", "type"):
        assert name_fault(name) is None, name


def test_names_are_symbols_not_sympy_constants() -> None:
    sym = BIOLOGIST.to_symbolic()
    atoms = set().union(*(e.atoms(sp.Symbol) for e in sym.rhs + sym.outputs))
    assert {a.name for a in atoms} == {"S", "X", "E", "V", "I", "N", "Q", "O", "pi"}
    for expr in sym.rhs + sym.outputs:
        assert not expr.has(sp.E, sp.I, sp.pi, sp.S.NaN)
    scope = {n: sp.Symbol(n, real=True) for n in ("E", "I", "pi")}
    assert parse_expression("E*I + pi", scope) == scope["E"] * scope["I"] + scope["pi"]
    assert parse_expression("exp(1)", scope) == sp.E  # the constant e only as exp(1)


def test_simulation_matches_a_handwritten_scipy_reference() -> None:
    res = simulate(BIOLOGIST, THETA, [_experiment({k: k for k in NAMES})],
                   options=SimOptions(rtol=1e-10, atol=1e-12))
    assert res.status[0, 0] == 0
    assert res.output_names == ("c_S", "c_X", "c_E")
    np.testing.assert_allclose(res.y[0, 0], _reference(THETA), rtol=1e-7, atol=1e-9)


def test_names_do_not_change_the_numbers() -> None:
    opts = SimOptions(rtol=1e-10, atol=1e-12)
    a = simulate(BIOLOGIST, THETA, [_experiment({k: k for k in NAMES})], sensitivities=True, options=opts)
    b = simulate(PLAIN, THETA, [_experiment(NAMES)], sensitivities=True, options=opts)
    np.testing.assert_allclose(a.y, b.y, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(a.dy, b.dy, rtol=1e-10, atol=1e-12)


def test_sensitivities_match_central_differences() -> None:
    exp = _experiment({k: k for k in NAMES})
    opts = SimOptions(rtol=1e-11, atol=1e-13)
    res = simulate(BIOLOGIST, THETA, [exp], sensitivities=True, options=opts)
    assert res.status[0, 0] == 0
    for j in range(len(THETA)):
        h = 1e-5 * THETA[j]
        up, down = THETA.copy(), THETA.copy()
        up[j] += h
        down[j] -= h
        y = simulate(BIOLOGIST, np.stack([up, down]), [exp], options=opts).y
        fd = (y[0, 0] - y[1, 0]) / (2 * h)
        np.testing.assert_allclose(res.dy[0, 0, :, :, j], fd, rtol=2e-5, atol=1e-8)


def test_structural_identifiability_is_the_same_under_other_names() -> None:
    a = structural_identifiability(BIOLOGIST.to_symbolic(), rng=np.random.default_rng(0))
    b = structural_identifiability(PLAIN.to_symbolic(), rng=np.random.default_rng(0))
    assert a.parameters == ("I", "N", "Q") and a.outputs == ("c_S", "c_X", "c_E")
    np.testing.assert_array_equal(a.m_id, b.m_id)
    assert a.ranks == b.ranks
    assert a.identifiable_joint == tuple(NAMES_INV[p] for p in b.identifiable_joint)
    known = structural_identifiability(BIOLOGIST.to_symbolic(), initial_conditions="known")
    assert set(known.identifiable_joint) == {"I", "N", "Q"}


NAMES_INV = {v: k for k, v in NAMES.items()}


def test_effect_library_finds_targets_by_structure() -> None:
    assert roles(BIOLOGIST) == {"biomass": ["X"], "substrates": ["S"], "products": ["E"], "growth_rates": ["mu"]}
    assert EFFECTS["death"].targets(BIOLOGIST) == ["X"]
    assert EFFECTS["maintenance"].targets(BIOLOGIST) == ["S"]
    assert EFFECTS["growth_associated_product"].targets(BIOLOGIST) == ["E"]
    new = apply_effect(BIOLOGIST, "haldane", "mu")  # re-printed expressions keep E, I, N, Q, pi as names
    again = ModelSpec.from_json(new.to_json())
    assert again.kernel_hash() == new.kernel_hash()
    res = simulate(again, np.append(THETA, 1e5), [_experiment({k: k for k in NAMES})],
                   options=SimOptions(rtol=1e-10, atol=1e-12))
    base = simulate(BIOLOGIST, THETA, [_experiment({k: k for k in NAMES})], options=SimOptions(rtol=1e-10, atol=1e-12))
    np.testing.assert_allclose(res.y, base.y, rtol=1e-3)  # K_IS at its neutral upper bound: nearly the base


@pytest.mark.parametrize(
    ("name", "rule"),
    [
        ("exp", "'exp' is a function of the expression language"),
        ("max", "'max' is a function of the expression language"),
        ("t", "'t' is the time variable"),
        ("lambda", "'lambda' is a Python keyword"),
        ("None", "'None' is a Python keyword"),
        ("2x", "names must match"),
        ("_x", "names must match"),
        ("c-S", "names must match"),
        ("x" * 41, "names must match"),
        ("S\n", "names must match"),
    ],
)
def test_a_refused_name_says_which_rule_refused_it(name: str, rule: str) -> None:
    data = BIOLOGIST.to_json()
    data["parameters"][0]["name"] = name
    data["rates"]["mu"] = data["rates"]["mu"].replace("I*", "1*")
    with pytest.raises(SpecError) as info:
        ModelSpec.from_json(data)
    assert info.value.field == f"parameters.{name}"
    assert info.value.token == name
    assert rule in info.value.message


def test_a_non_string_name_is_refused_naming_the_field() -> None:
    data = BIOLOGIST.to_json()
    data["inputs"] = [3]
    with pytest.raises(SpecError) as info:
        ModelSpec.from_json(data)
    assert info.value.field == "inputs.3" and "strings" in info.value.message


@pytest.mark.parametrize("text", ["sqrt(-1)", "(-1)**0.5", "log(-1)", "abs(log(-2))", "E*sqrt(-4)"])
def test_complex_values_are_rejected_not_confused_with_names(text: str) -> None:
    scope = {"E": sp.Symbol("E", real=True)}
    with pytest.raises(ExpressionError, match=r"complex (or undefined )?value"):
        parse_expression(text, scope, field="rates.r")


def test_names_the_generated_kernels_use_themselves_are_renamed_there() -> None:
    """States called x, p, w, J, parameters math, range, y, …: the kernels' own identifiers."""
    kernelish = {"S": "x", "X": "p", "E": "w", "V": "J", "I": "math", "N": "range", "Q": "y", "O": "v", "pi": "dx"}
    spec = _spec(kernelish)
    opts = SimOptions(rtol=1e-10, atol=1e-12)
    a = simulate(spec, THETA, [_experiment(kernelish)], sensitivities=True, options=opts)
    b = simulate(PLAIN, THETA, [_experiment(NAMES)], sensitivities=True, options=opts)
    assert a.status[0, 0] == 0
    np.testing.assert_allclose(a.y, b.y, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(a.dy, b.dy, rtol=1e-10, atol=1e-12)
