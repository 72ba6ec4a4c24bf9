"""``design_experiment``: the next experiment's inputs, initial state and sampling times.

Stages: validate the request (``DesignError`` naming the field) → optimise the decision vector
(differential evolution + polish, sampling times chosen per candidate) → exchange passes on the
final design's sampling times → value the design and the baseline with the same criterion →
report (expected CIs, or the rivals' separation, predictions and ΔBIC outlook) and explain.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from igbt_core.design.constraints import Constraints
from igbt_core.design.criteria import gain as criterion_gain
from igbt_core.design.discrimination import DiscriminationObjective
from igbt_core.design.errors import DESIGN_STATUS, OK, STATUS_NAMES, DesignError
from igbt_core.design.evaluate import Evaluation, added_initial_states, feasibility, run_designs, simulation_times
from igbt_core.design.optimise import INFEASIBLE, OptimiserSettings, OptimiserTrace, optimise
from igbt_core.design.precision import PrecisionObjective
from igbt_core.design.result import BicOutlook, DesignResult, DiscriminationReport
from igbt_core.design.space import DesignPoint, DesignSpace
from igbt_core.design.text import explain_discrimination, explain_precision
from igbt_core.simulate.batch import SimOptions

__all__ = ["Baseline", "design_experiment", "evaluate_designs", "point_status"]

Objective = PrecisionObjective | DiscriminationObjective


@dataclass(frozen=True)
class Baseline:
    """What the design is compared with: a named experiment with fixed sampling times."""

    name: str
    point: DesignPoint


def _validate(objective: Objective, space: DesignSpace, constraints: Constraints) -> None:
    for model in objective.models:
        space.check(model)
        constraints.check(model, space)


def evaluate_designs(
    objective: Objective,
    space: DesignSpace,
    constraints: Constraints,
    Z: np.ndarray,
    *,
    polish: int = 0,
    options: SimOptions | None = None,
) -> Evaluation:
    """Judge the design vectors ``Z`` (S, dimension): values, statuses and chosen sampling times."""
    Z = np.atleast_2d(np.asarray(Z, float))
    experiments = [space.decode(z) for z in Z]
    return objective.evaluate(space, constraints, experiments, space.input_totals(Z), polish=polish, options=options)


def point_status(objective: Objective, space: DesignSpace, constraints: Constraints, point: DesignPoint) -> int:
    """The status (``DESIGN_STATUS``) of a design with fixed sampling times: simulated by every model
    of the objective at its first parameter sample on the space's simulation grid."""
    times = np.union1d(simulation_times(space), point.sample_times())
    runs = [
        run_designs(
            m,
            theta[None, :],
            [point.experiment],
            times,
            sensitivities=False,
            added=added_initial_states(m, point.experiment),
        )
        for m, theta in zip(objective.models, objective.estimates, strict=True)
    ]
    totals = {
        k: np.array([sum((float(b) - float(a)) * float(v) for a, b, v in p)])
        for k, p in point.experiment.inputs.items()
    }
    status, _ = feasibility(runs, constraints, totals)
    return int(status[0])


def _baseline_default(space: DesignSpace) -> Baseline:
    z = 0.5 * (space.lower + space.upper)
    return Baseline("the mid-range design, evenly sampled", DesignPoint(space.decode(z), space.uniform_samples()))


