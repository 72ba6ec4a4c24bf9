"""Safe expression parsing: a Python ``ast`` whitelist translated into sympy.

User text is never passed to ``eval``, ``sympify`` or ``parse_expr``. The parser accepts numbers,
names, ``+ - * / **``, unary minus/plus, parentheses and calls of a few whitelisted functions, and
rejects everything else with an :class:`ExpressionError` that names the offending token.

The language has no named constants: a name means only what the caller's ``symbols`` say, so
``E``, ``I``, ``S``, ``N``, ``pi`` are ordinary names (sympy's constants E, I, pi are never looked up
by name). Results that would be complex (``sqrt(-1)``, ``log(-2)``) are rejected.
"""

from __future__ import annotations

import ast
import keyword
from collections.abc import Callable, Mapping
from fractions import Fraction

import sympy as sp

from igbt_core.errors import ExpressionError

__all__ = ["ExpressionError", "parse_expression", "language_name_fault", "ALLOWED_FUNCTIONS", "LIMITS"]

#: Size limits for one expression string.
LIMITS = {"max_chars": 2000, "max_nodes": 500, "max_depth": 40, "max_abs_exponent": 16}


def _min(*args: sp.Expr) -> sp.Expr:
    return sp.Min(*args)


def _max(*args: sp.Expr) -> sp.Expr:
    return sp.Max(*args)


#: name -> (sympy constructor, number of arguments or None for 2+)
ALLOWED_FUNCTIONS: Mapping[str, tuple[Callable[..., sp.Expr], int | None]] = {
    "exp": (sp.exp, 1),
    "log": (sp.log, 1),
    "sqrt": (sp.sqrt, 1),
    "tanh": (sp.tanh, 1),
    "abs": (sp.Abs, 1),
    "min": (_min, None),
    "max": (_max, None),
}


def language_name_fault(name: str) -> str | None:
    """Why the expression language cannot use ``name`` as a name (``None``: it can).

    Two rules: a function of the language (``exp``, ``log``, …) and a Python keyword (``lambda``,
    ``in``, ``None``, …: the syntax is Python's, which cannot parse a keyword as a name).
    """
    if name in ALLOWED_FUNCTIONS:
        return f"{name!r} is a function of the expression language ({', '.join(ALLOWED_FUNCTIONS)})"
    if keyword.iskeyword(name):
        return f"{name!r} is a Python keyword, which the expression syntax cannot use as a name"
    return None


def parse_expression(text: str, symbols: Mapping[str, sp.Symbol], *, field: str = "") -> sp.Expr:
    """Parse ``text`` into a sympy expression over the given ``symbols`` only.

    ``symbols`` maps each allowed name to its sympy Symbol (or a sympy expression, e.g. an
    already-parsed intermediate rate). Raises :class:`ExpressionError` naming ``field``.
    """
    if not isinstance(text, str):
        raise ExpressionError(f"expected an expression string, got {type(text).__name__}", field=field)
    if len(text) > LIMITS["max_chars"]:
        raise ExpressionError(f"expression longer than {LIMITS['max_chars']} characters", field=field, token=text[:20])
    if not text.strip():
        raise ExpressionError("empty expression", field=field)
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"syntax error at column {exc.offset}: {exc.msg}", field=field) from None
    n_nodes = sum(1 for _ in ast.walk(tree))
    if n_nodes > LIMITS["max_nodes"]:
        raise ExpressionError(f"expression has {n_nodes} nodes (limit {LIMITS['max_nodes']})", field=field)
    return _Translator(symbols, field).visit(tree.body, 0)


