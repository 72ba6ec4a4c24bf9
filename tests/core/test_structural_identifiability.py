"""Structural identifiability (STRIKE-GOLDD rank test over Z/p): case study and analytic models."""

from __future__ import annotations

import json
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp

from igbt_core.identifiability import (
    PRIME,
    IdentifiabilityResult,
    identifiability_matrix,
    rank_mod_p,
    structural_identifiability,
)
from igbt_core.models.symbolic import SymbolicSystem

PARAMS = ("Y_SX", "mu_maxX", "K_SX", "K_PX", "Y_SP", "mu_maxP", "k_m", "k_i")
# The paper's Table III (M_id): parameters identifiable from each output alone.
TABLE_III = {
    "c_S": {"mu_maxX", "K_SX", "k_m", "k_i"},
    "c_X": {"Y_SX", "mu_maxX", "K_SX", "k_m", "k_i"},
    "c_P": {"K_PX", "Y_SP", "mu_maxP", "k_m", "k_i"},
}
# Our result for c_P (unknown ICs): see docs/identifiability.md, "the c_P column".
C_P_UNKNOWN_ICS = {"mu_maxX", "K_SX", "K_PX", "Y_SP", "k_m", "k_i"}


def _system(states, params, rhs, outputs, *, inputs=(), constants=(), names=None, name="test"):
    return SymbolicSystem(
        name=name,
        states=tuple(states),
        parameters=tuple(params),
        inputs=tuple(inputs),
        constants=tuple(constants),
        rhs=tuple(rhs),
        output_names=tuple(names or [f"y{i}" for i in range(len(outputs))]),
        outputs=tuple(outputs),
        nonnegative=(True,) * len(states),
    )


def fedbatch() -> SymbolicSystem:
    """The paper's candidate model, eqs 11-17."""
    m_S, m_X, m_P, V = sp.symbols("m_S m_X m_P V")
    Y_SX, mu_maxX, K_SX, K_PX, Y_SP, mu_maxP, k_m, k_i = sp.symbols(PARAMS)
    u_S, c_S_in = sp.symbols("u_S c_S_in")
    c_S, c_X, c_P = m_S / V, m_X / V, m_P / V
    r_X = mu_maxX * c_S / (c_S + K_SX) * K_PX / (c_P + K_PX)
    r_P = mu_maxP * c_S / (k_m + c_S + c_S**2 / k_i)
    rhs = ((-Y_SP * r_P - Y_SX * r_X) * m_X + u_S * c_S_in, r_X * m_X, r_P * m_X, u_S)
    return _system(
        (m_S, m_X, m_P, V),
        (Y_SX, mu_maxX, K_SX, K_PX, Y_SP, mu_maxP, k_m, k_i),
        rhs,
        (c_S, c_X, c_P),
        inputs=(u_S,),
        constants=(c_S_in,),
        names=("c_S", "c_X", "c_P"),
        name="fedbatch",
    )


@pytest.fixture(scope="module")
def case_study() -> SymbolicSystem:
    return fedbatch()


def _ident(result: IdentifiabilityResult, output: str = "y0") -> set[str]:
    return set(result.identifiable[output])


# --------------------------------------------------------------------------------------------
# Case study
# --------------------------------------------------------------------------------------------


