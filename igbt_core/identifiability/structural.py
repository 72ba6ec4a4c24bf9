"""Structural identifiability: STRIKE-GOLDD's rank test, computed exactly over a prime field.

For ``x' = f(x, θ, w)``, ``y = h(x, θ, w)`` (``w``: inputs held constant between switches, and
known constants) STRIKE-GOLDD builds the observability-identifiability matrix

    O = ∂/∂(x0, θ) [h, L_f h, L_f² h, ..., L_f^K h]    (rows: Lie derivatives, columns: unknowns)

and calls ``θ_j`` (locally) structurally identifiable iff removing column ``j`` lowers the rank.
Symbolic Lie derivatives blow up, so here the rows are computed numerically but exactly:

* ``L_f^k h(x0) = k! · y_k`` where ``y_k`` is the k-th Taylor coefficient of ``y(t)`` at ``t = 0``;
* the coefficients of ``x(t)`` follow from the power-series recursion ``x_{k+1} = [f(x(t))]_k/(k+1)``,
  evaluated on a straight-line program compiled once from the sympy expressions (``sympy.cse``);
* every coefficient carries its forward-mode gradient with respect to *all* of ``(x0, θ)``;
* all arithmetic is modulo the prime ``p = 2^31 - 1`` at a random point (Schwartz–Zippel: a random
  point has the generic rank except with probability ≈ deg/p), so ranks are exact, not floating.

``exp(g)`` and ``log(g)`` are handled by the chain rule on a generic value (see
:func:`structural_identifiability`, argument ``transcendental``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import sympy as sp

from igbt_core.models.symbolic import SymbolicSystem

PRIME = 2**31 - 1
"""The field modulus. Products of two residues stay below 2^62, so int64 never overflows."""

_PATIENCE = 2  # stop after this many consecutive orders without a rank increase
_MAX_REDRAWS = 8  # redraws of the random point when a denominator vanishes there
_SUPPORTED = "+, -, *, /, integer powers, exp and log"

Int64Array = np.ndarray  # alias used in signatures: int64 residues modulo PRIME


# --------------------------------------------------------------------------------------------
# Public result
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class IdentifiabilityResult:
    """Outcome of :func:`structural_identifiability`.

    ``m_id[l, j] == 1`` iff parameter ``j`` is identifiable from output ``l`` alone (the paper's
    ``M_id``); the ``*_joint`` fields are the same test with all selected outputs together.
    ``unknowns`` names the matrix columns: unknown initial states (``"m_X(0)"``), then the
    parameters, then (``transcendental="relaxed"`` only) auxiliary initial values.
    """

    model: str
    outputs: tuple[str, ...]
    parameters: tuple[str, ...]
    identifiable: dict[str, tuple[str, ...]]
    m_id: np.ndarray
    ranks: dict[str, int]
    n_derivatives: dict[str, int]
    assumption: str
    known_states: tuple[str, ...]
    seconds: float
    identifiable_joint: tuple[str, ...] = ()
    rank_joint: int = 0
    n_derivatives_joint: int = 0
    observable_states: dict[str, tuple[str, ...]] | None = None
    observable_states_joint: tuple[str, ...] = ()
    unknowns: tuple[str, ...] = ()
    converged: dict[str, bool] | None = None
    rank_history: dict[str, tuple[int, ...]] | None = None
    transcendental: str = "generic"
    prime: int = PRIME
    n_points: int = 2

    @property
    def n_unknowns(self) -> int:
        return len(self.unknowns)

    def to_json(self) -> dict[str, object]:
        """A JSON-able dict (lists instead of tuples/arrays)."""
        return {
            "model": self.model,
            "outputs": list(self.outputs),
            "parameters": list(self.parameters),
            "identifiable": {k: list(v) for k, v in self.identifiable.items()},
            "identifiable_joint": list(self.identifiable_joint),
            "m_id": [[int(v) for v in row] for row in self.m_id],
            "ranks": dict(self.ranks),
            "rank_joint": self.rank_joint,
            "n_derivatives": dict(self.n_derivatives),
            "n_derivatives_joint": self.n_derivatives_joint,
            "observable_states": {k: list(v) for k, v in (self.observable_states or {}).items()},
            "observable_states_joint": list(self.observable_states_joint),
            "unknowns": list(self.unknowns),
            "converged": dict(self.converged or {}),
            "rank_history": {k: list(v) for k, v in (self.rank_history or {}).items()},
            "assumption": self.assumption,
            "known_states": list(self.known_states),
            "transcendental": self.transcendental,
            "prime": self.prime,
            "n_points": self.n_points,
            "seconds": self.seconds,
        }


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

    @property
    def n_coords(self) -> int:
        """Gradient dimension: all x0, all θ, auxiliary initial values."""
        return self.n_states + self.n_params + self.n_aux


class _Compiler:
    """Turns sympy expressions into a topologically ordered op list with hash-consing."""

    def __init__(self, system: SymbolicSystem, relaxed: bool) -> None:
        self.ops: list[_Op] = []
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
        if symbol in self.memo:
            raise ValueError(f"symbol {symbol} is declared twice in the system")
        self.ops.append(_Op(kind, const=kind != "state", index=index, label=symbol.name))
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


def _compile(system: SymbolicSystem, output_index: Sequence[int], relaxed: bool) -> _Program:
    """Compile ``rhs`` and the selected ``outputs`` into one straight-line program (via cse)."""
    if len(system.rhs) != len(system.states):
        raise ValueError("system.rhs must have one expression per state")
    # already sympy objects built by the safe parser: no sympify of any text here
    exprs = [_rationalise(e) for e in system.rhs]
    exprs += [_rationalise(system.outputs[i]) for i in output_index]
    _check_independent(exprs)
    replacements, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("cse", cls=sp.Dummy))
    compiler = _Compiler(system, relaxed)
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
    )


# --------------------------------------------------------------------------------------------
# Truncated power series of dual numbers over Z/p
# --------------------------------------------------------------------------------------------
# A "coefficient" is an int64 vector of length D = 1 + n_coords: [value, ∂value/∂coords...].


class _DegenerateError(ArithmeticError):
    """A denominator (or log argument) vanishes at t = 0 at the chosen point."""


def _dmul(u: Int64Array, v: Int64Array) -> Int64Array:
    """Dual product ``(u0 v0, u0 ∇v + v0 ∇u)``; shapes (D,), (D,) -> (D,)."""
    out = u[0] * v % PRIME
    out[1:] = (out[1:] + v[0] * u[1:]) % PRIME
    return out


def _dconv(a: Int64Array, b: Int64Array) -> Int64Array:
    """``Σ_i a_i ⊗ b_i`` of dual numbers; shapes (m, D), (m, D) -> (D,)."""
    out = (a[:, :1] * b % PRIME).sum(axis=0)
    out[1:] += (b[:, :1] * a[:, 1:] % PRIME).sum(axis=0)
    return out % PRIME


def _dinv(u: Int64Array, label: str) -> Int64Array:
    """Dual inverse ``(1/u0, -∇u/u0²)``; raises :class:`_DegenerateError` if ``u0 = 0``."""
    if int(u[0]) == 0:
        raise _DegenerateError(label)
    inv = pow(int(u[0]), -1, PRIME)
    out = (PRIME - u) * (inv * inv % PRIME) % PRIME
    out[0] = inv
    return out


@dataclass(frozen=True)
class _Point:
    """Field values of ``x0``, ``θ``, ``w`` and of each exp/log node's generic value."""

    x0: tuple[int, ...]
    theta: tuple[int, ...]
    w: tuple[int, ...]
    transcendental: tuple[int, ...]


