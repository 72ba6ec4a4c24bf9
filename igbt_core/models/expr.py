"""Safe expression parsing: a Python ``ast`` whitelist translated into sympy.

User text is never passed to ``eval``, ``sympify`` or ``parse_expr``. The parser accepts numbers,
names, ``+ - * / **``, unary minus/plus, parentheses and calls of a few whitelisted functions, and
rejects everything else with an :class:`ExpressionError` that names the offending token.

The language has no named constants: a name means only what the caller's ``symbols`` say, so
``E``, ``I``, ``S``, ``N``, ``pi`` are ordinary names (sympy's constants E, I, pi are never looked up
by name). Results that would be complex (``sqrt(-1)``, ``log(-2)``, ``(-8)**(1/3)``) are rejected.

The cost of a parse is bounded: sympy folds numbers exactly, so every folded number is checked
*before* sympy computes it (an exact power ``b**n`` only when ``n·bits(b)`` and ``n·log10|b|`` are
within :data:`LIMITS`), and the finished expression's tree size (rates substituted, counted without
expanding shared subtrees) is limited too. So ``((2**16)**16)**16`` is refused in microseconds
instead of computing 2^4096 — and one level more than that, 2^65536, and so on.
"""

from __future__ import annotations

import ast
import keyword
import math
from collections.abc import Callable, Mapping
from fractions import Fraction

import sympy as sp
from sympy.printing.str import StrPrinter

from igbt_core.errors import ExpressionError

__all__ = [
    "ALLOWED_FUNCTIONS", "LIMITS", "ExpressionError", "ModelTextPrinter", "language_name_fault", "parse_expression",
    "rational_bits", "tree_size",
]

#: Size limits for one expression string: characters, syntax nodes, nesting depth, a numeric
#: exponent's magnitude, a folded number's magnitude (``|value| ≤ 10**max_log10``, and ≥ its
#: inverse unless 0), the bits of an exact rational's numerator and denominator, and the tree size of
#: the parsed expression (rates substituted).
LIMITS = {"max_chars": 2000, "max_nodes": 500, "max_depth": 40, "max_abs_exponent": 16, "max_log10": 300,
          "max_rational_bits": 2048, "max_tree_size": 20000}
_MAX_COMBINED = LIMITS["max_abs_exponent"] ** 2  # the exponent of nested powers once sympy combines them


class ModelTextPrinter(StrPrinter):
    """sympy → infix text with the language's ``abs``, ``min`` and ``max`` (sympy's own printer
    writes ``Abs``, ``Min``, ``Max``). The model editor and the PEtab import and export print
    through it, each adding what its target syntax needs."""

    def _print_Abs(self, expr: sp.Expr) -> str:
        return f"abs({self._print(expr.args[0])})"

    def _print_Min(self, expr: sp.Expr) -> str:
        return "min(" + ", ".join(self._print(a) for a in expr.args) + ")"

    def _print_Max(self, expr: sp.Expr) -> str:
        return "max(" + ", ".join(self._print(a) for a in expr.args) + ")"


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
    expr = _Translator(symbols, field).visit(tree.body, 0)
    size = tree_size(expr, LIMITS["max_tree_size"])
    if size > LIMITS["max_tree_size"]:
        raise ExpressionError(f"expression too large: more than {LIMITS['max_tree_size']} terms once the rates "
                              "it uses are substituted", field=field)
    if rational_bits(expr) > LIMITS["max_rational_bits"]:
        raise ExpressionError("expression has a number too large or too finely divided", field=field)
    if _has_imaginary_unit(expr):  # e.g. sqrt(-x**2 - 1), which sympy writes I*sqrt(x**2 + 1)
        raise ExpressionError("complex value (a root or log of a negative number)", field=field)
    return expr


def tree_size(expr: sp.Basic, cap: int) -> int:
    """The number of nodes of ``expr`` as a tree (a shared subtree counted each time it occurs),
    computed on the DAG without expanding it; the count stops a little past ``cap``."""
    sizes: dict[sp.Basic, int] = {}
    stack: list[tuple[sp.Basic, bool]] = [(expr, False)]
    while stack:
        node, done = stack.pop()
        if node in sizes:
            continue
        if done:
            sizes[node] = min(cap + 1, 1 + sum(sizes[a] for a in node.args))
            continue
        stack.append((node, True))
        stack.extend((a, False) for a in node.args if a not in sizes)
    return sizes[expr]