def test_case_study_unknown_ics_reproduces_table_iii_for_c_S_and_c_X(case_study):
    result = structural_identifiability(case_study)
    print(f"\ncase study, unknown ICs: {result.seconds * 1e3:.1f} ms\n{result.m_id}")
    assert result.parameters == PARAMS
    assert result.outputs == ("c_S", "c_X", "c_P")
    assert _ident(result, "c_S") == TABLE_III["c_S"]
    assert _ident(result, "c_X") == TABLE_III["c_X"]
    # c_P differs from Table III: the scaling symmetry below hides mu_maxP (and Y_SX)
    assert _ident(result, "c_P") == C_P_UNKNOWN_ICS
    assert result.ranks == {"c_S": 10, "c_X": 11, "c_P": 11}  # 12 unknowns: 2 resp. 1 symmetries
    assert result.n_derivatives == {"c_S": 11, "c_X": 12, "c_P": 12}
    assert all(result.converged.values())
    assert set(result.identifiable_joint) == set(PARAMS) and result.rank_joint == 12
    assert result.observable_states == {"c_S": ("m_S", "V"), "c_X": ("m_S", "m_X", "V"), "c_P": ("m_S", "m_P", "V")}
    expected = np.array([[int(p in result.identifiable[o]) for p in PARAMS] for o in result.outputs], dtype=np.int8)
    assert result.m_id.dtype == np.int8 and result.m_id.shape == (3, 8)
    np.testing.assert_array_equal(result.m_id, expected)
    assert result.assumption.startswith("initial conditions unknown (STRIKE-GOLDD default)")
    assert result.known_states == ()


def test_case_study_known_ics_everything_identifiable(case_study):
    result = structural_identifiability(case_study, initial_conditions="known")
    print(f"\ncase study, known ICs: {result.seconds * 1e3:.1f} ms\n{result.m_id}")
    np.testing.assert_array_equal(result.m_id, np.ones((3, 8), dtype=np.int8))
    assert result.ranks == {"c_S": 8, "c_X": 8, "c_P": 8}
    # h itself has no θ-gradient; each Lie derivative adds one rank, so 8 of them are needed
    assert result.n_derivatives == {"c_S": 8, "c_X": 8, "c_P": 8}
    assert result.rank_history["c_S"] == (0, 1, 2, 3, 4, 5, 6, 7, 8)
    assert result.known_states == ("m_S", "m_X", "m_P", "V")
    assert result.unknowns == PARAMS


def test_case_study_builtin_spec_agrees():
    builtin = pytest.importorskip("igbt_core.models.builtin")
    system = builtin.get_builtin("fedbatch").to_symbolic()
    ours = structural_identifiability(fedbatch())
    theirs = structural_identifiability(system, known_values={"c_S_in": 200.0})
    assert theirs.parameters == ours.parameters
    np.testing.assert_array_equal(theirs.m_id, ours.m_id)
    assert theirs.ranks == ours.ranks


def test_output_subset(case_study):
    result = structural_identifiability(case_study, outputs=["c_P"])
    assert result.outputs == ("c_P",) and result.m_id.shape == (1, 8)
    assert _ident(result, "c_P") == C_P_UNKNOWN_ICS
    assert set(result.identifiable_joint) == C_P_UNKNOWN_ICS
    with pytest.raises(ValueError, match="unknown outputs"):
        structural_identifiability(case_study, outputs=["c_Q"])


def _transformed(system: SymbolicSystem, mapping: dict[str, sp.Expr]) -> tuple[list[sp.Expr], list[sp.Expr]]:
    subs = {s: mapping[s.name] for s in system.states + system.parameters if s.name in mapping}
    return [f.xreplace(subs) for f in system.rhs], [h.xreplace(subs) for h in system.outputs]


def test_c_P_scaling_symmetry_by_substitution(case_study):
    """m_X -> λ m_X, Y_SX -> Y_SX/λ, mu_maxP -> mu_maxP/λ maps solutions to solutions, fixing c_S, c_P."""
    lam = sp.Symbol("lambda", positive=True)
    sym = {s.name: s for s in case_study.states + case_study.parameters}
    mapping = {"m_X": lam * sym["m_X"], "Y_SX": sym["Y_SX"] / lam, "mu_maxP": sym["mu_maxP"] / lam}
    rhs, outs = _transformed(case_study, mapping)
    f = dict(zip(case_study.state_names, case_study.rhs, strict=True))
    new = dict(zip(case_study.state_names, rhs, strict=True))
    assert sp.simplify(new["m_S"] - f["m_S"]) == 0
    assert sp.simplify(new["m_X"] - lam * f["m_X"]) == 0  # (λ m_X)' = λ m_X'
    assert sp.simplify(new["m_P"] - f["m_P"]) == 0
    assert sp.simplify(new["V"] - f["V"]) == 0
    c_S, c_X, c_P = case_study.outputs
    assert sp.simplify(outs[0] - c_S) == 0 and sp.simplify(outs[2] - c_P) == 0
    assert sp.simplify(outs[1] - lam * c_X) == 0  # c_X sees the scaling, so it identifies Y_SX
    result = structural_identifiability(case_study)
    assert {"Y_SX", "mu_maxP"}.isdisjoint(result.identifiable["c_P"])
    assert {"Y_SX", "mu_maxP"}.isdisjoint(result.identifiable["c_S"])