class _TaylorSolver:
    """Taylor coefficients of ``x(t)`` and ``y(t)`` at ``t = 0``, order by order.

    ``series[node, k]`` is the k-th coefficient of that node (value and gradient), shape
    ``(n_ops, max_order + 1, D)``.
    """

    def __init__(self, program: _Program, point: _Point, max_order: int) -> None:
        self.program = program
        self.series = np.zeros((len(program.ops), max_order + 1, 1 + program.n_coords), dtype=np.int64)
        self.inverse: dict[int, Int64Array] = {}
        self.generic = dict(zip(program.transcendental_nodes, point.transcendental, strict=True))
        self.order = -1
        self._init_leaves(point)

    def _init_leaves(self, point: _Point) -> None:
        n = self.program.n_states
        for c, op in enumerate(self.program.ops):
            row = self.series[c, 0]
            if op.kind == "state":
                row[0], row[1 + op.index] = point.x0[op.index], 1
            elif op.kind == "param":
                row[0], row[1 + n + op.index] = point.theta[op.index], 1
            elif op.kind == "known":
                row[0] = point.w[op.index]
            elif op.kind == "num":
                assert op.value is not None
                row[0] = _to_field(op.value)

    def next_order(self) -> Int64Array:
        """Advance one order; returns the output coefficients at it, shape (n_outputs, D)."""
        k = self.order + 1
        s = self.series
        if k > 0:
            inv_k = pow(k, -1, PRIME)
            for state, rhs in zip(self.program.state_nodes, self.program.rhs_nodes, strict=True):
                s[state, k] = s[rhs, k - 1] * inv_k % PRIME
        for c, op in enumerate(self.program.ops):
            if op.args and (k == 0 or not op.const):
                s[c, k] = self._coefficient(c, op, k)
        self.order = k
        return s[list(self.program.out_nodes), k]

    def _coefficient(self, c: int, op: _Op, k: int) -> Int64Array:
        """The k-th coefficient of node ``c`` from the coefficients ≤ k of its arguments."""
        s, ops = self.series, self.program.ops
        if op.kind == "add":
            return (s[op.args[0], k] + s[op.args[1], k]) % PRIME
        if op.kind == "sub":
            return (s[op.args[0], k] - s[op.args[1], k]) % PRIME
        if op.kind == "mul":
            a, b = op.args
            if ops[a].const:
                return _dmul(s[a, 0], s[b, k])
            if ops[b].const:
                return _dmul(s[b, 0], s[a, k])
            return _dconv(s[a, : k + 1], s[b, k::-1])
        if op.kind == "div":
            return self._div(c, op, k)
        if op.kind == "exp":
            return self._exp(c, op, k)
        if op.kind == "log":
            return self._log(c, op, k)
        raise AssertionError(op.kind)

    def _inverse_of(self, node: int, label: str) -> Int64Array:
        if node not in self.inverse:
            self.inverse[node] = _dinv(self.series[node, 0], label)
        return self.inverse[node]

    def _div(self, c: int, op: _Op, k: int) -> Int64Array:
        """``c = a/b``: ``c_k = (a_k - Σ_{i=1..k} b_i c_{k-i}) / b_0``."""
        s = self.series
        a, b = op.args
        inv_b0 = self._inverse_of(b, f"denominator of {op.label}")
        numer = s[a, k].copy()
        if k > 0 and not self.program.ops[b].const:
            numer = (numer - _dconv(s[b, 1 : k + 1], s[c, k - 1 :: -1])) % PRIME
        return _dmul(numer, inv_b0)

    def _exp(self, c: int, op: _Op, k: int) -> Int64Array:
        """``c = exp(a)``: ``c' = a' c``, so ``k c_k = Σ_{j=1..k} j a_j c_{k-j}``."""
        s = self.series
        (a,) = op.args
        if k == 0:
            return self._generic_start(c, op, s[a, 0] * self.generic[c] % PRIME)
        j = np.arange(1, k + 1, dtype=np.int64)[:, None]
        total = _dconv(s[a, 1 : k + 1] * j % PRIME, s[c, k - 1 :: -1])
        return total * pow(k, -1, PRIME) % PRIME

    def _log(self, c: int, op: _Op, k: int) -> Int64Array:
        """``c = log(a)``: ``a c' = a'``, so ``c_k = (a_k - Σ_{j=1..k-1} j c_j a_{k-j} / k) / a_0``."""
        s = self.series
        (a,) = op.args
        inv_a0 = self._inverse_of(a, f"argument of {op.label}")
        if k == 0:
            return self._generic_start(c, op, _grad(s[a, 0], inv_a0))
        numer = s[a, k].copy()
        if k > 1:
            j = np.arange(1, k, dtype=np.int64)[:, None]
            total = _dconv(s[c, 1:k] * j % PRIME, s[a, k - 1 : 0 : -1])
            numer = (numer - total * pow(k, -1, PRIME)) % PRIME
        return _dmul(numer, inv_a0)

    def _generic_start(self, c: int, op: _Op, chain: Int64Array) -> Int64Array:
        """Order-0 coefficient of an exp/log node: generic value, gradient by the chain rule
        (``chain[1:]``) or, in relaxed mode, a fresh unknown (unit vector in its own column)."""
        out = chain.copy()
        out[0] = self.generic[c]
        if op.index >= 0:
            out[1:] = 0
            out[1 + self.program.n_states + self.program.n_params + op.index] = 1
        return out