def rational_bits(expr: sp.Basic, memo: dict[sp.Basic, int] | None = None) -> int:
    """The largest bit length of a numerator or denominator of an exact number in ``expr``,
    computed on the DAG (each distinct subexpression once; ``memo`` carries that across calls)."""
    memo = {} if memo is None else memo
    stack: list[tuple[sp.Basic, bool]] = [(expr, False)]
    while stack:
        node, done = stack.pop()
        if node in memo:
            continue
        if isinstance(node, sp.Rational):
            memo[node] = max(int(node.p).bit_length(), int(node.q).bit_length())
        elif done or not node.args:
            memo[node] = max((memo[a] for a in node.args), default=0)
        else:
            stack.append((node, True))
            stack.extend((a, False) for a in node.args if a not in memo)
    return memo[expr]


def _has_imaginary_unit(expr: sp.Basic) -> bool:
    """Does ``I`` occur in ``expr`` (a DAG walk: each distinct subexpression once)?"""
    seen: set[sp.Basic] = set()
    stack = [expr]
    while stack:
        node = stack.pop()
        if node is sp.I:
            return True
        if node not in seen:
            seen.add(node)
            stack.extend(node.args)
    return False


class _Translator:
    def __init__(self, symbols: Mapping[str, sp.Symbol], field: str) -> None:
        self.symbols = symbols
        self.field = field
        self.bits: dict[sp.Basic, int] = {}  # rational_bits of subexpressions seen (a DAG memo)
        self.values: dict[sp.Basic, float] = {}  # float values of numbers seen (a DAG memo)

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
                return self._folded(-operand, node)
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
        if value != 0 and abs(math.log10(abs(value))) > LIMITS["max_log10"]:
            raise self.fail(f"number outside 1e-{LIMITS['max_log10']}..1e{LIMITS['max_log10']}", repr(value))
        # exact rational of the decimal literal as written, so 0.1 stays 1/10
        return sp.Rational(str(Fraction(str(value))))

    def _binop(self, node: ast.BinOp, depth: int) -> sp.Expr:
        left = self.visit(node.left, depth + 1)
        op = node.op
        if isinstance(op, ast.Pow):
            return self._folded(self._power(left, node, depth), node)
        right = self.visit(node.right, depth + 1)
        if isinstance(op, ast.Add):
            return self._folded(left + right, node)
        if isinstance(op, ast.Sub):
            return self._folded(left - right, node)
        if isinstance(op, ast.Mult):
            return self._folded(left * right, node)
        if isinstance(op, ast.Div):
            if right.is_number and right == 0:
                raise self.fail("division by a literal zero", _token(node.right))
            return self._folded(left / right, node)
        raise self.fail("disallowed operator", type(op).__name__)

    def _power(self, base: sp.Expr, node: ast.BinOp, depth: int) -> sp.Expr:
        exponent_node = node.right
        exponent = self.visit(exponent_node, depth + 1)
        if exponent.is_number:
            e = float(exponent)  # a folded number, so within LIMITS
            if abs(e) > LIMITS["max_abs_exponent"]:
                raise self.fail(f"exponent beyond ±{LIMITS['max_abs_exponent']}", _token(exponent_node))
            if base.is_number:
                self._check_numeric_power(base, e, node)
            # sympy distributes an exact power over a product's coefficient ((2**256*x)**16):
            # bound the bits that creates before it is computed
            bits = rational_bits(base, self.bits) * abs(int(exponent.p)) if isinstance(exponent, sp.Rational) else 0
            if bits > LIMITS["max_rational_bits"]:
                raise self.fail("power of a number too large to compute exactly", _token(node))
            # sympy combines nested powers ((x**16)**16 is x**256): bound the combined exponent
            if isinstance(base, sp.Pow) and base.exp.is_number and abs(float(base.exp) * e) > _MAX_COMBINED:
                raise self.fail(f"combined exponent beyond ±{_MAX_COMBINED}", _token(node))
        return base**exponent

    def _check_numeric_power(self, base: sp.Expr, e: float, node: ast.AST) -> None:
        """``base**e`` for a folded number ``base``: its magnitude estimated as e·log10|base|."""
        b = self._value(base)
        if b == 0:
            if e < 0:
                raise self.fail("division by a literal zero", "0**negative")
            return
        if abs(e * math.log10(abs(b))) > LIMITS["max_log10"]:
            raise self.fail(f"number outside 1e-{LIMITS['max_log10']}..1e{LIMITS['max_log10']}", _token(node))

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
        if name == "exp" and args[0].is_number and self._value(args[0]) > LIMITS["max_log10"] * math.log(10):
            raise self.fail(f"number beyond 1e{LIMITS['max_log10']}", _token(node))
        if name == "log" and args[0].is_number and self._value(args[0]) <= 0:
            raise self.fail("complex value (a root or log of a negative number)", _token(node))
        return self._folded(func(*args), node)

    def _folded(self, value: sp.Expr, node: ast.AST) -> sp.Expr:
        """``value`` unless it is a number sympy made complex (``sqrt(-1)`` is ``I``, ``(-8)**(1/3)``
        is ``2*(-1)**(1/3)``), undefined, or outside the magnitude limits."""
        if not value.is_number:  # (I in a symbolic result is caught once, at the end of the parse)
            if isinstance(value, sp.Mul | sp.Add):  # sympy folds the numbers of a product or sum into one
                numeric = [a for a in value.args if a.is_number]
                if numeric:
                    self._folded(value.func(*numeric), node)
            return value
        if isinstance(value, sp.Rational) and rational_bits(value) > LIMITS["max_rational_bits"]:
            raise self.fail("number too large to compute exactly", _token(node))
        v = self._value(value)
        if v != v:
            raise self.fail("complex or undefined value (a root or log of a negative number, 0/0)", _token(node))
        if not math.isfinite(v) or (v != 0 and abs(math.log10(abs(v))) > LIMITS["max_log10"]):
            raise self.fail(f"number outside 1e-{LIMITS['max_log10']}..1e{LIMITS['max_log10']}", _token(node))
        return value

    def _value(self, value: sp.Expr) -> float:
        """The float value of a number (nan if complex or undefined), on the DAG with a memo:
        sympy's ``evalf`` walks the tree, exponential in a chain of numeric rates."""
        return _float_value(value, self.values)