def test_c_X_scaling_symmetry_by_substitution(case_study):
    """m_P -> λ m_P, K_PX -> λ K_PX, mu_maxP -> λ mu_maxP, Y_SP -> Y_SP/λ fixes c_S and c_X."""
    lam = sp.Symbol("lambda", positive=True)
    sym = {s.name: s for s in case_study.states + case_study.parameters}
    mapping = {
        "m_P": lam * sym["m_P"],
        "K_PX": lam * sym["K_PX"],
        "mu_maxP": lam * sym["mu_maxP"],
        "Y_SP": sym["Y_SP"] / lam,
    }
    rhs, outs = _transformed(case_study, mapping)
    scale = {"m_S": 1, "m_X": 1, "m_P": lam, "V": 1}
    for name, f, g in zip(case_study.state_names, case_study.rhs, rhs, strict=True):
        assert sp.simplify(g - scale[name] * f) == 0, name
    assert sp.simplify(outs[0] - case_study.outputs[0]) == 0
    assert sp.simplify(outs[1] - case_study.outputs[1]) == 0
    result = structural_identifiability(case_study)
    assert {"K_PX", "Y_SP", "mu_maxP"}.isdisjoint(result.identifiable["c_X"])


# --------------------------------------------------------------------------------------------
# Models with analytic answers
# --------------------------------------------------------------------------------------------


def test_sum_of_rates_only_the_sum_is_identifiable():
    x, a, b = sp.symbols("x a b")
    system = _system([x], [a, b], [-(a + b) * x], [x])
    result = structural_identifiability(system)
    assert _ident(result) == set()
    assert result.ranks["y0"] == 2 and result.unknowns == ("x(0)", "a", "b")
    assert result.observable_states["y0"] == ("x",)
    matrix, labels = identifiability_matrix(system, "y0", 4)
    assert rank_mod_p(matrix) == 2
    e_sum = np.array([[0, 1, 1]])  # d(a + b) is in the row space, d(a) is not
    assert rank_mod_p(np.vstack([matrix, e_sum])) == 2
    assert rank_mod_p(np.vstack([matrix, [[0, 1, 0]]])) == 3


def test_output_scaling_symmetry():
    x1, k, c = sp.symbols("x1 k c")
    system = _system([x1], [k, c], [-k * x1], [c * x1])
    unknown = structural_identifiability(system)
    assert _ident(unknown) == {"k"} and unknown.ranks["y0"] == 2
    known = structural_identifiability(system, initial_conditions="known")
    assert _ident(known) == {"k", "c"} and known.ranks["y0"] == 2
    listed = structural_identifiability(system, initial_conditions=["x1"])
    assert listed.identifiable == known.identifiable and listed.known_states == ("x1",)
    with pytest.raises(ValueError, match="unknown states"):
        structural_identifiability(system, initial_conditions=["x9"])
    with pytest.raises(ValueError, match="initial_conditions"):
        structural_identifiability(system, initial_conditions="sometimes")


def _two_compartment(with_k02: bool) -> SymbolicSystem:
    x1, x2, k01, k02, k12, k21, V, u = sp.symbols("x1 x2 k01 k02 k12 k21 V u")
    loss = k02 if with_k02 else 0
    rhs = [-(k01 + k21) * x1 + k12 * x2 + u, k21 * x1 - (loss + k12) * x2]
    params = [k01, k02, k12, k21, V] if with_k02 else [k01, k12, k21, V]
    return _system([x1, x2], params, rhs, [x1 / V], inputs=[u])


