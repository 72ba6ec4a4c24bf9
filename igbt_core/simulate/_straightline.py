"""Straight-line model kernels lowered to LLVM IR directly, skipping numba's type inference.

A generated kernel (:mod:`igbt_core.simulate.codegen`) is straight-line float code: unpack the
arrays, a few hundred CSE assignments, stores into the output arrays. numba types and lowers such
a function statement by statement, which costs ≈ 5 ms per statement (the directional
second-derivative kernel of the case study: ≈ 1.5 s). :func:`straight_line` parses the same
Python source (``ast``, never ``eval``) once and returns a numba ``@intrinsic`` that emits its IR
in one go; the generated module calls it from a one-line ``@njit(..., cache=True)`` wrapper, so
numba's on-disk cache keeps working and the integrator's first-class function ABI is unchanged.

Every operation is lowered by numba's own implementation (``context.get_function`` of
``operator.add``, ``math.exp``, ``min``, …), so the kernels compute what the plain numba kernels
compute (same IR per operation, same error model). Source outside the subset below raises
:class:`UnsupportedKernelError` at generation time and the caller falls back to plain numba:

* ``name = x[i]`` loads from an argument array with constant indices, ``J[i, j] = expr`` stores;
* float constants, ``+ - * / **``, unary ``-``/``+``, ``math.<f>(…)`` for the functions in
  :data:`_MATH`, ``abs``, ``min``, ``max``, ``(a if cond else b)`` with one comparison;
* ``for _i in range(n):`` loops over constant ranges (unrolled) and ``pass``.
"""

from __future__ import annotations

import ast
import math
import operator
from collections.abc import Callable, Sequence
from typing import Any

from numba import types
from numba.core import cgutils
from numba.core.extending import intrinsic
from numba.core.typing import Signature, signature
from numba.cpython.builtins import do_minmax

__all__ = ["UnsupportedKernelError", "parse_kernel", "straight_line"]

_F8 = types.float64
_BINOPS: dict[type, Callable[..., Any]] = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
}
_CMPOPS: dict[type, Callable[..., Any]] = {
    ast.Gt: operator.gt,
    ast.Lt: operator.lt,
    ast.GtE: operator.ge,
    ast.LtE: operator.le,
    ast.Eq: operator.eq,
    ast.NotEq: operator.ne,
}
_MATH = frozenset({
    "exp", "log", "sqrt", "tanh", "sinh", "cosh", "sin", "cos", "tan", "atan", "asin", "acos", "log10", "expm1",
    "log1p", "pow", "atan2", "erf", "erfc",
})
_BUILTINS = {"abs": abs, "min": min, "max": max}
_MINMAX: dict[Any, Callable[..., Any]] = {min: operator.lt, max: operator.gt}
_CONSTANTS = {"pi": math.pi, "e": math.e, "inf": math.inf}


class UnsupportedKernelError(ValueError):
    """The kernel source uses a construct :func:`straight_line` does not lower (fall back to numba)."""


def parse_kernel(source: str) -> ast.FunctionDef:
    """The kernel's function definition, checked against the supported subset (else :class:`UnsupportedKernelError`)."""
    tree = ast.parse(source)
    if len(tree.body) != 1 or not isinstance(tree.body[0], ast.FunctionDef):
        raise UnsupportedKernelError("expected one function definition")
    fn = tree.body[0]
    _Checker({a.arg for a in fn.args.args}).statements(fn.body, frozenset())
    return fn