def _grad(a0: Int64Array, inv_a0: Int64Array) -> Int64Array:
    """``(0, ∇a0 / a0)``: the gradient of ``log(a0)`` with a zero value slot."""
    out = a0 * inv_a0[0] % PRIME
    out[0] = 0
    return out


# --------------------------------------------------------------------------------------------
# Linear algebra over Z/p
# --------------------------------------------------------------------------------------------


class _Basis:
    """A fully reduced row-echelon basis over Z/p, grown one row at a time.

    ``rows[c]`` is the basis row whose pivot (a 1) is column ``c``; every other basis row is
    zero in column ``c``.
    """

    def __init__(self) -> None:
        self.rows: dict[int, Int64Array] = {}

    @property
    def rank(self) -> int:
        return len(self.rows)

    def add(self, vector: Int64Array) -> bool:
        """Insert ``vector`` (shape (n_cols,)); True iff it raised the rank."""
        v = vector % PRIME
        for col, row in self.rows.items():
            if v[col]:
                v = (v - v[col] * row) % PRIME
        nonzero = np.flatnonzero(v)
        if nonzero.size == 0:
            return False
        col = int(nonzero[0])
        v = v * pow(int(v[col]), -1, PRIME) % PRIME
        for other, row in self.rows.items():
            if row[col]:
                self.rows[other] = (row - row[col] * v) % PRIME
        self.rows[col] = v
        return True

    def contains_unit(self, col: int) -> bool:
        """Is ``e_col`` in the row space? (iff ``col`` is a pivot whose row is ``e_col``)."""
        row = self.rows.get(col)
        return row is not None and int(np.count_nonzero(row)) == 1