def test_two_compartment_classic_results():
    """Zero (known) initial state, known input into compartment 1, y = x1/V."""
    zero = {"x1": 0, "x2": 0}
    both = structural_identifiability(_two_compartment(True), initial_conditions="known", known_values=zero)
    assert _ident(both) == {"V"} and both.ranks["y0"] == 4  # 4 transfer-function coefficients, 5 unknowns
    no_k02 = structural_identifiability(_two_compartment(False), initial_conditions="known", known_values=zero)
    assert _ident(no_k02) == {"k01", "k12", "k21", "V"} and no_k02.ranks["y0"] == 4


def test_two_compartment_other_initial_conditions():
    """Generic known x0 ≠ 0 adds information; unknown x0 with a constant input removes some."""
    known = structural_identifiability(_two_compartment(True), initial_conditions="known")
    assert _ident(known) == {"k01", "k02", "k12", "k21", "V"}
    # unknown x0, constant u: y = A e^{λ1 t} + B e^{λ2 t} + u/(k01 V) only fixes λ1 + λ2, λ1 λ2, k01 V
    unknown = structural_identifiability(_two_compartment(False))
    assert _ident(unknown) == set() and unknown.ranks["y0"] == 5 and len(unknown.unknowns) == 6


def test_michaelis_menten():
    x, Vm, Km = sp.symbols("x Vm Km")
    result = structural_identifiability(_system([x], [Vm, Km], [-Vm * x / (Km + x)], [x]))
    assert _ident(result) == {"Vm", "Km"} and result.ranks["y0"] == 3


def test_exp_term_and_relaxation():
    x, k, a = sp.symbols("x k a")
    system = _system([x], [k, a], [-k * sp.exp(-a * x) * x], [x])
    result = structural_identifiability(system)
    assert _ident(result) == {"k", "a"} and result.ranks["y0"] == 3
    assert "exp/log" in result.assumption
    # The extra-state relaxation w = exp(-a x), w(0) free, loses k (k w(0) is all that is seen)
    relaxed = structural_identifiability(system, transcendental="relaxed")
    assert _ident(relaxed) == {"a"}
    assert relaxed.unknowns == ("x(0)", "k", "a", "exp(-a*x)(0)")


def test_log_and_symbolic_power():
    x, r, K, n = sp.symbols("x r K n")
    gompertz = structural_identifiability(_system([x], [r, K], [r * x * sp.log(K / x)], [x]))
    assert _ident(gompertz) == {"r", "K"}
    power = structural_identifiability(_system([x], [r, n], [-r * x**n], [x]))
    assert _ident(power) == {"r", "n"}


@pytest.mark.parametrize(
    ("term", "name"), [(sp.Max(sp.Symbol("x"), sp.Symbol("k")), "Max"), (sp.Abs(sp.Symbol("x")), "Abs")]
)
def test_unsupported_terms_raise(term, name):
    x, k = sp.symbols("x k")
    with pytest.raises(ValueError, match=rf"unsupported term .*{name}"):
        structural_identifiability(_system([x], [k], [-k * term], [x]))


def test_algebraically_dependent_exps_raise():
    x, k, a = sp.symbols("x k a")
    system = _system([x], [k, a], [-k * sp.exp(-a * x) * x + sp.exp(1 - 2 * a * x)], [x])
    with pytest.raises(ValueError, match="algebraically dependent"):
        structural_identifiability(system)
    independent = _system([x], [k, a], [-k * sp.exp(-a * x) + sp.exp(-k * x)], [x])
    assert _ident(structural_identifiability(independent)) == {"k", "a"}


def test_non_integer_power_raises():
    x, k = sp.symbols("x k")
    with pytest.raises(ValueError, match=r"unsupported term sqrt\(x\)"):
        structural_identifiability(_system([x], [k], [-k * sp.sqrt(x)], [x]))