class _Checker:
    """Walks the subset without emitting anything, so unsupported source fails before numba runs."""

    def __init__(self, arrays: set[str]) -> None:
        self.arrays = arrays
        self.names: set[str] = set()

    def statements(self, body: Sequence[ast.stmt], loop_vars: frozenset[str]) -> None:
        for st in body:
            if isinstance(st, ast.Pass):
                continue
            if isinstance(st, ast.For):
                _loop_range(st)
                assert isinstance(st.target, ast.Name)
                self.statements(st.body, loop_vars | {st.target.id})
            elif isinstance(st, ast.Assign) and len(st.targets) == 1:
                self.expr(st.value, loop_vars)
                target = st.targets[0]
                if isinstance(target, ast.Name) and target.id not in self.arrays:
                    self.names.add(target.id)
                elif isinstance(target, ast.Subscript):
                    _subscript(target, loop_vars, self.arrays, {})
                else:
                    raise UnsupportedKernelError(f"assignment target {ast.dump(target)}")
            else:
                raise UnsupportedKernelError(f"statement {type(st).__name__}")

    def expr(self, node: ast.expr, loop_vars: frozenset[str]) -> None:
        if isinstance(node, ast.Constant):
            if not isinstance(node.value, int | float) or isinstance(node.value, bool):
                raise UnsupportedKernelError(f"constant {node.value!r}")
        elif isinstance(node, ast.Name):
            if node.id not in self.names:
                raise UnsupportedKernelError(f"name {node.id!r} used before assignment")
        elif isinstance(node, ast.Subscript):
            _subscript(node, loop_vars, self.arrays, {})
        elif isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            self.expr(node.left, loop_vars)
            self.expr(node.right, loop_vars)
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
            self.expr(node.operand, loop_vars)
        elif isinstance(node, ast.Attribute):
            _math_constant(node)
        elif isinstance(node, ast.Call):
            _callee(node)
            for a in node.args:
                self.expr(a, loop_vars)
        elif isinstance(node, ast.IfExp):
            _comparison(node.test)
            for part in (node.test.left, node.test.comparators[0], node.body, node.orelse):  # type: ignore[attr-defined]
                self.expr(part, loop_vars)
        else:
            raise UnsupportedKernelError(f"expression {type(node).__name__}")


def _loop_range(st: ast.For) -> int:
    it = st.iter
    if (
        not isinstance(st.target, ast.Name)
        or st.orelse
        or not isinstance(it, ast.Call)
        or not isinstance(it.func, ast.Name)
        or it.func.id != "range"
        or len(it.args) != 1
        or not isinstance(it.args[0], ast.Constant)
        or not isinstance(it.args[0].value, int)
    ):
        raise UnsupportedKernelError("only `for _i in range(<int>)` loops")
    return int(it.args[0].value)


def _subscript(
    node: ast.Subscript, loop_vars: frozenset[str], arrays: set[str], env: dict[str, int]
) -> tuple[str, tuple[int, ...]]:
    """(array name, constant indices) of ``a[i]`` / ``a[i, j]`` (loop variables resolved through ``env``)."""
    if not isinstance(node.value, ast.Name) or node.value.id not in arrays:
        raise UnsupportedKernelError("subscript of a non-argument")
    parts = node.slice.elts if isinstance(node.slice, ast.Tuple) else [node.slice]
    idx = []
    for p in parts:
        if isinstance(p, ast.Constant) and isinstance(p.value, int):
            idx.append(int(p.value))
        elif isinstance(p, ast.Name) and p.id in loop_vars:
            idx.append(env.get(p.id, 0))
        else:
            raise UnsupportedKernelError("non-constant index")
    return node.value.id, tuple(idx)


def _math_constant(node: ast.Attribute) -> float:
    if isinstance(node.value, ast.Name) and node.value.id == "math" and node.attr in _CONSTANTS:
        return _CONSTANTS[node.attr]
    raise UnsupportedKernelError(f"attribute {node.attr!r}")


def _callee(node: ast.Call) -> Any:
    f = node.func
    if node.keywords:
        raise UnsupportedKernelError("keyword arguments")
    if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id == "math" and f.attr in _MATH:
        return getattr(math, f.attr)
    if isinstance(f, ast.Name) and f.id in _BUILTINS and node.args:
        return _BUILTINS[f.id]
    raise UnsupportedKernelError(f"call {ast.dump(f)}")


def _comparison(test: ast.expr) -> Callable[..., Any]:
    if isinstance(test, ast.Compare) and len(test.ops) == 1 and type(test.ops[0]) in _CMPOPS:
        return _CMPOPS[type(test.ops[0])]
    raise UnsupportedKernelError("conditional test must be one comparison")


