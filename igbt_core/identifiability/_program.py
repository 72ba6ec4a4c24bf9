"""The straight-line program of the structural rank test: the model's right-hand side and
outputs, with every number made exact, compiled once (``sympy.cse``) into a list of operations
on earlier nodes that :mod:`igbt_core.identifiability._taylor` expands in power series."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction

import sympy as sp

from igbt_core.identifiability._modp import PRIME
from igbt_core.models.symbolic import SymbolicSystem

_SUPPORTED = "+, -, *, /, integer powers, exp, log and tanh"


# --------------------------------------------------------------------------------------------
# Exact numbers
# --------------------------------------------------------------------------------------------


def _to_fraction(value: object) -> Fraction:
    """An exact rational for ``value``; floats by their shortest decimal repr (0.1 -> 1/10)."""
    if isinstance(value, Fraction):
        return value
    if isinstance(value, bool):
        raise ValueError(f"not a number: {value!r}")
    if isinstance(value, int):
        return Fraction(value)
    if isinstance(value, sp.Rational):
        return Fraction(int(value.p), int(value.q))
    number = float(value)  # type: ignore[arg-type]
    if not math.isfinite(number):
        raise ValueError(f"not a finite number: {value!r}")
    return Fraction(repr(number))


def _to_field(value: Fraction) -> int:
    """``value`` mapped into Z/p (numerator times the modular inverse of the denominator)."""
    den = value.denominator % PRIME
    if den == 0:
        raise ValueError(f"denominator of {value} is divisible by the field prime {PRIME}")
    return value.numerator % PRIME * pow(den, -1, PRIME) % PRIME


def _exact_number(expr: sp.Expr) -> Fraction:
    """A symbol-free sympy number as a Fraction (irrational ones via their float value)."""
    if isinstance(expr, sp.Rational):
        return Fraction(int(expr.p), int(expr.q))
    if isinstance(expr, sp.Float):
        return _to_fraction(float(expr))
    try:
        return _to_fraction(float(sp.N(expr, 17)))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"unsupported numeric term {expr} (not a finite real number)") from exc


def _tanh_as_exp(expr: sp.Expr) -> sp.Expr:
    """``tanh(a)`` written as ``1 - 2/(exp(2a) + 1)`` (an identity), so the rank test sees one
    exp node: its value at t = 0 is generic like every exp's (``_check_independent`` then also
    refuses ``tanh(a)`` beside ``exp(a)`` or ``exp(2a)``, whose values would be dependent)."""
    if not expr.has(sp.tanh):
        return expr
    return expr.replace(sp.tanh, lambda a: 1 - 2 / (sp.exp(2 * a) + 1))


def _rationalise(expr: sp.Expr) -> sp.Expr:
    """Replace every Float in ``expr`` by the exact Rational of its decimal repr (0.5 -> 1/2)."""
    floats = expr.atoms(sp.Float)
    if not floats:
        return expr
    mapping = {f: sp.Rational(str(_to_fraction(float(f)))) for f in floats}
    return expr.xreplace(mapping)



# --------------------------------------------------------------------------------------------
# Straight-line program
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Op:
    """One node: a leaf (``state``/``param``/``known``/``num``) or an operation on earlier nodes.

    ``const``: the node is constant in time (its Taylor coefficients of order ≥ 1 are zero).
    """

    kind: str
    args: tuple[int, ...] = ()
    const: bool = True
    index: int = -1
    value: Fraction | None = None
    label: str = ""


@dataclass(frozen=True)
class _Program:
    ops: tuple[_Op, ...]
    state_nodes: tuple[int, ...]
    rhs_nodes: tuple[int, ...]
    out_nodes: tuple[int, ...]
    transcendental_nodes: tuple[int, ...]  # exp/log nodes: each needs a generic value
    n_states: int
    n_params: int
    n_known: int
    n_aux: int  # extra unknown columns (relaxed mode: one per exp/log node)
    varying_nodes: tuple[int, ...] = ()  # leaves of the time-varying inputs (generic time courses)

    @property
    def n_coords(self) -> int:
        """Gradient dimension: all x0, all θ, auxiliary initial values."""
        return self.n_states + self.n_params + self.n_aux


class _Compiler:
    """Turns sympy expressions into a topologically ordered op list with hash-consing."""

    def __init__(self, system: SymbolicSystem, relaxed: bool, varying: frozenset[str] = frozenset()) -> None:
        self.ops: list[_Op] = []
        self.varying = varying
        self.memo: dict[sp.Basic, int] = {}
        self.keys: dict[tuple[object, ...], int] = {}
        self.relaxed = relaxed
        self.n_aux = 0
        self.transcendental: list[int] = []
        self.state_nodes = tuple(self._leaf(s, "state", i) for i, s in enumerate(system.states))
        for j, s in enumerate(system.parameters):
            self._leaf(s, "param", j)
        for j, s in enumerate(system.exogenous):
            self._leaf(s, "known", j)

    def _leaf(self, symbol: sp.Symbol, kind: str, index: int) -> int:
        """A leaf node; states and time-varying inputs (``self.varying``) change in time."""
        if symbol in self.memo:
            raise ValueError(f"symbol {symbol} is declared twice in the system")
        const = kind != "state" and symbol.name not in self.varying
        self.ops.append(_Op(kind, const=const, index=index, label=symbol.name))
        self.memo[symbol] = len(self.ops) - 1
        return len(self.ops) - 1

    def _emit(self, kind: str, args: tuple[int, ...], label: str = "") -> int:
        """Append (or reuse) the op ``kind(args)``."""
        key: tuple[object, ...] = (kind, *args)
        if kind in ("add", "mul"):
            key = (kind, *sorted(args))
        if key in self.keys:
            return self.keys[key]
        const = all(self.ops[a].const for a in args)
        index = -1
        if kind in ("exp", "log"):
            if self.relaxed:
                index = self.n_aux
                self.n_aux += 1
            self.transcendental.append(len(self.ops))
        self.ops.append(_Op(kind, args, const, index, label=label))
        self.keys[key] = len(self.ops) - 1
        return len(self.ops) - 1

    def _number(self, value: Fraction) -> int:
        key = ("num", value)
        if key not in self.keys:
            self.ops.append(_Op("num", value=value, label=str(value)))
            self.keys[key] = len(self.ops) - 1
        return self.keys[key]

    def _power(self, base: int, n: int) -> int:
        """``base**n`` for an integer ``n ≥ 1`` by repeated squaring."""
        result: int | None = None
        square = base
        while n:
            if n & 1:
                result = square if result is None else self._emit("mul", (result, square))
            n >>= 1
            if n:
                square = self._emit("mul", (square, square))
        assert result is not None
        return result

    def _product(self, nodes: list[int]) -> int:
        if not nodes:
            return self._number(Fraction(1))
        acc = nodes[0]
        for node in nodes[1:]:
            acc = self._emit("mul", (acc, node))
        return acc

    def node(self, expr: sp.Expr) -> int:
        """The op index computing ``expr`` (compiling its sub-terms first)."""
        if expr in self.memo:
            return self.memo[expr]
        result = self._compile(expr)
        self.memo[expr] = result
        return result

    def _compile(self, expr: sp.Expr) -> int:
        if isinstance(expr, sp.Symbol):
            raise ValueError(f"symbol {expr} is not a state, parameter, input or constant")
        if expr.is_number:
            return self._number(_exact_number(expr))
        if isinstance(expr, sp.Add):
            return self._compile_add(expr)
        if isinstance(expr, sp.Mul):
            return self._compile_mul(expr)
        if isinstance(expr, sp.Pow):
            return self._compile_pow(expr)
        if isinstance(expr, sp.exp):
            return self._emit("exp", (self.node(expr.args[0]),), label=str(expr))
        if isinstance(expr, sp.log) and len(expr.args) == 1:
            return self._emit("log", (self.node(expr.args[0]),), label=str(expr))
        raise ValueError(
            f"unsupported term {expr} ({type(expr).__name__}) for the structural identifiability "
            f"test: only {_SUPPORTED} are supported"
        )

    def _compile_add(self, expr: sp.Expr) -> int:
        plus: list[int] = []
        minus: list[int] = []
        for term in expr.args:
            coeff, rest = term.as_coeff_Mul()
            if coeff.is_negative:
                minus.append(self.node(-term))
            else:
                plus.append(self.node(term))
        acc = plus[0] if plus else self._number(Fraction(0))
        for node in plus[1:]:
            acc = self._emit("add", (acc, node))
        for node in minus:
            acc = self._emit("sub", (acc, node))
        return acc

    def _compile_mul(self, expr: sp.Expr) -> int:
        numer: list[int] = []
        denom: list[int] = []
        for factor in expr.args:
            base, exponent = factor.as_base_exp()
            if isinstance(exponent, sp.Integer) and exponent < 0 and not factor.is_number:
                denom.append(self.node(base**-exponent))
            else:
                numer.append(self.node(factor))
        top = self._product(numer)
        return self._emit("div", (top, self._product(denom)), label=str(expr)) if denom else top

    def _compile_pow(self, expr: sp.Expr) -> int:
        base, exponent = expr.args
        if isinstance(exponent, sp.Integer):
            n = int(exponent)
            if n == 0:
                return self._number(Fraction(1))
            positive = self._power(self.node(base), abs(n))
            if n > 0:
                return positive
            return self._emit("div", (self._number(Fraction(1)), positive), label=str(expr))
        if exponent.is_number:
            raise ValueError(f"unsupported term {expr} (non-integer power): only {_SUPPORTED} are supported")
        # b**e with a symbolic exponent: exp(e*log(b)), built directly (sympy would fold it back)
        log_node = self._emit("log", (self.node(base),), label=str(sp.log(base)))
        arg = self._emit("mul", (self.node(exponent), log_node))
        return self._emit("exp", (arg,), label=str(expr))


def _potentials(exprs: Sequence[sp.Expr]) -> dict[tuple[str, sp.Expr], sp.Expr]:
    """Non-constant exp/log terms with their potential ``φ`` (``exp(φ)``; ``log(a) = φ``)."""
    found: dict[tuple[str, sp.Expr], sp.Expr] = {}
    for expr in exprs:
        for term in expr.atoms(sp.exp, sp.log, sp.Pow):
            if term.is_number:
                continue
            if isinstance(term, sp.exp):
                found["exp", term] = term.args[0]
            elif isinstance(term, sp.log):
                found["log", term] = term
            elif not term.exp.is_number:  # b**e -> exp(e log b), and log b
                found["exp", term] = term.exp * sp.log(term.base)
                found["log", sp.log(term.base)] = sp.log(term.base)
    return found


def _rational_ratio(phi: sp.Expr, psi: sp.Expr) -> sp.Rational | None:
    """``r`` if ``∇φ = r ∇ψ`` with a rational constant ``r`` (then ``φ - r ψ`` is constant)."""
    symbols = sorted(phi.free_symbols | psi.free_symbols, key=str)
    pairs = [(sp.diff(phi, s), sp.diff(psi, s)) for s in symbols]
    ratio = next((sp.cancel(a / b) for a, b in pairs if b != 0), None)
    if not isinstance(ratio, sp.Rational):
        return None
    return ratio if all(sp.cancel(a - ratio * b) == 0 for a, b in pairs) else None


def _check_independent(exprs: Sequence[sp.Expr]) -> None:
    """Refuse pairs like ``exp(x), exp(2x)`` or ``log(x), log(3x²)``: their generic values at
    ``t = 0`` would have to satisfy an algebraic relation, which random values do not."""
    terms = list(_potentials(exprs).items())
    for i, ((kind, term), phi) in enumerate(terms):
        for (other_kind, other), psi in terms[i + 1 :]:
            ratio = _rational_ratio(phi, psi) if kind == other_kind else None
            if ratio is not None:
                raise ValueError(
                    f"unsupported terms {term} and {other}: algebraically dependent ({kind} potentials "
                    f"differ by the factor {ratio} up to a constant), so their values at t = 0 cannot be "
                    f"drawn independently; rewrite the model with a single {kind} term (e.g. an extra state)"
                )


def _compile(
    system: SymbolicSystem, output_index: Sequence[int], relaxed: bool, varying: frozenset[str] = frozenset()
) -> _Program:
    """Compile ``rhs`` and the selected ``outputs`` into one straight-line program (via cse).

    ``varying`` names the inputs analysed as generic time courses (non-zero Taylor coefficients
    of every order); all other inputs and constants are constant in time."""
    if len(system.rhs) != len(system.states):
        raise ValueError("system.rhs must have one expression per state")
    # already sympy objects built by the safe parser: no sympify of any text here
    exprs = [_tanh_as_exp(_rationalise(e)) for e in system.rhs]
    exprs += [_tanh_as_exp(_rationalise(system.outputs[i])) for i in output_index]
    _check_independent(exprs)
    replacements, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("cse", cls=sp.Dummy))
    compiler = _Compiler(system, relaxed, varying)
    for symbol, sub in replacements:
        compiler.memo[symbol] = compiler.node(sub)
    nodes = [compiler.node(e) for e in reduced]
    n = len(system.states)
    return _Program(
        ops=tuple(compiler.ops),
        state_nodes=compiler.state_nodes,
        rhs_nodes=tuple(nodes[:n]),
        out_nodes=tuple(nodes[n:]),
        transcendental_nodes=tuple(compiler.transcendental),
        n_states=n,
        n_params=len(system.parameters),
        n_known=len(system.exogenous),
        n_aux=compiler.n_aux,
        varying_nodes=tuple(c for c, op in enumerate(compiler.ops) if op.kind == "known" and not op.const),
    )

