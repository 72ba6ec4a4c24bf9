"""Decision variables of a new experiment and the mapping vector ↔ :class:`Experiment`.

The vector ``z`` holds, in this order, the level of every designed input on each of ``pieces``
equal pieces of ``[t0, t_end]`` (input-major: ``inputs.u_S[0] … inputs.u_S[pieces-1]``), then
the initial values that have a range (``initial_state.c_S`` …; a fixed value ``V:V`` is not a
variable). Sampling times are not in ``z``: for every candidate vector they are chosen on a grid
of the window (:attr:`DesignSpace.candidate_times`) by a greedy exchange on the criterion
(:mod:`igbt_core.design.sampling`), which is both faster and better than optimising them as
continuous variables.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np

from igbt_core.design.errors import DesignError
from igbt_core.models.spec import ModelSpec, SpecError
from igbt_core.simulate.batch import prepare
from igbt_core.simulate.experiment import MAX_SEGMENTS, Experiment, ExperimentError
from igbt_core.simulate.initial_states import extend_experiments

__all__ = ["DesignPoint", "DesignSpace", "InputRange", "SamplingPlan", "samples_by_output", "uniform_times"]

MAX_SAMPLES = 200


@dataclass(frozen=True)
class InputRange:
    """Bounds of one piecewise-constant input (its unit, e.g. L/h)."""

    name: str
    lower: float
    upper: float


@dataclass(frozen=True)
class SamplingPlan:
    """Sampling: ``count`` times per output within ``window`` at least ``min_spacing`` apart.

    ``shared``: every output is measured at the same times (one sample, all assays); otherwise
    each output gets its own ``count`` times. ``grid_points``: candidate times in the window
    (default ``max(25, min(61, 3·count + 1))``).
    """

    outputs: tuple[str, ...]
    count: int
    min_spacing: float = 0.0
    window: tuple[float, float] | None = None
    shared: bool = True
    grid_points: int | None = None


@dataclass(frozen=True)
class DesignPoint:
    """A designed experiment (no ``t_out``) and its sampling times per output."""

    experiment: Experiment
    t_samples: Mapping[str, tuple[float, ...]]

    def body(self) -> dict[str, Any]:
        """The ``POST /experiments`` body (``id``, ``role``, ``initial_state``, ``inputs``, ``constants``,
        ``t_end``) plus ``t_samples``."""
        e = self.experiment
        out: dict[str, Any] = {
            "id": e.id,
            "role": e.role,
            "initial_state": {k: float(v) for k, v in e.initial_state.items()},
            "inputs": {k: [[float(a), float(b), float(v)] for a, b, v in p] for k, p in e.inputs.items()},
            "constants": {k: float(v) for k, v in e.constants.items()},
            "t_end": float(e.t_end),
        }
        if e.t0:
            out["t0"] = float(e.t0)
        out["t_samples"] = {o: [float(t) for t in ts] for o, ts in self.t_samples.items()}
        return out

    def sample_times(self) -> np.ndarray:
        """The union of all outputs' sampling times (sorted)."""
        return np.unique(np.concatenate([np.asarray(t, float) for t in self.t_samples.values()] or [np.empty(0)]))


def uniform_times(t0: float, t_end: float, count: int) -> tuple[float, ...]:
    """``count`` equally spaced times ending at ``t_end`` (``t0 + k·(t_end − t0)/count``, k = 1…count)."""
    return tuple(float(t) for t in np.linspace(t0, t_end, count + 1)[1:])


def _finite_range(lo: float, hi: float, where: str) -> None:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise DesignError("bounds must be finite numbers", field=where)
    if lo > hi:
        raise DesignError(f"lower bound {lo:g} is above the upper bound {hi:g}", field=where)