def test_vanishing_denominator_raises():
    x, k = sp.symbols("x k")
    system = _system([x], [k], [k / x], [x])
    with pytest.raises(ValueError, match="vanishes at t = 0"):
        structural_identifiability(system, initial_conditions="known", known_values={"x": 0})


# --------------------------------------------------------------------------------------------
# Exactness, determinism, cross-check against symbolic Lie derivatives
# --------------------------------------------------------------------------------------------


def test_float_coefficients_are_exact():
    x, k, u = sp.symbols("x k u")
    floats = _system([x], [k], [-0.5 * k * x**2 + 200.0 * u], [0.1 * x], inputs=[u])
    exact = _system([x], [k], [-k * x**2 / 2 + 200 * u], [x / 10], inputs=[u])
    values = {"x": 3, "k": Fraction(2, 7), "u": 5}
    a, _ = identifiability_matrix(floats, "y0", 5, values=values)
    b, _ = identifiability_matrix(exact, "y0", 5, values=values)
    np.testing.assert_array_equal(a, b)


def test_same_seed_same_result(case_study):
    a = structural_identifiability(case_study, rng=np.random.default_rng(7)).to_json()
    b = structural_identifiability(case_study, rng=np.random.default_rng(7)).to_json()
    a.pop("seconds"), b.pop("seconds")
    assert a == b
    c = structural_identifiability(case_study, rng=np.random.default_rng(8), n_points=1)
    assert c.identifiable == structural_identifiability(case_study).identifiable


def test_to_json_is_serialisable(case_study):
    data = structural_identifiability(case_study, initial_conditions=["V"]).to_json()
    text = json.dumps(data)
    keys = {"model", "outputs", "parameters", "identifiable", "m_id", "ranks", "n_derivatives", "assumption"}
    assert keys | {"seconds"} <= set(json.loads(text))
    assert data["m_id"] == [list(map(int, row)) for row in np.asarray(data["m_id"])]
    assert data["known_states"] == ["V"] and "known for V" in data["assumption"]


def _field(q: sp.Rational) -> int:
    return int(q.p) % PRIME * pow(int(q.q), -1, PRIME) % PRIME


def _symbolic_matrix(system: SymbolicSystem, order: int, values: dict[sp.Symbol, sp.Rational]) -> sp.Matrix:
    """∂(L_f^k h)/∂(x0, θ), k = 0..order, by sympy, at ``values`` (exact rationals)."""
    lie = system.outputs[0]
    unknowns = system.states + system.parameters
    rows = []
    for _ in range(order + 1):
        rows.append([sp.diff(lie, z).subs(values) for z in unknowns])
        lie = sp.expand(sum(sp.diff(lie, s) * f for s, f in zip(system.states, system.rhs, strict=True)))
    return sp.Matrix(rows)


@pytest.mark.parametrize("model", ["michaelis_menten", "two_compartment"])
def test_matches_symbolic_lie_derivatives(model):
    if model == "michaelis_menten":
        x, Vm, Km = sp.symbols("x Vm Km")
        system, order = _system([x], [Vm, Km], [-Vm * x / (Km + x)], [x]), 3
    else:
        system, order = _two_compartment(False), 6
    rng = np.random.default_rng(3)
    symbols = system.states + system.parameters + system.exogenous
    values = {s: sp.Rational(int(rng.integers(1, 30)), int(rng.integers(1, 30))) for s in symbols}
    symbolic = _symbolic_matrix(system, order, values)
    ours, labels = identifiability_matrix(
        system, "y0", order, values={s.name: Fraction(int(v.p), int(v.q)) for s, v in values.items()}
    )
    assert labels == tuple(f"{s}(0)" for s in system.state_names) + system.parameter_names
    np.testing.assert_array_equal(ours, np.array([[_field(e) for e in row] for row in symbolic.tolist()]))
    result = structural_identifiability(system)
    assert symbolic.rank() == rank_mod_p(ours) == result.ranks["y0"]
