"""The closed loop offline: a virtual plant runs a design, the rivals are refitted, ΔBIC decides.

Round r: ``propose(rivals)`` gives the next experiment; the plant (a model with the hidden effect
and its true parameters) is simulated on it and Table II-type noise is added with the round's
Generator; every rival is refitted on all data (warm start from its previous estimate plus LHS
starts in a box around it) and ranked by BIC. The loop stops when the leader's margin reaches
``margin`` or after ``max_rounds`` designed experiments.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from igbt_core.design.discrimination import Rival, rival
from igbt_core.design.space import DesignPoint
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Measurement, Problem
from igbt_core.estimation.refinement import Tracker, lhs_starts, local_refine
from igbt_core.models.spec import ModelSpec
from igbt_core.simulate.batch import simulate
from igbt_core.simulate.initial_states import extend_experiments

__all__ = ["LoopOutcome", "Plant", "plant_measurements", "refit_rivals", "run_loop"]


@dataclass(frozen=True)
class Plant:
    """The virtual plant: a model (with the hidden effect), its true parameters (linear) and noise."""

    model: ModelSpec
    theta: np.ndarray
    noise: NoiseModel


@dataclass(frozen=True)
class LoopOutcome:
    """One noise seed: designed experiments used, BIC ranking (best first), the leader's margin,
    ΔBIC of the best wrong rival against the true one after each round, and the verdict."""

    seed: int
    rounds: int
    ranking: tuple[str, ...]
    margin: float
    delta_bic: tuple[float, ...]
    correct: bool


def plant_measurements(plant: Plant, point: DesignPoint, rng: np.random.Generator) -> list[Measurement]:
    """Noisy measurements of ``plant`` at the design's sampling times (σ at the true values, eq 20)."""
    times = point.sample_times()
    exp = extend_experiments(plant.model, [point.experiment.with_t_out(times.tolist())])[0]
    res = simulate(plant.model, plant.theta, [exp])
    if not res.feasible[0]:
        raise ValueError("the plant cannot be simulated on the design")
    traj = res.trajectory(0, 0)
    true = {o: traj[o] for o in point.t_samples}
    noisy = plant.noise.sample(true, rng)
    out = []
    for o, ts in point.t_samples.items():
        for t in ts:
            k = int(np.argmin(np.abs(traj["t"] - float(t))))
            out.append(Measurement(point.experiment.id, float(t), o, float(noisy[o][k])))
    return out


def refit_rivals(
    rivals: Sequence[Rival],
    data: Problem,
    rng: np.random.Generator,
    *,
    n_starts: int = 2,
    box_log10: float = 0.5,
    max_nfev: int = 80,
) -> list[Rival]:
    """Every rival refitted on ``data`` (its model on the same experiments and measurements)."""
    out = []
    for r in rivals:
        problem = Problem(r.model, extend_experiments(r.model, data.experiments), data.measurements, data.noise)
        lo, hi = problem.log10_bounds()
        starts = [np.clip(r.x_log10, lo, hi)]
        if n_starts:
            starts += list(
                lhs_starts(n_starts, np.maximum(lo, r.x_log10 - box_log10), np.minimum(hi, r.x_log10 + box_log10), rng)
            )
        best = min(
            (local_refine(problem, s, lo, hi, Tracker(), max_nfev=max_nfev, tol=1e-6) for s in starts),
            key=lambda run: run.phi,
        )
        out.append(rival(r.label, problem, np.asarray(best.x)))
    return out


def _ranking(rivals: Sequence[Rival]) -> tuple[tuple[str, ...], float]:
    order = sorted(rivals, key=lambda r: r.bic)
    margin = order[1].bic - order[0].bic if len(order) > 1 else math.inf
    return tuple(r.label for r in order), float(margin)


def run_loop(
    rivals: Sequence[Rival],
    data: Problem,
    plant: Plant,
    true_label: str,
    propose: Callable[[Sequence[Rival], int], DesignPoint],
    seed: int,
    *,
    max_rounds: int = 2,
    margin: float = 10.0,
) -> LoopOutcome:
    """Run up to ``max_rounds`` designed experiments on the plant with noise seed ``seed``."""
    rng = np.random.default_rng(seed)
    current = list(rivals)
    deltas: list[float] = []
    ranking, lead = _ranking(current)
    rounds = 0
    for rnd in range(1, max_rounds + 1):
        point = propose(current, rnd)
        point = replace(point, experiment=replace(point.experiment, id=f"{point.experiment.id}_r{rnd}"))
        new = plant_measurements(plant, point, rng)
        data = Problem(
            data.model, [*data.experiments, point.experiment.with_t_out(())], [*data.measurements, *new], data.noise
        )
        current = refit_rivals(current, data, rng)
        rounds = rnd
        ranking, lead = _ranking(current)
        true = next(r for r in current if r.label == true_label)
        deltas.append(min(r.bic for r in current if r.label != true_label) - true.bic)
        if lead >= margin:
            break
    correct = ranking[0] == true_label and lead >= margin
    return LoopOutcome(seed, rounds, ranking, lead, tuple(deltas), bool(correct))