class _Emitter:
    """Lowers the checked subset with numba's own operation implementations."""

    def __init__(self, context: Any, builder: Any, sig: Signature, args: Sequence[Any], names: Sequence[str]) -> None:
        self.context, self.builder = context, builder
        self.arrays = {
            n: (ty, context.make_array(ty)(context, builder, v)) for n, ty, v in zip(names, sig.args, args, strict=True)
        }
        self.values: dict[str, Any] = {}
        self.env: dict[str, int] = {}
        self._impls: dict[tuple[Any, int, Any], Any] = {}

    def impl(self, fn: Any, nargs: int, restype: Any = _F8) -> Any:
        key = (fn, nargs, restype)
        if key not in self._impls:
            self._impls[key] = self.context.get_function(fn, signature(restype, *([_F8] * nargs)))
        return self._impls[key]

    def statements(self, body: Sequence[ast.stmt]) -> None:
        for st in body:
            if isinstance(st, ast.For):
                var = st.target.id  # type: ignore[attr-defined]
                for i in range(_loop_range(st)):
                    self.env[var] = i
                    self.statements(st.body)
                del self.env[var]
            elif isinstance(st, ast.Assign):
                value = self.expr(st.value)
                target = st.targets[0]
                if isinstance(target, ast.Name):
                    self.values[target.id] = value
                else:
                    self.builder.store(value, self.pointer(target))  # type: ignore[arg-type]

    def pointer(self, node: ast.Subscript) -> Any:
        name, idx = _subscript(node, frozenset(self.env), set(self.arrays), self.env)
        ty, ary = self.arrays[name]
        inds = [self.context.get_constant(types.intp, i) for i in idx]
        return cgutils.get_item_pointer(self.context, self.builder, ty, ary, inds, wraparound=False)

    def const(self, value: float) -> Any:
        return self.context.get_constant(_F8, float(value))

    def expr(self, node: ast.expr) -> Any:
        b = self.builder
        if isinstance(node, ast.Constant):
            return self.const(float(node.value))  # type: ignore[arg-type]  # checked: int or float
        if isinstance(node, ast.Name):
            return self.values[node.id]
        if isinstance(node, ast.Subscript):
            return b.load(self.pointer(node))
        if isinstance(node, ast.BinOp):
            return self.impl(_BINOPS[type(node.op)], 2)(b, [self.expr(node.left), self.expr(node.right)])
        if isinstance(node, ast.UnaryOp):
            v = self.expr(node.operand)
            return self.impl(operator.neg, 1)(b, [v]) if isinstance(node.op, ast.USub) else v
        if isinstance(node, ast.Attribute):
            return self.const(_math_constant(node))
        if isinstance(node, ast.Call):
            fn = _callee(node)
            args = [self.expr(a) for a in node.args]
            if fn in _MINMAX:  # numba's min/max over several floats (Python's order and NaN rules)
                return do_minmax(self.context, b, [_F8] * len(args), args, _MINMAX[fn])
            return self.impl(fn, len(args))(b, args)
        assert isinstance(node, ast.IfExp)
        test = node.test
        assert isinstance(test, ast.Compare)
        cond = self.impl(_comparison(test), 2, types.boolean)(b, [self.expr(test.left), self.expr(test.comparators[0])])
        return b.select(cond, self.expr(node.body), self.expr(node.orelse))


def straight_line(source: str, sig: Signature) -> Any:
    """A numba intrinsic computing the kernel ``source`` (one ``def`` with ``len(sig.args)`` array
    arguments); call it from an ``@njit(sig)`` function with the same arguments. The source is
    parsed only when numba compiles the caller (never when the caller loads from numba's cache)."""
    parsed: list[ast.FunctionDef] = []

    def codegen(context: Any, builder: Any, sig_: Signature, args: Sequence[Any]) -> Any:
        if not parsed:
            parsed.append(parse_kernel(source))
        fn = parsed[0]
        if len(fn.args.args) != len(sig_.args):
            raise UnsupportedKernelError("argument count differs from the signature")
        _Emitter(context, builder, sig_, args, [a.arg for a in fn.args.args]).statements(fn.body)
        return context.get_dummy_value()

    def typer(typingctx: Any, *args: Any) -> Any:  # noqa: ARG001
        return sig, codegen

    return intrinsic(_with_arity(typer, len(sig.args)))


def _with_arity(typer: Callable[..., Any], n: int) -> Callable[..., Any]:
    """numba's ``@intrinsic`` reads the typing function's positional parameters: give it ``n`` of them."""
    if n == 4:
        def t4(typingctx: Any, a: Any, b: Any, c: Any, d: Any) -> Any:
            return typer(typingctx, a, b, c, d)
        return t4
    if n == 5:
        def t5(typingctx: Any, a: Any, b: Any, c: Any, d: Any, e: Any) -> Any:
            return typer(typingctx, a, b, c, d, e)
        return t5
    if n == 6:
        def t6(typingctx: Any, a: Any, b: Any, c: Any, d: Any, e: Any, f: Any) -> Any:
            return typer(typingctx, a, b, c, d, e, f)
        return t6
    raise UnsupportedKernelError(f"{n} arguments")