def rank_mod_p(matrix: np.ndarray, prime: int = PRIME) -> int:
    """Rank of an integer matrix over Z/prime (Gaussian elimination); shape (m, n)."""
    if prime != PRIME:
        raise ValueError(f"only the built-in prime {PRIME} is supported")
    basis = _Basis()
    for row in np.asarray(matrix, dtype=np.int64) % PRIME:
        basis.add(row)
    return basis.rank


# --------------------------------------------------------------------------------------------
# One evaluation point
# --------------------------------------------------------------------------------------------


@dataclass
class _Target:
    """The rows from some outputs: ``full`` spans them on all coordinates, ``unknown`` on the
    unknown columns only (the matrix whose rank is reported)."""

    outputs: tuple[int, ...]
    full: _Basis = field(default_factory=_Basis)
    unknown: _Basis = field(default_factory=_Basis)
    history: list[int] = field(default_factory=list)  # rank on the unknowns after each order
    stall: int = 0
    done: bool = False
    n_derivatives: int = 0


@dataclass(frozen=True)
class _PointResult:
    rank: int
    identifiable: tuple[bool, ...]  # per unknown column: e_j in the row space
    n_derivatives: int
    history: tuple[int, ...]  # rank of the unknown-column matrix after each order
    converged: bool


def _add_order(target: _Target, coefficients: Int64Array, cols: list[int], n_coords: int, k: int) -> None:
    """Add the order-``k`` gradients of ``target``'s outputs and apply the stopping rule.

    The stall test uses the gradient with respect to *all* coordinates ``(x0, θ)``: for these the
    span of ``d L_f^k h`` is closed under ``L_f`` once it stops growing, so a stall is final (the
    extra ``_PATIENCE - 1`` orders are a safety margin), and the projection onto the unknown
    columns can then not grow either, even when some initial states are known.
    """
    grew = False
    for out in target.outputs:
        row = coefficients[out, 1:]
        grew = target.full.add(row) or grew
        target.unknown.add(row[cols])
    target.history.append(target.unknown.rank)
    target.stall = 0 if grew else target.stall + 1
    target.n_derivatives = k
    complete = target.unknown.rank == len(cols) or target.full.rank == n_coords
    target.done = complete or target.stall >= _PATIENCE


