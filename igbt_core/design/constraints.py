"""Constraints on a designed experiment: maximum volume, state/output bounds, total input, horizon.

:meth:`Constraints.check` rejects a request no design can meet (``DesignError`` naming the
field). :func:`trajectory_violation` and :func:`input_violation` turn a candidate's predicted
trajectory and inputs into a status code and a relative violation (0 when feasible), so that
the optimiser can rank infeasible candidates by how far they are from feasibility.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from igbt_core.design.errors import BOUND_VIOLATED, INPUT_EXCEEDED, OK, VOLUME_EXCEEDED, DesignError
from igbt_core.design.space import DesignSpace
from igbt_core.models.spec import ModelSpec

__all__ = ["Constraints", "input_violation", "trajectory_violation"]


@dataclass(frozen=True)
class Constraints:
    """``max_volume`` of the state ``volume``; ``bounds`` ``{state or output: (lo, hi)}`` (e.g.
    ``{"c_S": (0, 40)}``, ``±inf`` for one-sided); ``total_input`` ``{input: max ∫u dt}``;
    ``horizon``: the latest allowed ``t_end``. Bounds are checked on the simulation grid."""

    max_volume: float | None = None
    volume: str = "V"
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    total_input: Mapping[str, float] = field(default_factory=dict)
    horizon: float | None = None

    def check(self, spec: ModelSpec, space: DesignSpace) -> None:
        """Raise ``DesignError`` (naming the field) if no design of ``space`` can meet these constraints."""
        if self.horizon is not None:
            if not math.isfinite(self.horizon):
                raise DesignError("must be a finite time", field="constraints.horizon")
            if space.t_end > self.horizon + 1e-9:
                raise DesignError(f"{space.t_end:g} is beyond the horizon {self.horizon:g}", field="t_end")
        self._check_volume(spec, space)
        for name, (lo, hi) in self.bounds.items():
            where = f"constraints.bounds.{name}"
            if name not in spec.state_names and name not in spec.outputs:
                raise DesignError(f"{name!r} is neither a state nor an output of the model", field=where)
            if math.isnan(lo) or math.isnan(hi) or lo > hi:
                raise DesignError(f"lower bound {lo:g} is above the upper bound {hi:g}", field=where)
            rng = _initial_range(space, name)
            if rng is not None and (rng[0] > hi or rng[1] < lo):
                raise DesignError(
                    f"every allowed initial value of {name} ([{rng[0]:g}, {rng[1]:g}]) lies outside [{lo:g}, {hi:g}]",
                    field=where,
                )
        for name, cap in self.total_input.items():
            where = f"constraints.total_input.{name}"
            if name not in spec.inputs:
                raise DesignError(f"the model has no input {name!r}", field=where)
            if not (math.isfinite(cap) and cap >= 0):
                raise DesignError("must be a finite number ≥ 0", field=where)
            least = _least_total(space, name)
            if least > cap * (1 + 1e-12):
                raise DesignError(
                    f"the input's lower bounds alone give {least:g} > {cap:g} over the horizon", field=where
                )

    def _check_volume(self, spec: ModelSpec, space: DesignSpace) -> None:
        if self.max_volume is None:
            return
        if not (math.isfinite(self.max_volume) and self.max_volume > 0):
            raise DesignError("must be a positive number", field="constraints.max_volume")
        if self.volume not in spec.state_names:
            raise DesignError(f"the model has no state {self.volume!r}", field="constraints.volume")
        rng = _initial_range(space, self.volume)
        if rng is not None and rng[0] > self.max_volume:
            raise DesignError(
                f"the initial volume is at least {rng[0]:g} > {self.max_volume:g}", field="constraints.max_volume"
            )


def _initial_range(space: DesignSpace, name: str) -> tuple[float, float] | None:
    if name in space.initial:
        lo, hi = space.initial[name]
        return float(lo), float(hi)
    if name in space.template.initial_state:
        v = float(space.template.initial_state[name])
        return v, v
    return None


def _least_total(space: DesignSpace, name: str) -> float:
    for r in space.inputs:
        if r.name == name and space.pieces:
            return float(r.lower) * (space.t_end - space.t_start) + space.past_total(name)
    return sum((float(b) - float(a)) * float(v) for a, b, v in space.template.inputs.get(name, []))


def input_violation(constraints: Constraints, totals: Mapping[str, np.ndarray], n: int) -> np.ndarray:
    """(n,) relative excess of the total inputs over their caps (0: feasible)."""
    v = np.zeros(n)
    for name, cap in constraints.total_input.items():
        if name in totals:
            v = np.maximum(v, (totals[name] - cap) / max(abs(cap), 1e-12))
    return np.maximum(v, 0.0)


def trajectory_violation(
    constraints: Constraints,
    x: np.ndarray,
    y: np.ndarray,
    state_names: Sequence[str],
    output_names: Sequence[str],
) -> tuple[np.ndarray, np.ndarray]:
    """Status (n,) and relative violation (n,) of trajectories ``x`` (n, T, nx), ``y`` (n, T, ny).

    NaN entries (padding) are ignored. The status is the worst kind found: volume first, then bounds.
    """
    n = x.shape[0]
    status = np.full(n, OK, dtype=np.int64)
    viol = np.zeros(n)
    for name, (lo, hi) in constraints.bounds.items():
        vals = x[..., state_names.index(name)] if name in state_names else y[..., output_names.index(name)]
        excess = np.zeros(n)
        if math.isfinite(hi):
            excess = np.maximum(excess, np.nanmax(vals - hi, axis=1, initial=0.0) / max(abs(hi), 1e-9))
        if math.isfinite(lo):
            excess = np.maximum(excess, np.nanmax(lo - vals, axis=1, initial=0.0) / max(abs(lo), 1e-9))
        bad = excess > 0
        status[bad] = BOUND_VIOLATED
        viol = np.maximum(viol, excess)
    if constraints.max_volume is not None and constraints.volume in state_names:
        vol = x[..., state_names.index(constraints.volume)]
        excess = np.maximum(np.nanmax(vol, axis=1, initial=-math.inf) - constraints.max_volume, 0.0)
        excess = excess / constraints.max_volume
        status[excess > 0] = VOLUME_EXCEEDED
        viol = np.maximum(viol, excess)
    return status, viol


def input_status(violation: np.ndarray) -> np.ndarray:
    """Status codes of input-total violations."""
    return np.where(violation > 0, INPUT_EXCEEDED, OK)