class _Translator:
    def __init__(self, symbols: Mapping[str, sp.Symbol], field: str) -> None:
        self.symbols = symbols
        self.field = field

    def fail(self, message: str, token: str) -> ExpressionError:
        return ExpressionError(f"{message}: {token!r}", field=self.field, token=token)

    def visit(self, node: ast.AST, depth: int) -> sp.Expr:
        if depth > LIMITS["max_depth"]:
            raise self.fail("expression nested too deeply", _token(node))
        if isinstance(node, ast.Constant):
            return self._constant(node)
        if isinstance(node, ast.Name):
            if node.id not in self.symbols:
                raise self.fail("unknown symbol", node.id)
            return self.symbols[node.id]
        if isinstance(node, ast.UnaryOp):
            operand = self.visit(node.operand, depth + 1)
            if isinstance(node.op, ast.USub):
                return -operand
            if isinstance(node.op, ast.UAdd):
                return operand
            raise self.fail("disallowed operator", type(node.op).__name__)
        if isinstance(node, ast.BinOp):
            return self._binop(node, depth)
        if isinstance(node, ast.Call):
            return self._call(node, depth)
        raise self.fail("disallowed construct", _token(node))

    def _constant(self, node: ast.Constant) -> sp.Expr:
        value = node.value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail("disallowed literal", repr(value)[:40])
        if isinstance(value, float) and not (value == value and abs(value) != float("inf")):
            raise self.fail("non-finite literal", repr(value))
        if isinstance(value, int) and abs(value) > 10**15:
            raise self.fail("integer literal too large", str(value)[:20])
        # exact rational of the decimal literal as written, so 0.1 stays 1/10
        return sp.Rational(str(Fraction(str(value))))

    def _binop(self, node: ast.BinOp, depth: int) -> sp.Expr:
        left = self.visit(node.left, depth + 1)
        op = node.op
        if isinstance(op, ast.Pow):
            return self._real(self._power(left, node.right, depth), node)
        right = self.visit(node.right, depth + 1)
        if isinstance(op, ast.Add):
            return left + right
        if isinstance(op, ast.Sub):
            return left - right
        if isinstance(op, ast.Mult):
            return left * right
        if isinstance(op, ast.Div):
            if right.is_number and right == 0:
                raise self.fail("division by a literal zero", _token(node.right))
            return left / right
        raise self.fail("disallowed operator", type(op).__name__)

    def _power(self, base: sp.Expr, exponent_node: ast.AST, depth: int) -> sp.Expr:
        exponent = self.visit(exponent_node, depth + 1)
        if exponent.is_number:
            if abs(float(exponent)) > LIMITS["max_abs_exponent"]:
                raise self.fail(f"exponent beyond ±{LIMITS['max_abs_exponent']}", _token(exponent_node))
            if base.is_number and base == 0 and float(exponent) < 0:
                raise self.fail("division by a literal zero", "0**negative")
        return base**exponent

    def _call(self, node: ast.Call, depth: int) -> sp.Expr:
        if not isinstance(node.func, ast.Name):
            raise self.fail("disallowed call", _token(node.func))
        name = node.func.id
        if name not in ALLOWED_FUNCTIONS:
            raise self.fail("unknown function", name)
        if node.keywords:
            raise self.fail("keyword arguments not allowed", name)
        func, arity = ALLOWED_FUNCTIONS[name]
        args = [self.visit(a, depth + 1) for a in node.args]
        if arity is None and len(args) < 2:
            raise self.fail("needs at least two arguments", name)
        if arity is not None and len(args) != arity:
            raise self.fail(f"takes {arity} argument(s)", name)
        return self._real(func(*args), node)

    def _real(self, value: sp.Expr, node: ast.AST) -> sp.Expr:
        """``value`` unless sympy made it complex (``sqrt(-1)`` is ``I``, ``log(-1)`` is ``I*pi``)."""
        if value.has(sp.I):
            raise self.fail("complex value (a root or log of a negative number)", _token(node))
        return value


def _token(node: ast.AST) -> str:
    try:
        text = ast.unparse(node)
    except Exception:  # pragma: no cover - unparse handles every node ast.parse makes
        text = type(node).__name__
    return text[:40]