_FLOAT_FUNCTIONS: dict[type, Callable[[float], float]] = {sp.exp: math.exp, sp.log: math.log, sp.tanh: math.tanh,
                                                           sp.Abs: abs}


def _float_value(expr: sp.Basic, memo: dict[sp.Basic, float]) -> float:
    """``expr``'s value as a float: inf on overflow, nan if complex or undefined."""
    stack: list[tuple[sp.Basic, bool]] = [(expr, False)]
    while stack:
        node, done = stack.pop()
        if node in memo:
            continue
        if done or not node.args:
            memo[node] = _float_node(node, [memo[a] for a in node.args])
        else:
            stack.append((node, True))
            stack.extend((a, False) for a in node.args if a not in memo)
    return memo[expr]


def _float_node(node: sp.Basic, args: list[float]) -> float:
    nan = float("nan")
    if node is sp.I or node in (sp.zoo, sp.nan):
        return nan
    if node in (sp.oo, -sp.oo):
        return float(node)
    if isinstance(node, sp.Rational):
        try:
            return int(node.p) / int(node.q)
        except OverflowError:
            return math.inf if node.p > 0 else -math.inf
    if isinstance(node, sp.NumberSymbol):
        return float(node)
    try:
        if isinstance(node, sp.Add):
            return math.fsum(args)
        if isinstance(node, sp.Mul):
            return math.prod(args)
        if isinstance(node, sp.Pow):
            base, exponent = args
            if base < 0 and not float(exponent).is_integer():
                return nan
            return float(base**exponent) if base != 0 or exponent > 0 else nan
        if isinstance(node, sp.Min | sp.Max):
            return (min if isinstance(node, sp.Min) else max)(args)
        function = _FLOAT_FUNCTIONS.get(type(node))
        if function is not None:
            return nan if isinstance(node, sp.log) and args[0] <= 0 else function(args[0])
    except OverflowError:
        return math.inf
    except (ValueError, ZeroDivisionError):
        return nan
    try:  # anything else sympy made of numbers: its own evaluation (rare; small)
        re, im = node.evalf(17).as_real_imag()
        return float(re) if float(im) == 0 else nan
    except (TypeError, ValueError, OverflowError):
        return nan


def _token(node: ast.AST) -> str:
    try:
        text = ast.unparse(node)
    except Exception:  # pragma: no cover - unparse handles every node ast.parse makes
        text = type(node).__name__
    return text[:40]
