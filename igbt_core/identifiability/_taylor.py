"""Taylor coefficients of ``x(t)`` and ``y(t)`` at ``t = 0`` over Z/p, order by order, each with
its forward-mode gradient with respect to all of ``(x0, θ)`` (the rows of the rank test)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from igbt_core.identifiability._modp import PRIME, Int64Array, _dconv, _dinv, _dmul, _grad
from igbt_core.identifiability._program import _Op, _Program, _to_field


@dataclass(frozen=True)
class _Point:
    """Field values of ``x0``, ``θ``, ``w`` and of each exp/log node's generic value.

    ``w_series[i]`` holds the Taylor coefficients of orders 1, 2, … of the i-th time-varying
    input (in the order of :attr:`_Program.varying_nodes`); inputs not listed are constant."""

    x0: tuple[int, ...]
    theta: tuple[int, ...]
    w: tuple[int, ...]
    transcendental: tuple[int, ...]
    w_series: tuple[tuple[int, ...], ...] = ()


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
        self.w_series = dict(zip(program.varying_nodes, point.w_series, strict=True))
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
            for node, coefficients in self.w_series.items():  # known: value only, no gradient
                s[node, k, 0] = coefficients[k - 1]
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