@dataclass(frozen=True)
class DesignSpace:
    """What may be chosen for the next experiment.

    ``template``: id, role, constants and the initial state of everything not designed (keys as
    in a ``POST /experiments`` body, e.g. ``c_S``, ``c_X``, ``V``); ``t0`` is the template's.
    ``initial``: ranges ``(lo, hi)`` of initial values (``lo == hi`` fixes a value).
    ``inputs``: ranges of the inputs designed on ``pieces`` equal pieces of ``[t0, t_end]``
    (``pieces = 0``: no input, a batch).
    ``t_free``: a redesign of a running experiment — before ``t_free`` (its latest measurement)
    the template's inputs stay as run, the pieces cover ``[t_free, t_end]`` and the samples
    (default window) lie after it; the criterion then values exactly what ``apply`` changes.
    """

    template: Experiment
    t_end: float
    sampling: SamplingPlan
    pieces: int = 0
    inputs: tuple[InputRange, ...] = ()
    initial: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    t_free: float | None = None

    def __post_init__(self) -> None:
        t0 = self.template.t0
        if not math.isfinite(self.t_end) or self.t_end <= t0:
            raise DesignError(f"the horizon ends at or before its start t0 = {t0:g} (the past)", field="t_end")
        if self.t_free is not None and not (math.isfinite(self.t_free) and t0 <= self.t_free < self.t_end):
            raise DesignError(f"the horizon {self.t_end:g} is not after the latest measurement at t={self.t_free:g}",
                              field="t_end")
        if not 0 <= self.pieces <= MAX_SEGMENTS:
            raise DesignError(f"must be between 0 and {MAX_SEGMENTS}", field="pieces")
        if self.pieces and not self.inputs:
            raise DesignError("pieces > 0 needs the range of at least one input", field="inputs")
        seen: set[str] = set()
        for r in self.inputs:
            if r.name in seen:
                raise DesignError("given twice", field=f"inputs.{r.name}")
            seen.add(r.name)
            _finite_range(float(r.lower), float(r.upper), f"inputs.{r.name}")
        for name, (lo, hi) in self.initial.items():
            _finite_range(float(lo), float(hi), f"initial_state.{name}")
        self._check_sampling()

    def _check_sampling(self) -> None:
        s = self.sampling
        if not s.outputs:
            raise DesignError("at least one output must be sampled", field="sampling.outputs")
        if not 1 <= s.count <= MAX_SAMPLES:
            raise DesignError(f"must be between 1 and {MAX_SAMPLES}", field="sampling.count")
        if not (math.isfinite(s.min_spacing) and s.min_spacing >= 0):
            raise DesignError("must be a finite number ≥ 0", field="sampling.min_spacing")
        lo, hi = self.window
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo >= hi or lo < self.t_start or hi > self.t_end:
            raise DesignError(
                f"must satisfy {self._start_name} = {self.t_start:g} ≤ start < end ≤ t_end = {self.t_end:g}",
                field="sampling.window",
            )
        if (s.count - 1) * s.min_spacing > hi - lo + 1e-9:
            raise DesignError(
                f"{s.count} samples at least {s.min_spacing:g} apart do not fit in the window [{lo:g}, {hi:g}]",
                field="sampling.count",
            )
        if s.grid_points is not None and s.grid_points < s.count:
            raise DesignError("needs at least as many candidate times as samples", field="sampling.grid_points")
        if _fit_on_grid(self.candidate_times, s.min_spacing) < s.count:
            raise DesignError(
                "the candidate grid is too coarse for the minimum spacing; give more grid points",
                field="sampling.grid_points",
            )

    # ------------------------------------------------------------------ geometry
    @property
    def t0(self) -> float:
        return float(self.template.t0)

    @property
    def t_start(self) -> float:
        """Where the designed part begins: ``t_free`` for a redesign, else ``t0``."""
        return self.t0 if self.t_free is None else float(self.t_free)

    @property
    def _start_name(self) -> str:
        return "t0" if self.t_free is None else "the latest measurement"

    @property
    def window(self) -> tuple[float, float]:
        w = self.sampling.window
        return (self.t_start, float(self.t_end)) if w is None else (float(w[0]), float(w[1]))

    @cached_property
    def candidate_times(self) -> np.ndarray:
        """Candidate sampling times: an even grid of the window, after ``t0`` (the initial state is
        set) or, for a redesign, after the latest measurement."""
        s = self.sampling
        n = s.grid_points or max(25, min(61, 3 * s.count + 1))
        lo, hi = self.window
        grid = np.linspace(lo, hi, n)
        return grid[grid > self.t_start + 1e-12]

    @cached_property
    def piece_edges(self) -> np.ndarray:
        """(pieces + 1,) switch times of the designed inputs."""
        return np.linspace(self.t_start, self.t_end, self.pieces + 1)

    @cached_property
    def _variable_initial(self) -> tuple[str, ...]:
        return tuple(k for k, (lo, hi) in self.initial.items() if hi > lo)

    @cached_property
    def names(self) -> tuple[str, ...]:
        """Names of the entries of the decision vector."""
        inputs = [f"inputs.{r.name}[{k}]" for r in self.inputs for k in range(self.pieces)]
        return (*inputs, *(f"initial_state.{k}" for k in self._variable_initial))

    @property
    def dimension(self) -> int:
        return len(self.names)

    @cached_property
    def lower(self) -> np.ndarray:
        lo = [float(r.lower) for r in self.inputs for _ in range(self.pieces)]
        return np.array(lo + [float(self.initial[k][0]) for k in self._variable_initial], dtype=float)

    @cached_property
    def upper(self) -> np.ndarray:
        hi = [float(r.upper) for r in self.inputs for _ in range(self.pieces)]
        return np.array(hi + [float(self.initial[k][1]) for k in self._variable_initial], dtype=float)

    # ------------------------------------------------------------------ vector ↔ experiment
    def decode(self, z: np.ndarray) -> Experiment:
        """The experiment of vector ``z`` (``t_out`` empty)."""
        z = np.asarray(z, dtype=float)
        if z.shape != (self.dimension,):
            raise ValueError(f"z has shape {z.shape}, the design space has {self.dimension} variables")
        edges = self.piece_edges
        designed = {r.name for r in self.inputs} if self.pieces else set()
        inputs = {k: [list(map(float, p)) for p in v] for k, v in self.template.inputs.items() if k not in designed}
        for i, r in enumerate(self.inputs[: len(self.inputs) if self.pieces else 0]):
            levels = z[i * self.pieces : (i + 1) * self.pieces]
            inputs[r.name] = self._past(r.name) + [
                [float(edges[k]), float(edges[k + 1]), float(v)] for k, v in enumerate(levels)
            ]
        x0 = dict(self.template.initial_state)
        x0.update({k: float(lo) for k, (lo, hi) in self.initial.items() if hi <= lo})
        offset = len(self.inputs) * self.pieces
        x0.update({k: float(z[offset + j]) for j, k in enumerate(self._variable_initial)})
        return replace(self.template, initial_state=x0, inputs=inputs, t_end=float(self.t_end), t_out=())

    def _past(self, name: str) -> list[list[float]]:
        """A redesign's input ``name`` as run before ``t_free`` (nothing for a new experiment)."""
        if self.t_free is None:
            return []
        t = float(self.t_free)
        pieces = ([float(a), min(float(b), t), float(v)] for a, b, v in self.template.inputs.get(name, []))
        return [p for p in pieces if p[0] < t and p[1] > p[0]]

    def encode(self, experiment: Experiment) -> np.ndarray:
        """The vector of ``experiment`` if the space can express it (else ``DesignError`` naming the field)."""
        z: list[float] = []
        edges = self.piece_edges
        for r in self.inputs[: len(self.inputs) if self.pieces else 0]:
            pieces = experiment.inputs.get(r.name, [])
            for k in range(self.pieces):
                a, b = edges[k], edges[k + 1]
                probe = np.linspace(a, b, 5)[1:-1]
                levels = {sum(float(v) for s, e, v in pieces if s < t < e) for t in probe}
                inside = any(a < float(s) < b or a < float(e) < b for s, e, _ in pieces)
                if len(levels) != 1 or inside:
                    raise DesignError(f"not constant on the piece [{a:g}, {b:g}]", field=f"inputs.{r.name}")
                z.append(levels.pop())
        for key in self._variable_initial:
            if key not in experiment.initial_state:
                raise DesignError("missing", field=f"initial_state.{key}")
            z.append(float(experiment.initial_state[key]))
        out = np.array(z, dtype=float)
        if np.any(out < self.lower - 1e-12) or np.any(out > self.upper + 1e-12):
            j = int(np.argmax((out < self.lower - 1e-12) | (out > self.upper + 1e-12)))
            raise DesignError("outside the design space", field=self.names[j])
        return out

    def input_totals(self, Z: np.ndarray) -> dict[str, np.ndarray]:
        """``∫ u dt`` of every designed input over the whole run for each row of ``Z`` (n, dimension)
        → {input: (n,)} (a redesign's past included)."""
        Z = np.atleast_2d(np.asarray(Z, dtype=float))
        widths = np.diff(self.piece_edges)
        return {r.name: Z[:, i * self.pieces : (i + 1) * self.pieces] @ widths + self.past_total(r.name)
                for i, r in enumerate(self.inputs)}

    def past_total(self, name: str) -> float:
        """``∫ u dt`` of input ``name`` before ``t_free`` (a redesign's past; 0 for a new experiment)."""
        return float(sum((b - a) * v for a, b, v in self._past(name)))

    # ------------------------------------------------------------------ sampling
    def uniform_samples(self) -> dict[str, tuple[float, ...]]:
        """``count`` equally spaced times over the window for every sampled output."""
        lo, hi = self.window
        times = (
            uniform_times(lo, hi, self.sampling.count)
            if lo <= self.t_start
            else tuple(float(t) for t in np.linspace(lo, hi, self.sampling.count))
        )
        return {o: times for o in self.sampling.outputs}

    def random_point(self, rng: np.random.Generator) -> tuple[np.ndarray, dict[str, tuple[float, ...]]]:
        """A uniformly random vector and random sampling times on the candidate grid (spacing respected)."""
        z = self.lower + (self.upper - self.lower) * rng.random(self.dimension)
        groups = [self.sampling.outputs] if self.sampling.shared else [(o,) for o in self.sampling.outputs]
        t_samples: dict[str, tuple[float, ...]] = {}
        for g in groups:
            times = _random_on_grid(self.candidate_times, self.sampling.count, self.sampling.min_spacing, rng)
            t_samples.update({o: times for o in g})
        return z, t_samples

    # ------------------------------------------------------------------ model checks
    def check(self, spec: ModelSpec) -> None:
        """Raise ``DesignError`` naming the field if ``spec`` cannot run the designs of this space."""
        for r in self.inputs:
            if r.name not in spec.inputs:
                known = ", ".join(spec.inputs) or "none"
                raise DesignError(f"the model has no input {r.name!r} (inputs: {known})", field=f"inputs.{r.name}")
        for o in self.sampling.outputs:
            if o not in spec.outputs:
                raise DesignError(f"the model has no output {o!r}", field="sampling.outputs")
        probe = self.decode(self.lower).with_t_out([float(self.t_end)])
        try:
            prepare(spec, extend_experiments(spec, [probe]), spec.constants)
        except (ExperimentError, SpecError) as exc:
            raise DesignError(exc.message, field=exc.field) from None


def _fit_on_grid(grid: np.ndarray, spacing: float) -> int:
    """How many grid times fit at least ``spacing`` apart (left to right)."""
    n, last = 0, -math.inf
    for t in grid:
        if t - last >= spacing - 1e-9:
            n, last = n + 1, float(t)
    return n


def _random_on_grid(grid: np.ndarray, count: int, spacing: float, rng: np.random.Generator) -> tuple[float, ...]:
    """``count`` random grid times at least ``spacing`` apart (uniform over grid order, then repaired)."""
    for _ in range(100):
        chosen: list[float] = []
        for t in rng.permutation(grid):
            if all(abs(t - c) >= spacing - 1e-9 for c in chosen):
                chosen.append(float(t))
            if len(chosen) == count:
                return tuple(sorted(chosen))
    picks = np.linspace(0, grid.size - 1, count).round().astype(int)  # pragma: no cover - tight windows
    return tuple(float(grid[i]) for i in picks)


def samples_by_output(outputs: Sequence[str], times: Sequence[float]) -> dict[str, tuple[float, ...]]:
    """The same sampling times for every output."""
    t = tuple(float(x) for x in times)
    return {o: t for o in outputs}