def _analyse_point(
    program: _Program,
    point: _Point,
    unknown_cols: Sequence[int],
    target_outputs: Sequence[tuple[int, ...]],
    max_order: int,
) -> list[_PointResult]:
    """Rank test at one point for each group of outputs in ``target_outputs``.

    Taylor orders 0, 1, ... are added until every target is done (or ``max_order``).
    """
    solver = _TaylorSolver(program, point, max_order)
    targets = [_Target(outs) for outs in target_outputs]
    cols = list(unknown_cols)
    for k in range(max_order + 1):
        coefficients = solver.next_order()
        for target in targets:
            if not target.done:
                _add_order(target, coefficients, cols, program.n_coords, k)
        if all(t.done for t in targets):
            break
    return [
        _PointResult(
            rank=t.unknown.rank,
            identifiable=tuple(t.unknown.contains_unit(j) for j in range(len(cols))),
            n_derivatives=t.n_derivatives,
            history=tuple(t.history),
            converged=t.done,
        )
        for t in targets
    ]


def _combine(results: Sequence[_PointResult]) -> _PointResult:
    """Generic answer from several points: ranks are lower semicontinuous, so take maxima.

    ``rank(O)`` and ``rank(O without column j) = rank - [e_j in rowspace]`` are each maximised
    over the points; column ``j`` is identifiable iff the second is smaller.
    """
    rank = max(r.rank for r in results)
    n_cols = len(results[0].identifiable)
    without = [max(r.rank - int(r.identifiable[j]) for r in results) for j in range(n_cols)]
    best = max(results, key=lambda r: r.rank)
    return _PointResult(
        rank,
        tuple(w < rank for w in without),
        max(r.n_derivatives for r in results),
        best.history,
        all(r.converged for r in results),
    )


# --------------------------------------------------------------------------------------------
# Inputs of the public API
# --------------------------------------------------------------------------------------------


def _select_outputs(system: SymbolicSystem, outputs: Sequence[str] | None) -> tuple[int, ...]:
    if len(system.outputs) != len(system.output_names):
        raise ValueError("system.outputs and system.output_names differ in length")
    if outputs is None:
        return tuple(range(len(system.outputs)))
    if isinstance(outputs, str):
        outputs = [outputs]
    index = {name: i for i, name in enumerate(system.output_names)}
    missing = [name for name in outputs if name not in index]
    if missing:
        raise ValueError(f"unknown outputs {missing}; the model has {list(system.output_names)}")
    if not outputs:
        raise ValueError("no outputs selected")
    return tuple(index[name] for name in outputs)


def _known_states(system: SymbolicSystem, initial_conditions: str | Sequence[str]) -> set[str]:
    names = system.state_names
    if isinstance(initial_conditions, str):
        if initial_conditions == "unknown":
            return set()
        if initial_conditions == "known":
            return set(names)
        raise ValueError(
            f'initial_conditions must be "unknown", "known" or a list of known state names, not {initial_conditions!r}'
        )
    known = set(initial_conditions)
    missing = sorted(known - set(names))
    if missing:
        raise ValueError(f"unknown states {missing} in initial_conditions; states: {list(names)}")
    return known


def _fixed_values(system: SymbolicSystem, known_values: Mapping[str, object] | None) -> dict[str, int]:
    """User-supplied values (exact rationals mapped into Z/p) by symbol name."""
    if not known_values:
        return {}
    names = set(system.state_names) | set(system.parameter_names)
    names |= {s.name for s in system.exogenous}
    missing = sorted(set(known_values) - names)
    if missing:
        raise ValueError(f"known_values names {missing} are not symbols of the model")
    return {name: _to_field(_to_fraction(v)) for name, v in known_values.items()}


def _draw_point(
    system: SymbolicSystem, program: _Program, rng: np.random.Generator, fixed: Mapping[str, int]
) -> _Point:
    """A random point of (Z/p)^*: user values where given (the stream is drawn regardless)."""

    def draw(names: Sequence[str]) -> tuple[int, ...]:
        values = [int(v) for v in rng.integers(1, PRIME, size=len(names))]
        return tuple(fixed.get(name, v) for name, v in zip(names, values, strict=True))

    return _Point(
        x0=draw(system.state_names),
        theta=draw(system.parameter_names),
        w=draw([s.name for s in system.exogenous]),
        transcendental=draw([f"#{c}" for c in program.transcendental_nodes]),
    )


