"""The safe expression parser: correct translation and hostile input rejected with the token."""

import math

import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from igbt_core.models.expr import ExpressionError, parse_expression

X, Y = sp.symbols("x y", real=True)
SYMS = {"x": X, "y": Y}


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("x + y", X + Y),
        ("x*y - 2", X * Y - 2),
        ("x/y", X / Y),
        ("-x**2", -(X**2)),
        ("x**0.5", X ** sp.Rational(1, 2)),
        ("exp(-x)*log(y)", sp.exp(-X) * sp.log(Y)),
        ("sqrt(x) + tanh(y)", sp.sqrt(X) + sp.tanh(Y)),
        ("min(x, y)", sp.Min(X, Y)),
        ("max(x, 1, y)", sp.Max(X, 1, Y)),
        ("0.1*x", sp.Rational(1, 10) * X),
        ("1e-3 + x", sp.Rational(1, 1000) + X),
        ("+x", X),
    ],
)
def test_translates(text, expected):
    assert sp.simplify(parse_expression(text, SYMS) - expected) == 0


@pytest.mark.parametrize(
    ("text", "token"),
    [
        ("__import__('os').system('ls')", "__import__"),
        ("x.__class__", "x.__class__"),
        ("(lambda: 1)()", "lambda: 1"),
        ("z + 1", "z"),
        ("x if y else 1", "x if y else 1"),
        ("[x, y]", "[x, y]"),
        ("x @ y", "MatMult"),
        ("x // y", "FloorDiv"),
        ("x % y", "Mod"),
        ("open('f')", "open"),
        ("exp(x=1)", "exp"),
        ("'abc'", "'abc'"),
        ("True + x", "True"),
        ("x / 0", "0"),
        ("x / (1 - 1)", "1 - 1"),
        ("x ** 1000", "1000"),
        ("9 ** 9 ** 9", "9 ** 9"),
        ("2 ** -100", "-100"),
        ("exp(x, y)", "exp"),
        ("min(x)", "min"),
        ("x < y", "x < y"),
        ("not x", "Not"),
        ("f'{x}'", "f'{x}'"),
    ],
)
def test_rejects_with_token(text, token):
    with pytest.raises(ExpressionError) as info:
        parse_expression(text, SYMS, field="rates.r")
    assert info.value.field == "rates.r"
    assert token in info.value.token or token in str(info.value)
    assert "rates.r" in str(info.value)


def test_size_limits():
    with pytest.raises(ExpressionError, match="longer than"):
        parse_expression("x+" * 2000 + "x", SYMS)
    with pytest.raises(ExpressionError, match="nodes|deep"):
        parse_expression("+".join(["x"] * 400), SYMS)
    with pytest.raises(ExpressionError, match="deep"):
        parse_expression("(" * 60 + "x" + ")" * 60 + "*" + "-" * 60 + "x", SYMS)


def test_syntax_error_and_empty():
    with pytest.raises(ExpressionError, match="syntax"):
        parse_expression("x +", SYMS)
    with pytest.raises(ExpressionError, match="empty"):
        parse_expression("   ", SYMS)
    with pytest.raises(ExpressionError):
        parse_expression(3, SYMS)  # type: ignore[arg-type]


_ATOMS = st.sampled_from(["x", "y", "1", "2.5", "0.1", "3"])
_EXPRS = st.recursive(
    _ATOMS,
    lambda inner: st.one_of(
        st.tuples(inner, st.sampled_from(["+", "-", "*"]), inner).map(lambda t: f"({t[0]} {t[1]} {t[2]})"),
        inner.map(lambda s: f"exp(-({s})**2)"),
        inner.map(lambda s: f"-({s})"),
    ),
    max_leaves=12,
)


@settings(max_examples=150, deadline=None)
@given(_EXPRS, st.floats(0.1, 3.0), st.floats(0.1, 3.0))
def test_matches_python_arithmetic(text, xv, yv):
    """For benign text, the parsed expression evaluates like Python would (independent check)."""
    expr = parse_expression(text, SYMS)
    got = float(expr.subs({X: xv, Y: yv}))
    expected = eval(text, {"__builtins__": {}, "exp": math.exp}, {"x": xv, "y": yv})  # test oracle only
    assert got == pytest.approx(expected, rel=1e-9, abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=80))
def test_arbitrary_text_never_escapes(text):
    """Any text either parses to a sympy expression over x, y or raises ExpressionError."""
    try:
        expr = parse_expression(text, SYMS)
    except ExpressionError:
        return
    assert isinstance(expr, sp.Basic)
    assert expr.free_symbols <= {X, Y}


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.sampled_from(
            [
                "__import__",
                "x",
                ".",
                "(",
                ")",
                "lambda",
                ":",
                "**",
                "9",
                "exp",
                ",",
                "[",
                "]",
                "'a'",
                "__class__",
                "+",
                "/",
                "0",
                "getattr",
                "y",
                " ",
            ]
        ),
        max_size=25,
    )
)
def test_hostile_token_soup(tokens):
    text = "".join(tokens)
    try:
        expr = parse_expression(text, SYMS)
    except ExpressionError:
        return
    assert expr.free_symbols <= {X, Y}
