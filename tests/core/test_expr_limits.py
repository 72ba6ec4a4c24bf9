"""Issue 14, item 1: the parser's cost is bounded. Numbers that sympy would fold exactly (towers of
powers, powers distributed over a coefficient, nested powers combined) are refused *before* they
are computed, with the field named; complex constants are refused at parse time; a chain of rates
that grows exponentially when substituted is refused without being expanded."""

from __future__ import annotations

import time

import pytest
import sympy as sp

from igbt_core.models import ModelSpec, SpecError, fedbatch
from igbt_core.models.expr import LIMITS, ExpressionError, parse_expression, rational_bits, tree_size

KQ, MX = sp.symbols("kq m_X", real=True)
SYMS = {"kq": KQ, "m_X": MX}

#: each of these made sympy compute an exact number with up to 2^30 bits (13.6 s under the GIL)
BOMBS = [
    "kq*m_X*((((((((2)**16)**16)**16)**16)**16)**16)**16)**4",  # the probe's expression
    "kq*m_X*(((((((((2)**16)**16)**16)**16)**16)**16)**16)**16)**16",  # one level more (> 60 s before)
    "kq*((((((((m_X*2)**16)**16)**16)**16)**16)**16)**16)",  # the power distributed over a coefficient
    "kq*m_X*((((((((1 + 1/3)**16)**16)**16)**16)**16)**16)**16)",  # a rational near 1: huge numerator/denominator
    "kq*(((((((((m_X + 1/3)**16)**16)**16)**16)**16)**16)**16))",  # nested powers combined: exponent 16^7
    "kq*m_X*exp(exp(exp(exp(10))))",
    "kq*m_X*(1e300*1e300)",
    "kq*m_X*exp(690)*exp(690)",
    "kq*m_X*1e301",
    "kq*m_X*1e300*1e300",
]


def _cpu_time_of_parse(text: str) -> tuple[float, BaseException | None]:
    t0 = time.thread_time()
    try:
        parse_expression(text, SYMS, field="custom.expression")
    except ExpressionError as exc:
        return time.thread_time() - t0, exc
    return time.thread_time() - t0, None


@pytest.mark.parametrize("text", BOMBS)
def test_bombs_are_refused_in_milliseconds_naming_the_field(text: str) -> None:
    cpu, exc = _cpu_time_of_parse(text)
    assert isinstance(exc, ExpressionError), f"{text} was accepted"
    assert exc.field == "custom.expression"
    assert cpu < 0.25, f"{text}: {cpu:.3f} s of CPU"  # ~1 ms warm, ~75 ms on sympy's first call; 13.6 s before


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("m_X*(2**16)**16", MX * sp.Integer(2) ** 256),  # 78 digits: folded exactly, allowed
        ("m_X*1e-300", MX / sp.Integer(10) ** 300),
        ("m_X*1e300", MX * sp.Integer(10) ** 300),
        ("(m_X**4)**4", MX**16),
        ("(m_X**2)**0.5", sp.Abs(MX)),
        ("kq*exp(690)", KQ * sp.exp(690)),
        ("kq*exp(1000*m_X)", KQ * sp.exp(1000 * MX)),  # not a constant: allowed (its simulation may fail)
        ("2**0.5*m_X", sp.sqrt(2) * MX),
        ("sqrt(4)*m_X", 2 * MX),
        ("log(0.5)*m_X", sp.log(sp.Rational(1, 2)) * MX),
    ],
)
def test_large_but_bounded_numbers_still_parse_exactly(text: str, expected: sp.Expr) -> None:
    assert parse_expression(text, SYMS) == expected


@pytest.mark.parametrize(
    "text",
    ["sqrt(-1)*kq*m_X", "(-8)**(1/3)*m_X", "(-2)**0.3*kq*m_X", "(-1)**0.5*m_X", "log(-2)*m_X", "log(0)*m_X",
     "min(-1, 2)**0.5*m_X", "sqrt(1 - 2)*m_X", "tanh(-1)**0.5*m_X"],
)
def test_complex_or_undefined_constants_are_refused_at_parse_time(text: str) -> None:
    with pytest.raises(ExpressionError) as info:
        parse_expression(text, SYMS, field="custom.expression")
    assert info.value.field == "custom.expression"
    assert "complex" in info.value.message or "undefined" in info.value.message or "zero" in info.value.message


def test_tree_size_counts_shared_subtrees_without_expanding_them() -> None:
    a = MX + 1
    for _ in range(60):  # a DAG of ~120 distinct nodes whose tree has ~2^60 nodes
        a = (a + 1) * (a + 2)
    t0 = time.thread_time()
    assert tree_size(a, 10_000) == 10_001
    assert time.thread_time() - t0 < 0.05
    small = (MX + 1) * (MX + 2)
    assert tree_size(small, 10_000) == sum(1 for _ in sp.preorder_traversal(small))


def test_rational_bits() -> None:
    assert rational_bits(MX * sp.Integer(2) ** 100 / 3) == 101
    assert rational_bits(MX + KQ) == 0


def test_a_chain_of_rates_that_explodes_when_substituted_is_refused_quickly() -> None:
    j = fedbatch().to_json()
    rates, prev = dict(j["rates"]), "m_X"
    for k in range(40):
        rates[f"z{k}"] = f"({prev} + 1)*({prev} + 2)"
        prev = f"z{k}"
    j["rates"] = rates
    j["derivatives"] = {**j["derivatives"], "m_X": j["derivatives"]["m_X"] + f" + 1e-9*{prev}"}
    t0 = time.thread_time()
    with pytest.raises(SpecError) as info:
        ModelSpec.from_json(j).validate()
    assert info.value.field.startswith("rates.z")
    assert time.thread_time() - t0 < 5.0  # bounded (each rate is checked as it is parsed), not 2^40


def test_limits_are_documented_in_the_parser() -> None:
    assert LIMITS["max_log10"] == 300 and LIMITS["max_abs_exponent"] == 16


def test_a_chain_of_numeric_rates_is_evaluated_on_the_dag_not_the_tree() -> None:
    """Numbers sympy does not fold (sums of exps) nested through rates: sympy's evalf walks the tree
    (2^k nodes at level k; 219 s to refuse level 9 before), the parser's float values use the DAG."""
    j = fedbatch().to_json()
    rates = {**j["rates"], "z0": "exp(1) + exp(0.5)"}
    for k in range(1, 40):
        rates[f"z{k}"] = f"(z{k - 1} + exp(0.1))*(z{k - 1} + exp(0.2))/1000"
    j["rates"] = rates
    t0 = time.thread_time()
    with pytest.raises(SpecError) as info:
        ModelSpec.from_json(j).validate()
    assert info.value.field.startswith("rates.z")
    assert time.thread_time() - t0 < 5.0


def test_a_symbolic_complex_result_is_refused() -> None:
    with pytest.raises(ExpressionError, match="complex"):
        parse_expression("sqrt(-4*m_X**2)*kq", SYMS, field="custom.expression")  # sympy: 2*I*Abs(m_X)