def _unknown_columns(system: SymbolicSystem, program: _Program, known: set[str]) -> tuple[list[int], list[str]]:
    """Matrix columns that are unknown, with labels: unknown x0, θ, auxiliary values."""
    n, p = program.n_states, program.n_params
    cols = [i for i, name in enumerate(system.state_names) if name not in known]
    labels = [f"{system.state_names[i]}(0)" for i in cols]
    cols += [n + j for j in range(p)]
    labels += list(system.parameter_names)
    aux = [c for c in program.transcendental_nodes if program.ops[c].index >= 0]
    cols += [n + p + program.ops[c].index for c in aux]
    labels += [f"{program.ops[c].label}(0)" for c in aux]
    return cols, labels


def _assumption(system: SymbolicSystem, known: set[str], program: _Program, mode: str) -> str:
    if not known:
        ics = "initial conditions unknown (STRIKE-GOLDD default)"
    elif known == set(system.state_names):
        ics = "initial conditions known"
    else:
        names = [s for s in system.state_names if s in known]
        ics = f"initial conditions known for {', '.join(names)}, unknown for the other states"
    text = f"{ics}; inputs constant between switches (u' = 0, generic nonzero values)"
    if program.transcendental_nodes:
        if mode == "relaxed":
            text += "; exp/log terms relaxed to extra states with unknown initial values"
        else:
            text += "; exp/log terms by the chain rule at generic values"
    return text


def _run(
    system: SymbolicSystem,
    program: _Program,
    rng: np.random.Generator,
    fixed: Mapping[str, int],
    unknown_cols: Sequence[int],
    targets: Sequence[tuple[int, ...]],
    max_order: int,
) -> list[_PointResult]:
    """:func:`_analyse_point` at a fresh random point, redrawn if a denominator vanishes."""
    problem = ""
    for _ in range(_MAX_REDRAWS):
        point = _draw_point(system, program, rng, fixed)
        try:
            return _analyse_point(program, point, unknown_cols, targets, max_order)
        except _DegenerateError as exc:
            problem = str(exc)
    raise ValueError(f"the {problem} vanishes at t = 0 at every point tried (division by zero)")


# --------------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------------


def structural_identifiability(
    system: SymbolicSystem,
    *,
    initial_conditions: str | Sequence[str] = "unknown",
    outputs: Sequence[str] | None = None,
    rng: np.random.Generator | None = None,
    max_derivatives: int | None = None,
    known_values: Mapping[str, float] | None = None,
    transcendental: str = "generic",
    n_points: int = 2,
) -> IdentifiabilityResult:
    """STRIKE-GOLDD's rank test for each output alone and for all selected outputs jointly.

    Unknowns: ``x0`` of the states not listed as known (``initial_conditions``: ``"unknown"``,
    ``"known"`` or the names of the known states) and all parameters ``θ``. Inputs and constants
    are known and held constant (random generic values, or ``known_values[name]``; values given
    for states/parameters fix the evaluation point instead of drawing it). ``θ_j`` is identifiable
    from an output iff ``e_j`` lies in the row space of
    ``O = ∂(h, L_f h, ..., L_f^K h)/∂(unknowns)`` (equivalently: dropping column ``j`` lowers the
    rank); ``K`` grows until the rank stalls for two orders (``max_derivatives``, default
    ``n_coordinates + 2``, caps it). The test runs at ``n_points`` random points over Z/p and
    keeps the generic (maximal) ranks.

    ``transcendental``: ``"generic"`` (default) gives ``exp(g)``/``log(g)`` a random value at
    ``t = 0`` with the exact chain-rule gradient (``E·∇g``, ``∇g/g``); exact when those values
    are algebraically independent of the rest (true for exps of Q-linearly independent
    arguments). ``"relaxed"`` instead makes each value an extra unknown initial state (``w' =
    w g'``, ``l' = g'/g``): conservative, but it can lose parameters (see docs/identifiability.md).
    """
    start = time.perf_counter()
    if transcendental not in ("generic", "relaxed"):
        raise ValueError('transcendental must be "generic" or "relaxed"')
    if n_points < 1:
        raise ValueError("n_points must be at least 1")
    rng = np.random.default_rng(0) if rng is None else rng
    out_index = _select_outputs(system, outputs)
    known = _known_states(system, initial_conditions)
    fixed = _fixed_values(system, known_values)
    program = _compile(system, out_index, relaxed=transcendental == "relaxed")
    unknown_cols, labels = _unknown_columns(system, program, known)
    max_order = program.n_coords + _PATIENCE if max_derivatives is None else max_derivatives
    if max_order < 0:
        raise ValueError("max_derivatives must be non-negative")
    n_out = len(out_index)
    targets = [(i,) for i in range(n_out)] + [tuple(range(n_out))]
    per_point = [_run(system, program, rng, fixed, unknown_cols, targets, max_order) for _ in range(n_points)]
    combined = [_combine([pt[t] for pt in per_point]) for t in range(len(targets))]
    return _result(system, out_index, known, program, labels, combined, transcendental, n_points, start)


