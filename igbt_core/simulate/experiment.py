"""``Experiment``: initial state, piecewise-constant inputs, sample withdrawals, constants and output times."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy as sp

from igbt_core.errors import ExperimentError
from igbt_core.models.spec import GROUP_PATTERN
from igbt_core.models.symbolic import SymbolicSystem
from igbt_core.simulate.feeds import MAX_PIECES, normalise_inputs

__all__ = ["Experiment", "ExperimentError", "segments", "segment_withdrawals", "initial_state_vector"]

#: the most pieces per input and the most segments (between switches and withdrawals) per experiment
MAX_SEGMENTS = MAX_PIECES
MAX_OUTPUT_TIMES = 20_000
#: the most sample withdrawals per experiment
MAX_WITHDRAWALS = 100


@dataclass(frozen=True)
class Experiment:
    """One cultivation.

    ``initial_state`` keys are state names (masses, ``V``) or output names of the form
    ``state/volume`` (concentrations) together with the volume state. ``inputs`` map an input
    name to ``[[t_start, t_end, value], …]`` (the input is 0 outside these intervals), or to a feed
    profile ``{"accumulated": [[t, A], …]}`` / ``{"exponential": {…}}``, which is turned into pieces
    here (:mod:`igbt_core.simulate.feeds`). ``constants`` override the model's defaults (e.g.
    ``c_S_in``). ``t_out`` are the times at which outputs are reported (sorted, within ``[t0, t_end]``).
    ``withdrawals`` are sample withdrawals ``[[t, volume], …]`` (the model must name its volume
    state): at ``t`` the volume falls by ``volume`` and every extensive state by the same fraction,
    so concentrations are unchanged. Stored sorted by time; two at the same time are one of their sum.
    ``group``: the experiment's group label (e.g. its strain) for parameters estimated per group
    (``igbt_core.estimation.groups``).
    """

    id: str
    initial_state: Mapping[str, float]
    t_end: float
    t_out: tuple[float, ...] = ()
    inputs: Mapping[str, Sequence[Sequence[float]]] = field(default_factory=dict)
    constants: Mapping[str, float] = field(default_factory=dict)
    role: str = "fit"
    t0: float = 0.0
    group: str | None = None
    withdrawals: Sequence[Sequence[float]] = ()

    def __post_init__(self) -> None:
        if any(isinstance(v, Mapping) for v in self.inputs.values()):  # feed profiles → pieces
            object.__setattr__(self, "inputs", normalise_inputs(self.inputs))
        if not isinstance(self.id, str) or not self.id:
            raise ExperimentError("must be a non-empty string", field="id")
        if self.group is not None and not _is_group_label(self.group):
            raise ExperimentError(f"a group label must match {GROUP_PATTERN}", field="group")
        if self.role not in ("fit", "validate"):
            raise ExperimentError("must be 'fit' or 'validate'", field="role")
        if not (math.isfinite(self.t_end) and math.isfinite(self.t0) and self.t_end > self.t0):
            raise ExperimentError("must be finite and after t0", field="t_end")
        t = np.asarray(self.t_out, dtype=float)
        if t.size > MAX_OUTPUT_TIMES:
            raise ExperimentError(f"more than {MAX_OUTPUT_TIMES} output times", field="t_out")
        if t.size and (not np.all(np.isfinite(t)) or t.min() < self.t0):
            raise ExperimentError("output times must be finite and ≥ t0", field="t_out")
        for name, pieces in self.inputs.items():
            if len(pieces) > MAX_SEGMENTS:
                raise ExperimentError(f"more than {MAX_SEGMENTS} pieces", field=f"inputs.{name}")
            for i, piece in enumerate(pieces):
                if len(piece) != 3:
                    raise ExperimentError("each piece is [t_start, t_end, value]", field=f"inputs.{name}[{i}]")
                a, b, v = (float(z) for z in piece)
                if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(v)) or b <= a:
                    raise ExperimentError(
                        "needs finite t_start < t_end and a finite value", field=f"inputs.{name}[{i}]"
                    )
        for name, v in self.initial_state.items():
            if not math.isfinite(float(v)):
                raise ExperimentError("must be finite", field=f"initial_state.{name}")
        for name, v in self.constants.items():
            if not math.isfinite(float(v)):
                raise ExperimentError("must be finite", field=f"constants.{name}")
        object.__setattr__(self, "withdrawals", self._checked_withdrawals())

    def _checked_withdrawals(self) -> tuple[tuple[float, float], ...]:
        """``withdrawals`` validated (finite, ``t0 ≤ t ≤ t_end``, volume > 0), sorted, same times summed."""
        if isinstance(self.withdrawals, str | Mapping) or not isinstance(self.withdrawals, Sequence):
            raise ExperimentError("must be a list of [t, volume]", field="withdrawals")
        if len(self.withdrawals) > MAX_WITHDRAWALS:
            raise ExperimentError(f"more than {MAX_WITHDRAWALS} withdrawals", field="withdrawals")
        by_time: dict[float, float] = {}
        for i, item in enumerate(self.withdrawals):
            where = f"withdrawals[{i}]"
            if isinstance(item, str) or not isinstance(item, Sequence) or len(item) != 2:
                raise ExperimentError("each withdrawal is [t, volume]", field=where)
            try:
                t, v = float(item[0]), float(item[1])
            except (TypeError, ValueError):
                raise ExperimentError("each withdrawal is [t, volume] (numbers)", field=where) from None
            if not (math.isfinite(t) and math.isfinite(v)):
                raise ExperimentError("time and volume must be finite", field=where)
            if not self.t0 <= t <= self.t_end:
                raise ExperimentError(f"time must be within [t0, t_end] = [{self.t0:g}, {self.t_end:g}]", field=where)
            if v <= 0:
                raise ExperimentError("volume must be > 0", field=where)
            by_time[t] = by_time.get(t, 0.0) + v
        return tuple(sorted(by_time.items()))

    def with_t_out(self, t_out: Sequence[float]) -> Experiment:
        from dataclasses import replace

        return replace(self, t_out=tuple(sorted(float(t) for t in t_out)))

    def to_json(self) -> dict[str, Any]:
        group = {} if self.group is None else {"group": self.group}
        withdrawals = {"withdrawals": [list(w) for w in self.withdrawals]} if self.withdrawals else {}
        return {
            "id": self.id,
            "role": self.role,
            "initial_state": dict(self.initial_state),
            "inputs": {k: [list(map(float, p)) for p in v] for k, v in self.inputs.items()},
            "constants": dict(self.constants),
            "t0": self.t0,
            "t_end": self.t_end,
            "t_out": list(self.t_out),
        } | group | withdrawals


def _is_group_label(label: object) -> bool:
    """Whether ``label`` matches :data:`GROUP_PATTERN` (a letter, then up to 19 letters, digits, ``_``)."""
    return (isinstance(label, str) and 1 <= len(label) <= 20 and label.isascii() and label[0].isalpha()
            and all(c.isalnum() or c == "_" for c in label))


def initial_state_vector(system: SymbolicSystem, experiment: Experiment) -> np.ndarray:
    """x0 (nx,) from ``experiment.initial_state``; concentrations ``c = m/V`` become masses."""
    names = system.state_names
    x0: dict[str, float] = {}
    pending: dict[str, float] = {}
    for key, value in experiment.initial_state.items():
        if key in names:
            x0[key] = float(value)
        elif key in system.output_names:
            pending[key] = float(value)
        else:
            raise ExperimentError(
                f"unknown state or output {key!r} (states: {', '.join(names)})", field=f"initial_state.{key}"
            )
    for key, value in pending.items():
        expr = system.outputs[system.output_names.index(key)]
        num, den = sp.fraction(sp.together(expr))
        if not (isinstance(num, sp.Symbol) and num.name in names):
            raise ExperimentError(
                f"output {key!r} is not a state divided by a volume; give the state {names} instead",
                field=f"initial_state.{key}",
            )
        if den == 1:
            scale = 1.0
        elif isinstance(den, sp.Symbol) and den.name in x0:
            scale = x0[den.name]
        else:
            raise ExperimentError(f"give {den} to convert {key!r} to {num}", field=f"initial_state.{key}")
        if num.name in x0:
            raise ExperimentError(f"{num.name} given twice", field=f"initial_state.{key}")
        x0[num.name] = value * scale
    missing = [n for n in names if n not in x0]
    if missing:
        raise _missing(system, missing[0], given_concentrations=bool(pending))
    return np.array([x0[n] for n in names], dtype=float)


def _missing(system: SymbolicSystem, state: str, *, given_concentrations: bool) -> ExperimentError:
    """The error for a state without an initial value, named the way the experiment gives its
    initial state: where concentrations were given and an output is that state per volume
    (``c_E = m_E/V``), the concentration is the field at fault, with the mass as the alternative."""
    if given_concentrations:
        for out, expr in zip(system.output_names, system.outputs, strict=True):
            num, den = sp.fraction(sp.together(expr))
            if isinstance(num, sp.Symbol) and num.name == state and den != 1:
                return ExperimentError(f"initial value missing: give {out} (or the mass {state})",
                                       field=f"initial_state.{out}")
    return ExperimentError("initial value missing", field=f"initial_state.{state}")


def segments(
    system: SymbolicSystem, experiment: Experiment, constant_defaults: Mapping[str, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Switch times (nseg+1,) and exogenous vectors w (nseg, nw) constant on each segment."""
    inputs = [s.name for s in system.inputs]
    consts = [s.name for s in system.constants]
    for name in experiment.inputs:
        if name not in inputs:
            raise ExperimentError(f"the model has no input {name!r}", field=f"inputs.{name}")
    for name in experiment.constants:
        if name not in consts:
            raise ExperimentError(f"the model has no constant {name!r}", field=f"constants.{name}")
    cvals = []
    for name in consts:
        if name in experiment.constants:
            cvals.append(float(experiment.constants[name]))
        elif name in constant_defaults:
            cvals.append(float(constant_defaults[name]))
        else:
            raise ExperimentError("value required", field=f"constants.{name}")
    t0, t1 = experiment.t0, max(experiment.t_end, max(experiment.t_out, default=experiment.t0))
    cuts = {t0, t1}
    for pieces in experiment.inputs.values():
        for a, b, _ in pieces:
            for z in (float(a), float(b)):
                if t0 < z < t1:
                    cuts.add(z)
    if experiment.withdrawals and system.volume is None:
        raise ExperimentError("the model names no volume state (its \"volume\" field)", field="withdrawals")
    for t, _ in experiment.withdrawals:
        if t0 < t < t1:
            cuts.add(t)  # a withdrawal at t0 acts at the start of the first segment; at t1 on nothing
    times = np.array(sorted(cuts))
    if times.size - 1 > MAX_SEGMENTS:
        raise ExperimentError(f"more than {MAX_SEGMENTS} input segments", field="inputs")
    w = np.zeros((times.size - 1, len(inputs) + len(consts)))
    mids = 0.5 * (times[:-1] + times[1:])
    for j, name in enumerate(inputs):
        for a, b, v in experiment.inputs.get(name, []):
            inside = (mids > float(a)) & (mids < float(b))
            w[inside, j] += float(v)  # overlapping pieces add up
    w[:, len(inputs) :] = cvals
    return times, w


def segment_withdrawals(experiment: Experiment, times: np.ndarray) -> np.ndarray:
    """(nseg,) the volume withdrawn at the start of each segment of ``times`` (from :func:`segments`), 0 if none.

    A withdrawal at the last switch time acts on no segment (nothing is integrated after it)."""
    v = np.zeros(max(times.size - 1, 0))
    for t, volume in experiment.withdrawals:
        i = int(np.searchsorted(times, t))
        if i < v.size and times[i] == t:
            v[i] += volume
    return v
