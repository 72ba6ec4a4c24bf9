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

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from igbt_core.identifiability._modes import INPUT_MODES
from igbt_core.identifiability._modp import PRIME, Int64Array, _Basis, _DegenerateError, rank_mod_p
from igbt_core.identifiability._program import _compile, _Program, _to_field, _to_fraction
from igbt_core.identifiability._taylor import _Point, _TaylorSolver
from igbt_core.models.symbolic import SymbolicSystem

__all__ = [
    "INPUT_MODES",
    "PRIME",
    "IdentifiabilityResult",
    "identifiability_matrix",
    "rank_mod_p",
    "structural_identifiability",
]

_PATIENCE = 2  # stop after this many consecutive orders without a rank increase
_MAX_REDRAWS = 8  # redraws of the random point when a denominator vanishes there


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
    inputs: str = "constant"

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
            "inputs": self.inputs,
            "prime": self.prime,
            "n_points": self.n_points,
            "seconds": self.seconds,
        }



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


def _add_order(
    target: _Target, coefficients: Int64Array, cols: list[int], n_coords: int, k: int, patience: int = _PATIENCE
) -> None:
    """Add the order-``k`` gradients of ``target``'s outputs and apply the stopping rule.

    The stall test uses the gradient with respect to *all* coordinates ``(x0, θ)``: for these the
    span of ``d L_f^k h`` is closed under ``L_f`` once it stops growing, so a stall is final (the
    extra ``_PATIENCE - 1`` orders are a safety margin), and the projection onto the unknown
    columns can then not grow either, even when some initial states are known. With
    time-varying inputs the system is not autonomous and that argument fails, so the caller passes
    a ``patience`` that runs every order up to the cap.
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
    target.done = complete or target.stall >= patience


def _analyse_point(
    program: _Program,
    point: _Point,
    unknown_cols: Sequence[int],
    target_outputs: Sequence[tuple[int, ...]],
    max_order: int,
    patience: int = _PATIENCE,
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
                _add_order(target, coefficients, cols, program.n_coords, k, patience)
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
    system: SymbolicSystem, program: _Program, rng: np.random.Generator, fixed: Mapping[str, int], max_order: int
) -> _Point:
    """A random point of (Z/p)^*: user values where given (the stream is drawn regardless), and
    random Taylor coefficients of orders 1..``max_order`` for each time-varying input."""

    def draw(names: Sequence[str]) -> tuple[int, ...]:
        values = [int(v) for v in rng.integers(1, PRIME, size=len(names))]
        return tuple(fixed.get(name, v) for name, v in zip(names, values, strict=True))

    point = _Point(
        x0=draw(system.state_names),
        theta=draw(system.parameter_names),
        w=draw([s.name for s in system.exogenous]),
        transcendental=draw([f"#{c}" for c in program.transcendental_nodes]),
    )
    if not program.varying_nodes:
        return point
    series = rng.integers(1, PRIME, size=(len(program.varying_nodes), max(max_order, 1)))
    return replace(point, w_series=tuple(tuple(int(v) for v in row) for row in series))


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


def _assumption(
    system: SymbolicSystem,
    known: set[str],
    program: _Program,
    mode: str,
    inputs: str,
    known_values: Mapping[str, object] | None,
) -> str:
    """The analysis' assumptions in words, naming every value the user fixed."""
    values = dict(known_values or {})
    if not known:
        ics = "initial conditions unknown (STRIKE-GOLDD default)"
    elif known == set(system.state_names):
        ics = "initial conditions known"
    else:
        names = [s for s in system.state_names if s in known]
        ics = f"initial conditions known for {', '.join(names)}, unknown for the other states"
    known_x0 = [f"{s}(0) = {_number(values[s])}" for s in system.state_names if s in values and s in known]
    point_x0 = [f"{s}(0) = {_number(values[s])}" for s in system.state_names if s in values and s not in known]
    if known_x0:
        ics += f" ({', '.join(known_x0)})"
    if point_x0:
        ics += f", analysed at {', '.join(point_x0)}"
    input_names = [s.name for s in system.inputs]
    fixed_inputs = [f"{u} = {_number(values[u])}" for u in input_names if u in values]
    free_inputs = [u for u in input_names if u not in values]
    if not input_names:
        text = f"{ics}; no inputs"
    elif inputs == "time_varying":
        text = f"{ics}; inputs generic time courses (u, u', u'', … generic nonzero)"
        if fixed_inputs:
            text += f" except {', '.join(fixed_inputs)} held constant"
    else:
        text = f"{ics}; inputs constant between switches (u' = 0)"
        if fixed_inputs:
            text += f": {', '.join(fixed_inputs)}"
            text += f", {', '.join(free_inputs)} generic nonzero" if free_inputs else ""
        else:
            text += " with generic nonzero values"
    others = [f"{n} = {_number(values[n])}" for n in (*system.parameter_names, *(c.name for c in system.constants))
              if n in values]
    if others:
        text += f"; fixed values {', '.join(others)}"
    if program.transcendental_nodes:
        if mode == "relaxed":
            text += "; exp/log terms relaxed to extra states with unknown initial values"
        else:
            text += "; exp/log terms by the chain rule at generic values"
    return text


