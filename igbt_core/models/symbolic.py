"""The symbolic form of a model: what code generation and identifiability consume.

A :class:`SymbolicSystem` is produced from a validated ``ModelSpec`` (``spec.to_symbolic()``).
Everything in it is a sympy object built by the safe parser, never from ``sympify`` on user text.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp


@dataclass(frozen=True)
class SymbolicSystem:
    """An autonomous ODE system ``x' = f(x, θ, w)``, ``y = h(x, θ, w)``.

    ``w`` are the exogenous quantities that are constant between input switches: the
    piecewise-constant inputs first, then the constants (e.g. ``u_S``, then ``c_S_in``).
    Intermediate rates are already substituted into ``rhs`` and ``outputs``.
    """

    name: str
    states: tuple[sp.Symbol, ...]
    parameters: tuple[sp.Symbol, ...]
    inputs: tuple[sp.Symbol, ...]
    constants: tuple[sp.Symbol, ...]
    rhs: tuple[sp.Expr, ...]  # one per state, same order
    output_names: tuple[str, ...]
    outputs: tuple[sp.Expr, ...]  # one per output, same order
    nonnegative: tuple[bool, ...]  # one per state: is a negative value unphysical?
    volume: str | None = None  # the volume state, which a sample withdrawal reduces (None: no withdrawals)
    intensive: tuple[bool, ...] = ()  # one per state (or empty: none): left unchanged by a withdrawal

    @property
    def exogenous(self) -> tuple[sp.Symbol, ...]:
        """``w``: inputs then constants, the order the compiled kernels expect."""
        return self.inputs + self.constants

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.states)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)