def design_experiment(
    objective: Objective,
    space: DesignSpace,
    constraints: Constraints | None = None,
    *,
    rng: np.random.Generator,
    baseline: Baseline | None = None,
    settings: OptimiserSettings | None = None,
    seed: int | None = None,
) -> DesignResult:
    """Optimise the next experiment for ``objective`` within ``space`` under ``constraints``.

    ``baseline`` (default: the middle of the design space, evenly sampled) is valued with the same
    criterion; ``gain`` is the criterion's improvement ratio over it (for discrimination the ratio
    of separations in σ). ``seed`` is only recorded. Raises ``DesignError`` naming the field when
    the request is impossible or no feasible design is found within the budget.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    t_start = time.perf_counter()
    constraints = constraints or Constraints()
    settings = settings or OptimiserSettings()
    _validate(objective, space, constraints)
    baseline = baseline or _baseline_default(space)
    counts: Counter[int] = Counter()
    search = SimOptions(rtol=settings.search_rtol, atol=settings.search_rtol * 1e-2)

    def fun(Z: np.ndarray) -> np.ndarray:
        ev = evaluate_designs(objective, space, constraints, Z, options=search)
        counts.update(int(s) for s in ev.status)
        penalty = INFEASIBLE + ev.violation + 1.0
        return np.where(ev.status == OK, -np.nan_to_num(ev.score, nan=-INFEASIBLE), penalty)

    try:
        x0 = space.encode(baseline.point.experiment)
    except DesignError:
        x0 = None
    trace = optimise(fun, space.lower, space.upper, settings, rng, x0=x0)
    if not trace.fun < INFEASIBLE:
        common = max((s for s in counts if s != OK), key=lambda s: counts[s], default=OK)
        raise DesignError(
            f"no feasible design in {trace.n_eval} candidates; most failed because {DESIGN_STATUS[common]}",
            field="constraints",
        )
    point, value, outlook = _final_choice(objective, space, constraints, trace, settings, x0)
    return _result(objective, point, value, outlook, baseline, trace, counts, space, seed, t_start)


def _candidates(trace: OptimiserTrace, space: DesignSpace, k: int, x0: np.ndarray | None) -> list[np.ndarray]:
    """The polished best, the baseline's own vector (when the space can express it) and the best
    distinct feasible members of the last population (≤ k in all)."""
    out = [np.asarray(trace.x, float)]
    if x0 is not None and k > 1:
        out.append(np.asarray(x0, float))
    width = np.maximum(space.upper - space.lower, 1e-12)
    for i in np.argsort(trace.energies):
        if len(out) >= k or not trace.energies[i] < INFEASIBLE:
            break
        z = np.asarray(trace.population[i], float)
        if all(np.max(np.abs(z - o) / width) > 1e-3 for o in out):
            out.append(z)
    return out


def _final_choice(
    objective: Objective,
    space: DesignSpace,
    constraints: Constraints,
    trace: OptimiserTrace,
    settings: OptimiserSettings,
    x0: np.ndarray | None,
) -> tuple[DesignPoint, float, tuple[BicOutlook, ...] | None]:
    """Exchange passes on the sampling of the final candidates; for discrimination with refittable
    rivals, the one of the ``refit_candidates`` best (and the baseline's inputs) whose worst expected
    ΔBIC from the agreement gap is highest."""
    refit = isinstance(objective, DiscriminationObjective) and objective.can_refit and settings.refit_candidates > 1
    best: tuple[float, DesignPoint, float, tuple[BicOutlook, ...] | None] | None = None
    for z in _candidates(trace, space, settings.refit_candidates if refit else 1, x0):
        ev = evaluate_designs(objective, space, constraints, z[None, :], polish=settings.exchange)
        if ev.status[0] != OK:
            continue
        point = DesignPoint(space.decode(z), ev.t_samples[0])
        outlook = None
        rank = float(ev.score[0])
        if refit and isinstance(objective, DiscriminationObjective):
            outlook = objective.refit_outlook(point)
            rank = min((b.expected for b in outlook), default=-math.inf)
            rank = rank if math.isfinite(rank) else -math.inf
        if best is None or rank > best[0]:
            best = (rank, point, float(ev.value[0]), outlook)
    if best is None:  # pragma: no cover - the optimiser's best is feasible by construction
        raise DesignError("the optimised design turned infeasible at full accuracy", field="design")
    return best[1], best[2], best[3]


def _result(
    objective: Objective,
    point: DesignPoint,
    value: float,
    outlook: tuple[BicOutlook, ...] | None,
    baseline: Baseline,
    trace: OptimiserTrace,
    counts: Counter[int],
    space: DesignSpace,
    seed: int | None,
    t_start: float,
) -> DesignResult:
    base_value = objective.evaluate_point(baseline.point)
    precision = discrimination = None
    if isinstance(objective, PrecisionObjective):
        g = criterion_gain(value, base_value, objective.criterion)
        precision = objective.report(point)
        text = explain_precision(objective.criterion, point, g, baseline.name, precision)
    else:
        discrimination = objective.report(point, base_value, outlook, objective.refit_outlook(baseline.point))
        g = _separation_gain(discrimination)
        text = explain_discrimination(point, baseline.name, discrimination)
    return DesignResult(
        objective=objective.name,
        criterion=objective.criterion,
        design=point,
        criterion_value=value,
        baseline=baseline.name,
        baseline_value=base_value,
        gain=g,
        precision=precision,
        discrimination=discrimination,
        text=text,
        seed=seed,
        seconds=time.perf_counter() - t_start,
        evaluations=int(trace.n_eval) + 1,
        status_counts={STATUS_NAMES[k]: int(v) for k, v in sorted(counts.items())},
        variables=dict(zip(space.names, (float(v) for v in trace.x), strict=True)),
    )


def _separation_gain(d: DiscriminationReport) -> float:
    """Ratio of separations in σ: the refitted (agreement) ones when available, else the linearised."""
    a, b = d.robust_separation_sigma, d.baseline_robust_separation_sigma
    if not (math.isfinite(a) and math.isfinite(b)):
        a, b = d.separation_sigma, d.baseline_separation_sigma
    return a / b if b > 0 else math.inf
