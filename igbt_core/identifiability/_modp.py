"""Arithmetic over the prime field Z/p of the structural rank test: dual numbers (value and
gradient), their inverse, and a row-echelon basis grown one row at a time (exact ranks)."""

from __future__ import annotations

import numpy as np

PRIME = 2**31 - 1
"""The field modulus. Products of two residues stay below 2^62, so int64 never overflows."""

Int64Array = np.ndarray  # alias used in signatures: int64 residues modulo PRIME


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