def _result(
    system: SymbolicSystem,
    out_index: Sequence[int],
    known: set[str],
    program: _Program,
    labels: Sequence[str],
    combined: Sequence[_PointResult],
    transcendental: str,
    n_points: int,
    start: float,
) -> IdentifiabilityResult:
    """Package per-target results (outputs in order, then the joint one)."""
    names = tuple(system.output_names[i] for i in out_index)
    params = system.parameter_names
    n_unknown_states = (
        len(labels) - len(params) - sum(1 for c in program.transcendental_nodes if program.ops[c].index >= 0)
    )
    param_cols = range(n_unknown_states, n_unknown_states + len(params))

    def ident(r: _PointResult) -> tuple[str, ...]:
        return tuple(params[j - n_unknown_states] for j in param_cols if r.identifiable[j])

    def observable(r: _PointResult) -> tuple[str, ...]:
        return tuple(labels[j][:-3] for j in range(n_unknown_states) if r.identifiable[j])

    per_output = dict(zip(names, combined[:-1], strict=True))
    m_id = np.array(
        [[int(r.identifiable[j]) for j in param_cols] for r in per_output.values()],
        dtype=np.int8,
    ).reshape(len(names), len(params))
    joint = combined[-1]
    return IdentifiabilityResult(
        model=system.name,
        outputs=names,
        parameters=params,
        identifiable={n: ident(r) for n, r in per_output.items()},
        m_id=m_id,
        ranks={n: r.rank for n, r in per_output.items()},
        n_derivatives={n: r.n_derivatives for n, r in per_output.items()},
        assumption=_assumption(system, known, program, transcendental),
        known_states=tuple(s for s in system.state_names if s in known),
        seconds=time.perf_counter() - start,
        identifiable_joint=ident(joint),
        rank_joint=joint.rank,
        n_derivatives_joint=joint.n_derivatives,
        observable_states={n: observable(r) for n, r in per_output.items()},
        observable_states_joint=observable(joint),
        unknowns=tuple(labels),
        converged={n: r.converged for n, r in per_output.items()} | {"joint": joint.converged},
        rank_history={n: r.history for n, r in per_output.items()} | {"joint": joint.history},
        transcendental=transcendental,
        n_points=n_points,
    )


def identifiability_matrix(
    system: SymbolicSystem,
    output: str,
    n_derivatives: int,
    *,
    initial_conditions: str | Sequence[str] = "unknown",
    values: Mapping[str, float] | None = None,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, tuple[str, ...]]:
    """STRIKE-GOLDD's matrix ``O[k, j] = ∂(L_f^k h)/∂z_j`` modulo :data:`PRIME`, k = 0..K.

    Shape ``(n_derivatives + 1, n_unknowns)``, int64 residues; the rows are ``k! ∇y_k``. The
    point is ``values`` (exact rationals, mapped into Z/p) with random values for the rest.
    Returns the matrix and the column labels.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    out_index = _select_outputs(system, [output])
    known = _known_states(system, initial_conditions)
    program = _compile(system, out_index, relaxed=False)
    cols, labels = _unknown_columns(system, program, known)
    point = _draw_point(system, program, rng, _fixed_values(system, values))
    solver = _TaylorSolver(program, point, n_derivatives)
    rows = []
    factorial = 1
    for k in range(n_derivatives + 1):
        factorial = factorial * max(k, 1) % PRIME
        rows.append(solver.next_order()[0, 1:][cols] * factorial % PRIME)
    return np.array(rows, dtype=np.int64), tuple(labels)
