"""Issue 14, item 3: the structural rank test supports ``tanh`` (as ``1 - 2/(exp(2a) + 1)``, one
generic exp value), checked against an independent reference: the exact rank of the symbolic
Lie-derivative matrix ∂(h, L_f h, …)/∂(x0, θ) computed by sympy, with the tanh value at t = 0
replaced by an independent rational (it is transcendental over the point's coordinates).
``abs``, ``min``, ``max`` stay unsupported by the rank test and say so."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from igbt_core.identifiability import structural_identifiability
from igbt_core.models.symbolic import SymbolicSystem


def _system(states, params, rhs, outputs):  # type: ignore[no-untyped-def]
    return SymbolicSystem(name="t", states=tuple(states), parameters=tuple(params), inputs=(), constants=(),
                          rhs=tuple(rhs), output_names=tuple(f"y{i}" for i in range(len(outputs))),
                          outputs=tuple(outputs), nonnegative=(True,) * len(states))


def _lie_reference(system: SymbolicSystem, order: int, seed: int) -> tuple[int, set[str]]:
    """Rank of ∂(L_f^k h)/∂(x0, θ), k ≤ order, and the θ whose unit vector is in its row space,
    by sympy at a random rational point (tanh values: independent random rationals)."""
    unknowns = list(system.states + system.parameters)
    lie, rows = system.outputs[0], []
    for _ in range(order + 1):
        rows.append([sp.diff(lie, z) for z in unknowns])
        lie = sum(sp.diff(lie, s) * f for s, f in zip(system.states, system.rhs, strict=True))
    rng = np.random.default_rng(seed)
    point = {s: sp.Rational(int(rng.integers(2, 40)), int(rng.integers(2, 40))) for s in unknowns}
    matrix = sp.Matrix(rows)
    tanhs = matrix.atoms(sp.tanh)
    generic = {t: sp.Rational(int(rng.integers(1, 99)), 100) for t in tanhs}
    m = matrix.xreplace(generic).xreplace(point)
    rank = m.rank()
    identifiable = set()
    for j, p in enumerate(system.parameters, start=len(system.states)):
        e = sp.zeros(1, len(unknowns))
        e[j] = 1
        if m.col_join(e).rank() == rank:
            identifiable.add(p.name)
    return rank, identifiable


X, K1, K2, K3 = sp.symbols("x k1 k2 k3", real=True)


@pytest.mark.parametrize(
    ("rhs", "expected"),
    [
        (-K1 * sp.tanh(K2 * X), {"k1", "k2"}),
        (-K1 * K3 * sp.tanh(K2 * X), {"k2"}),  # only the product k1*k3 is seen
        (-K1 * X + K3 * sp.tanh(X) ** 2, {"k1", "k3"}),
    ],
)
def test_tanh_rank_test_matches_symbolic_lie_derivatives(rhs: sp.Expr, expected: set[str]) -> None:
    params = [p for p in (K1, K2, K3) if rhs.has(p)]
    system = _system([X], params, [rhs], [X])
    result = structural_identifiability(system)
    rank, identifiable = _lie_reference(system, order=len(params) + 2, seed=5)
    assert identifiable == expected
    assert result.ranks["y0"] == rank
    ours = {p for p in system.parameter_names if p in result.identifiable.get("y0", ())}
    assert ours == identifiable, (result.identifiable, identifiable)


def test_tanh_beside_a_dependent_exp_is_refused_clearly() -> None:
    system = _system([X], [K1, K2], [-K1 * sp.tanh(K2 * X) + sp.exp(K2 * X)], [X])
    with pytest.raises(ValueError, match="algebraically dependent"):
        structural_identifiability(system)


@pytest.mark.parametrize("term", [sp.Abs(X - K2), sp.Min(X, K2), sp.Max(X, K2)])
def test_abs_min_max_are_unsupported_by_the_rank_test_and_say_so(term: sp.Expr) -> None:
    with pytest.raises(ValueError, match="unsupported term .*structural identifiability"):
        structural_identifiability(_system([X], [K1, K2], [-K1 * term], [X]))