def _number(value: object) -> str:
    """A user's value as written in the assumption text (exact for rationals: 0, 1/2, 200)."""
    return str(_to_fraction(value))


def _run(
    system: SymbolicSystem,
    program: _Program,
    rng: np.random.Generator,
    fixed: Mapping[str, int],
    unknown_cols: Sequence[int],
    targets: Sequence[tuple[int, ...]],
    max_order: int,
    patience: int = _PATIENCE,
) -> list[_PointResult]:
    """:func:`_analyse_point` at a fresh random point, redrawn if a denominator vanishes."""
    problem = ""
    for _ in range(_MAX_REDRAWS):
        point = _draw_point(system, program, rng, fixed, max_order)
        try:
            return _analyse_point(program, point, unknown_cols, targets, max_order, patience)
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
    inputs: str = "constant",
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
    varying = frozenset(s.name for s in system.inputs if s.name not in fixed and inputs == "time_varying")
    program = _compile(system, out_index, relaxed=transcendental == "relaxed", varying=varying)
    unknown_cols, labels = _unknown_columns(system, program, known)
    max_order, patience = _order_cap(program, max_derivatives)
    n_out = len(out_index)
    targets = [(i,) for i in range(n_out)] + [tuple(range(n_out))]
    per_point = [
        _run(system, program, rng, fixed, unknown_cols, targets, max_order, patience) for _ in range(n_points)
    ]
    combined = [_combine([pt[t] for pt in per_point]) for t in range(len(targets))]
    text = _assumption(system, known, program, transcendental, inputs, known_values)
    return _result(system, out_index, known, program, labels, combined, (text, transcendental, inputs),
                   n_points, start)


def _order_cap(program: _Program, max_derivatives: int | None) -> tuple[int, int]:
    """The highest Taylor order and the stall patience: a stall is final only for constant inputs."""
    if program.varying_nodes:
        cap = 2 * program.n_coords + _PATIENCE if max_derivatives is None else max_derivatives
        patience = cap + 1
    else:
        cap = program.n_coords + _PATIENCE if max_derivatives is None else max_derivatives
        patience = _PATIENCE
    if cap < 0:
        raise ValueError("max_derivatives must be non-negative")
    return cap, patience


def _result(
    system: SymbolicSystem,
    out_index: Sequence[int],
    known: set[str],
    program: _Program,
    labels: Sequence[str],
    combined: Sequence[_PointResult],
    modes: tuple[str, str, str],
    n_points: int,
    start: float,
) -> IdentifiabilityResult:
    """Package per-target results (outputs in order, then the joint one); ``modes`` is the
    assumption text, the transcendental mode and the input mode."""
    assumption, transcendental, inputs = modes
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
        assumption=assumption,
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
        inputs=inputs,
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
    point = _draw_point(system, program, rng, _fixed_values(system, values), n_derivatives)
    solver = _TaylorSolver(program, point, n_derivatives)
    rows = []
    factorial = 1
    for k in range(n_derivatives + 1):
        factorial = factorial * max(k, 1) % PRIME
        rows.append(solver.next_order()[0, 1:][cols] * factorial % PRIME)
    return np.array(rows, dtype=np.int64), tuple(labels)
