"""Which physical effect is missing? Rank candidate effects by refitting extended models.

The workflow, one module per stage:

1. refit the baseline with the same care as every candidate (:mod:`~igbt_core.discovery.refit`:
   the estimate plus ``n_starts + 1`` LHS starts in a box around it), so that an under-converged
   baseline does not inflate every improvement, and diagnose it
   (:mod:`~igbt_core.discovery.diagnostics`);
2. for every applicable candidate (effect × target, :mod:`~igbt_core.discovery.effects`) build
   the extended model (M_id recomputed), refit it and weigh its evidence — ΔΦ, LR test, ΔAIC,
   ΔBIC, validation (:mod:`~igbt_core.discovery.candidates`);
3. rank them, name a near-equivalent runner-up and the experiment that separates the two, and
   state the verdict (:mod:`~igbt_core.discovery.ranking`, :mod:`~igbt_core.discovery.discrimination`).

Results are frozen dataclasses; the service makes their JSON (``service.diagnoses``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from igbt_core.discovery.candidates import Baseline, CandidateEffect, evaluate_candidate
from igbt_core.discovery.diagnostics import Diagnosis, diagnose
from igbt_core.discovery.effect import Effect
from igbt_core.discovery.effects import EFFECTS
from igbt_core.discovery.innovations import validation_problem as _validation_problem
from igbt_core.discovery.ranking import Ranking, Skipped, rank
from igbt_core.discovery.refit import (
    Fit,
    Precompiler,
    RefitBudget,
    precompile,
    refit,
    serial_numba,
    start_box,
    typical_states,
)
from igbt_core.errors import ConfigError
from igbt_core.estimation.problem import Problem
from igbt_core.identifiability import IdentifiabilityAssumption
from igbt_core.models.spec import ModelSpec
from igbt_core.simulate.experiment import Experiment
from igbt_core.simulate.initial_states import extend_experiments

__all__ = [
    "ErrorSummary",
    "FittedImprovement",
    "ImprovementResult",
    "InitialEstimate",
    "analyse_improvements",
    "error_summary",
    "fit_and_report",
    "improvement_report",
    "rank_effects",
]

_OPTIONS = ("alpha", "bic_threshold", "close_margin")


@dataclass(frozen=True)
class ImprovementResult:
    """The refitted baseline and its diagnosis, the ranking of the candidates, wall seconds, the budget."""

    baseline: Fit
    diagnosis: Diagnosis
    ranking: Ranking
    seconds: float
    budget: RefitBudget


@dataclass(frozen=True)
class InitialEstimate:
    """How the estimate that :func:`fit_and_report` diagnosed was obtained (``method`` "given" or "M5")."""

    method: str
    objective: float | None = None
    n_eval: int | None = None
    seconds: float | None = None


@dataclass(frozen=True)
class FittedImprovement:
    """:func:`fit_and_report`: the estimate it started from, and the improvement report at it."""

    estimate: InitialEstimate
    improvement: ImprovementResult


@dataclass(frozen=True)
class ErrorSummary:
    """One entry of a model's error history: Φ, AIC = Φ + 2p, BIC = Φ + p ln m, NRMSE_total (fit +
    validation experiments) and the adequacy verdict."""

    model: str
    effects: tuple[str, ...]
    n_parameters: int
    n_measurements: int
    objective: float
    aic: float
    bic: float
    chi2_p_value: float
    nrmse_total: float
    validation_nrmse_total: float | None
    validation_objective: float | None
    adequate: bool


def _effect_list(effects: Sequence[str | Effect] | None) -> list[Effect]:
    if effects is None:
        return list(EFFECTS.values())
    out = []
    for e in effects:
        if isinstance(e, Effect):
            out.append(e)
        elif e in EFFECTS:
            out.append(EFFECTS[e])
        else:
            raise ValueError(f"effects: unknown effect {e!r}; known: {', '.join(EFFECTS)}")
    return out


def _baseline(
    problem: Problem,
    vproblem: Problem | None,
    x: np.ndarray,
    budget: RefitBudget,
    box: tuple[np.ndarray, np.ndarray] | None,
    rng: np.random.Generator,
) -> Baseline:
    blo, bhi = start_box(problem, x, budget.box_log10, box)
    fit = refit(problem, [x], blo, bhi, replace(budget, n_starts=budget.n_starts + 1), rng)
    diag = diagnose(problem, fit.x, validation=vproblem)
    return Baseline(problem, vproblem, fit, diag, typical_states(problem, fit.x))


def _candidates(
    pairs: Sequence[tuple[Effect, str]],
    base: Baseline,
    budget: RefitBudget,
    box: tuple[np.ndarray, np.ndarray] | None,
    rng: np.random.Generator,
    t_start: float,
    ahead: Precompiler | None = None,
) -> tuple[list[CandidateEffect], list[Skipped]]:
    """Every (effect, target) evaluated in order, until the time budget runs out (``ahead``: the
    candidates' kernels compiling ahead, waited for one by one)."""
    candidates: list[CandidateEffect] = []
    skipped: list[Skipped] = []
    for k, (effect, target) in enumerate(pairs):
        if budget.max_seconds is not None and time.perf_counter() - t_start > budget.max_seconds:
            skipped.append(Skipped(effect.name, target, "time budget exhausted"))
            continue
        if ahead is not None:
            ahead.wait(k)
        try:
            candidates.append(evaluate_candidate(effect, target, base, budget, box, rng))
        except (ValueError, ArithmeticError) as exc:
            skipped.append(Skipped(effect.name, target, str(exc)))
    return candidates, skipped


def analyse_improvements(
    problem: Problem,
    x_log10: np.ndarray,
    *,
    rng: np.random.Generator,
    validation_problem: Problem | None = None,
    effects: Sequence[str | Effect] | None = None,
    budget: RefitBudget | None = None,
    box: tuple[np.ndarray, np.ndarray] | None = None,
    alpha: float = 0.01,
    bic_threshold: float = 6.0,
    close_margin: float = 10.0,
) -> ImprovementResult:
    """Refit the baseline, diagnose it, and refit and rank every applicable candidate effect.

    ``box`` (log10 lower, upper): a tightened box for the base parameters' LHS starts instead
    of ``x ± budget.box_log10``. ``close_margin``: a runner-up within this ΔBIC of the best is
    reported as near-equivalent, with the experiment that separates them. ``effects``: names in
    :data:`~igbt_core.discovery.effects.EFFECTS` or :class:`~igbt_core.discovery.effect.Effect`
    objects (e.g. :func:`~igbt_core.discovery.custom.custom_effect`). ``validation_problem``:
    default, the problem's own validation experiments with data.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    t_start = time.perf_counter()
    budget = budget or RefitBudget()
    vproblem = validation_problem if validation_problem is not None else _validation_problem(problem)
    x = np.asarray(x_log10, float)
    pairs = [(e, t) for e in _effect_list(effects) for t in e.targets(problem.model)]
    ahead = precompile([e.apply(problem.model, t) for e, t in pairs])
    with serial_numba():
        base = _baseline(problem, vproblem, x, budget, box, rng)
        try:
            candidates, skipped = _candidates(pairs, base, budget, box, rng, t_start, ahead)
        finally:
            ahead.close()
        ranking = rank(
            candidates,
            skipped,
            base.diagnosis,
            problem,
            alpha=alpha,
            bic_threshold=bic_threshold,
            close_margin=close_margin,
        )
    return ImprovementResult(base.fit, base.diagnosis, ranking, time.perf_counter() - t_start, budget)


def rank_effects(problem: Problem, x_log10: np.ndarray, **options: Any) -> tuple[CandidateEffect, ...]:
    """The candidates of :func:`analyse_improvements` (same keyword ``options``), best first."""
    return analyse_improvements(problem, x_log10, **options).ranking.candidates


def improvement_report(
    problem: Problem, x_log10: np.ndarray, *, options: Mapping[str, Any] | None = None, **kwargs: Any
) -> ImprovementResult:
    """:func:`analyse_improvements` (its keyword arguments in ``kwargs``) with ``options`` — the
    ``alpha``, ``bic_threshold``, ``close_margin`` overrides — as a mapping from user input
    (``GET /diagnostics``, ``igbt diagnose``); an unknown option raises ``ConfigError`` naming
    ``options.<name>``."""
    opts = dict(options or {})
    unknown = sorted(set(opts) - set(_OPTIONS))
    if unknown:
        raise ConfigError("unknown option", field=f"options.{unknown[0]}")
    return analyse_improvements(problem, x_log10, **kwargs, **opts)


def error_summary(problem: Problem, x_log10: np.ndarray, *, validation_problem: Problem | None = None) -> ErrorSummary:
    """One entry of a model's error history at ``x_log10`` (see :class:`ErrorSummary`)."""
    vproblem = validation_problem if validation_problem is not None else _validation_problem(problem)
    with serial_numba():
        d = diagnose(problem, np.asarray(x_log10, float), validation=vproblem)
    p, m = problem.n_parameters, problem.n_measurements
    return ErrorSummary(
        model=problem.model.name,
        effects=tuple(problem.model.effects),
        n_parameters=p,
        n_measurements=m,
        objective=d.objective,
        aic=d.objective + 2 * p,
        bic=d.objective + p * math.log(m),
        chi2_p_value=d.chi2_p_value,
        nrmse_total=d.nrmse_total,
        validation_nrmse_total=d.validation.nrmse_total if d.validation is not None else None,
        validation_objective=d.validation.objective if d.validation is not None else None,
        adequate=d.adequate,
    )


def fit_and_report(
    spec: ModelSpec,
    experiments: Sequence[Experiment],
    measurements: Sequence[Any],
    noise: Any,
    *,
    rng: np.random.Generator,
    x_log10: np.ndarray | None = None,
    n_sim: int = 500,
    n_ref: int = 5,
    effects: Sequence[str | Effect] | None = None,
    budget: RefitBudget | None = None,
    options: Mapping[str, Any] | None = None,
) -> FittedImprovement:
    """``igbt diagnose``: build the problem (added states get their default x0), fit it with M5
    (IG bound tightening, computed M_id) unless ``x_log10`` is given, then :func:`improvement_report`."""
    from igbt_core.estimation.methods import identify, preset

    problem = Problem(spec, extend_experiments(spec, experiments), measurements, noise)
    estimate = InitialEstimate("given")
    if x_log10 is None:
        m_id, _ = IdentifiabilityAssumption().m_id(spec.to_symbolic())
        with serial_numba():
            fit = identify(problem, preset("M5", n_sim=n_sim, n_ref=n_ref), rng, m_id=m_id)
        x_log10 = fit.x
        estimate = InitialEstimate("M5", float(fit.objective), int(fit.n_eval), float(fit.seconds))
    report = improvement_report(problem, x_log10, rng=rng, effects=effects, budget=budget, options=options)
    return FittedImprovement(estimate, report)
