"""Online re-identification: re-rank cached screening samples, re-tighten, warm-started refit.

One call of :func:`reidentify` turns the current experiments and measurements (plus the
:class:`~igbt_core.estimation.state.OnlineState` kept from the previous call) into an
:class:`~igbt_core.estimation.estimate.Estimate`: parameters with 95 % confidence intervals from
the Fisher information, prior and tightened bounds, the outputs that identify each parameter, Φ,
NRMSE per experiment and output, evaluation counts, timings and predicted trajectories with bands
on a dense grid. The stages, each its own function:

1. :func:`update_screening` — simulate only what is new or changed, re-rank every cached sample;
2. :func:`tighten_box` — identifiability-guided tightening (eq 10) around the elites;
3. :func:`choose_starts` — the previous estimate, the best cached sample, LHS starts;
4. :func:`refine` — the warm start, plus exploration starts when they may matter (:func:`_explore`);
5. :func:`summarise` — covariance, parameter estimates, bands and NRMSE (``summary``).

What is reused between calls: the screening samples and their trajectories on each experiment's
dense grid (new measurements are ranked by reading them off — no new simulation; only an
experiment whose inputs, initial state or horizon changed is re-simulated), the identifiability
matrix and the previous estimate (the first start of the warm multi-start).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from igbt_core.errors import IgbtError
from igbt_core.estimation.config import StudyConfig
from igbt_core.estimation.estimate import (
    Estimate,
    EstimateStatus,
    EvaluationCounts,
    ExplorationDecision,
    MIdBlock,
    ParameterEstimate,
    StateRebuilt,
    Trajectory,
)
from igbt_core.estimation.metrics import nrmse_mean
from igbt_core.estimation.problem import Measurement, Problem
from igbt_core.estimation.refinement import LocalRun, Tracker, lhs_starts, local_refine
from igbt_core.estimation.sampling import latin_hypercube_log10
from igbt_core.estimation.screening import Ranking, ScreeningCache, tighten
from igbt_core.estimation.state import OnlineState
from igbt_core.estimation.summary import (
    GRID_POINTS,
    bands,
    dense_grid,
    nrmse_sum,
    nrmse_table,
    parameter_estimates,
    prior_only_estimates,
    uncertainty,
)
from igbt_core.estimation.tightening import TightenedBox
from igbt_core.models.builtin import TABLE3_M_ID
from igbt_core.models.spec import ModelSpec
from igbt_core.simulate.batch import compile_model
from igbt_core.simulate.experiment import Experiment
from igbt_core.simulate.initial_states import extend_experiments

__all__ = [
    "GRID_POINTS",
    "Estimate",
    "FitFailedError",
    "Measurement",
    "OnlineState",
    "PredictionInputError",
    "StudyConfig",
    "choose_starts",
    "dense_grid",
    "predict",
    "refine",
    "reidentify",
    "summarise",
    "tighten_box",
    "uncertainty",
    "update_screening",
]

WARMUP_UPDATES = 5  # the first updates always explore: few data, the basin may still change


class PredictionInputError(IgbtError):
    """:func:`predict` got unusable parameter values or covariance; ``field`` names which
    (``parameters.K_SX``, ``covariance_log10``)."""

    def __init__(self, message: str, *, field: str) -> None:
        super().__init__(message, field=field)


@dataclass(frozen=True)
class StartPlan:
    """Stage 3: the refinement box ``[lo, hi]`` (log10, p) and the starts (log10, warm one first)."""

    lo: np.ndarray
    hi: np.ndarray
    starts: list[np.ndarray]
    warm: bool  # starts[0] is the previous estimate


@dataclass(frozen=True)
class Refined:
    """Stage 4: every local run, the best one, the evaluations spent and the exploration decision."""

    runs: list[LocalRun]
    best: LocalRun
    n_eval: int
    exploration: ExplorationDecision


# ------------------------------------------------------------------------------------ helpers
def _explore(
    config: StudyConfig, state: OnlineState, warm_run: Any, n_measurements: int, new_sims: int
) -> tuple[bool, str]:
    """Should a warm update also run the exploration starts? Yes for the first updates, after new
    simulations (inputs or model changed), when the warm start did not converge, every
    ``explore_every``-th update, and when Φ rose more than the new residuals explain: under the
    noise model each of the m new standardised residuals adds ≈ 1 to Φ (χ²_m: mean m, sd √(2m)),
    so a rise above m + 3√(2m) says the new data disagree with the current basin."""
    last = state.meta.get("last_fit")
    if config.explore_every <= 1:
        return True, "explore_every = 1: every update"
    if state.updates < WARMUP_UPDATES:
        return True, f"one of the first {WARMUP_UPDATES} updates"
    if new_sims:
        return True, "new simulations (an experiment's inputs or the model changed)"
    if not isinstance(last, dict) or not math.isfinite(float(last.get("objective", math.inf))):
        return True, "no previous fit to compare with"
    if not math.isfinite(warm_run.phi) or "budget" in warm_run.status or "maximum" in warm_run.status:
        return True, "the warm start did not converge"
    m = max(n_measurements - int(last["n_measurements"]), 0)
    rise = warm_run.phi - float(last["objective"])
    limit = m + 3.0 * math.sqrt(2.0 * max(m, 1))
    if rise > limit:
        return True, f"Φ rose by {rise:.3g} for {m} new residuals (> {limit:.3g}): the new data disagree"
    if state.updates % config.explore_every == 0:
        return True, f"every {config.explore_every}th update"
    return False, f"Φ rose by {rise:.3g} for {m} new residuals (≤ {limit:.3g}): consistent with the estimate"


def _m_id(config: StudyConfig) -> tuple[np.ndarray, str]:
    if isinstance(config.m_id, str):
        if config.m_id == "table3":
            return np.array(TABLE3_M_ID, dtype=np.int8), "paper's Table III (supplied)"
        return config.computed_m_id()
    return np.asarray(config.m_id, dtype=np.int8), "supplied by the user"


def _usable_state(state: OnlineState | None, model_key: str) -> tuple[OnlineState, StateRebuilt | None]:
    """The state to continue from, or a fresh one — with the reason when a kept state is dropped."""
    if state is None:
        return OnlineState(model_key=model_key), None
    if state.rebuild_reason is not None:
        return OnlineState(model_key=model_key), StateRebuilt(state.rebuild_reason)
    if state.model_key != model_key:
        reason = f"the stored online state belongs to another model (key {state.model_key}, now {model_key})"
        return OnlineState(model_key=model_key), StateRebuilt(reason)
    return state, None


def _m_id_block(state: OnlineState, spec: ModelSpec) -> MIdBlock | None:
    if state.m_id is None:
        return None
    return MIdBlock(
        matrix=np.asarray(state.m_id),
        outputs=tuple(spec.output_names),
        parameters=tuple(spec.parameter_names),
        assumption=state.m_id_assumption,
    )


# ------------------------------------------------------------------------------------- stages
def update_screening(
    state: OnlineState,
    compiled: Any,
    problem: Problem,
    experiments: Sequence[Experiment],
    config: StudyConfig,
    *,
    distributed: Any = None,
) -> tuple[Ranking, int]:
    """Stage 1: the screening cache (LHS of ``n_sim`` samples in the prior box, seeded with the
    study's seed, on first use), each fit experiment simulated on its dense grid only if new or
    changed, and every sample re-ranked on the current data. Returns the ranking and how many
    experiments were (re-)simulated per sample."""
    spec = config.model
    if state.cache is None:
        lo, hi = np.array(spec.lower_bounds), np.array(spec.upper_bounds)
        samples = latin_hypercube_log10(config.n_sim, lo, hi, np.random.default_rng(config.seed))
        state.cache = ScreeningCache(model_key=compiled.key, samples=samples, seed=config.seed)
    before = state.cache.simulations
    for exp in problem.fit_experiments:
        original = next(e for e in experiments if e.id == exp.id)
        state.cache.update_experiment(
            compiled,
            original.with_t_out(dense_grid(original).tolist()),
            constants=dict(spec.constants),
            spec=spec,
            distributed=distributed,
        )
    new_sims = (state.cache.simulations - before) // max(state.cache.n, 1)
    return state.cache.rank(problem, by_experiment=bool(config.per_group)), int(new_sims)


def tighten_box(state: OnlineState, ranking: Ranking, config: StudyConfig,
                fit_experiments: Sequence[Experiment] = ()) -> TightenedBox:
    """Stage 2: identifiability-guided tightening (eq 10) around each output's ``n_best`` elites.
    With per-group parameters, per output and group (``PerGroup.tighten``: a group's parameters
    from its own experiments' elites, shared ones from every group's)."""
    spec = config.model
    assert state.cache is not None and state.m_id is not None
    n_best = min(config.n_best, max(int(ranking.feasible.sum()), 1))
    if config.per_group and ranking.phi_exp_out is not None:
        return config.per_group.tighten(state.cache.samples, ranking, state.m_id, spec, fit_experiments, n_best)
    return tighten(
        state.cache.samples,
        ranking,
        mode="ig",
        n_best=n_best,
        m_id=state.m_id,
        prior_lower=np.array(spec.lower_bounds),
        prior_upper=np.array(spec.upper_bounds),
        output_names=spec.output_names,
        min_log10_width=0.05,
    )


def choose_starts(
    config: StudyConfig, state: OnlineState, box: TightenedBox, ranking: Ranking, rng: np.random.Generator
) -> StartPlan:
    """Stage 3: the tightened box (widened to hold the last estimate) and the starts — the previous
    estimate, the best cached sample, then LHS starts drawn with ``rng`` (cold: the full
    multi-start of ``n_ref``; warm: one fresh exploration start)."""
    spec = config.model
    prior_lo, prior_hi = np.array(spec.lower_bounds), np.array(spec.upper_bounds)
    lo, hi = np.log10(box.lower), np.log10(box.upper)
    starts: list[np.ndarray] = []
    if state.previous_x is not None and state.previous_x.shape == lo.shape:
        prev = np.clip(state.previous_x, np.log10(prior_lo), np.log10(prior_hi))
        lo, hi = np.minimum(lo, prev), np.maximum(hi, prev)
        starts.append(prev)
    if ranking.feasible.any():
        assert state.cache is not None
        starts.append(np.log10(state.cache.samples[int(np.argmin(ranking.phi))]))
    if state.previous_x is None:
        n_lhs = max(config.n_ref - len(starts), 1 if not starts else 0)  # cold: the full multi-start
    else:
        n_lhs = 1 if config.n_ref > len(starts) else 0  # warm: one fresh exploration start per update
    if n_lhs:
        starts.extend(lhs_starts(n_lhs, lo, hi, rng))
    return StartPlan(lo=lo, hi=hi, starts=starts[: max(config.n_ref, 1)], warm=state.previous_x is not None)


def refine(config: StudyConfig, state: OnlineState, problem: Problem, plan: StartPlan, new_sims: int) -> Refined:
    """Stage 4: local least-squares runs in ``plan``'s box; records the fit in ``state.meta``.

    Warm: the previous estimate converges in a few iterations; the exploration starts (best cached
    sample, LHS in the new box) get a fifth of the budget each — one that finds a lower Φ becomes
    the next warm start — and run only when they are likely to matter (:func:`_explore`). Cold:
    every start with the full budget."""
    tracker = Tracker()
    lo, hi, starts = plan.lo, plan.hi, plan.starts
    if plan.warm:
        runs = [local_refine(problem, starts[0], lo, hi, tracker, max_nfev=config.max_nfev)]
        explored, reason = _explore(config, state, runs[0], problem.n_measurements, new_sims)
        if explored:
            explore_nfev = max(10, config.max_nfev // 5)
            runs += [local_refine(problem, s, lo, hi, tracker, max_nfev=explore_nfev) for s in starts[1:]]
    else:
        runs = [local_refine(problem, s, lo, hi, tracker, max_nfev=config.max_nfev) for s in starts]
        explored, reason = True, "cold start: the full multi-start"
    best = min(runs, key=lambda r: r.phi)
    state.meta["last_fit"] = {"objective": float(best.phi), "n_measurements": int(problem.n_measurements)}
    return Refined(runs=runs, best=best, n_eval=int(tracker.n_eval), exploration=ExplorationDecision(explored, reason))


@dataclass(frozen=True, eq=False)
class Summary:
    """Stage 5: what the fit says — parameters, covariance, trajectories with bands, NRMSE."""

    parameters: dict[str, ParameterEstimate]
    covariance_log10: np.ndarray | None
    trajectories: dict[str, Trajectory]
    nrmse: dict[str, dict[str, float]]


def summarise(
    config: StudyConfig,
    compiled: Any,
    problem: Problem,
    fit: Refined,
    box: TightenedBox,
    experiments: Sequence[Experiment],
    measurements: Sequence[Measurement],
) -> Summary:
    """Stage 5: covariance of log10 θ̂ (Fisher information, ``summary.uncertainty``), per-parameter
    estimates with 95 % intervals, bands on every experiment's dense grid and NRMSE (eq 23)."""
    spec = config.model
    x = fit.best.x
    cov, _ = uncertainty(problem, x) if math.isfinite(fit.best.phi) else (None, None)
    trajectories = bands(compiled, x, cov, experiments, spec.constants)
    table = nrmse_table(compiled, x, experiments, measurements, spec.constants)
    params = parameter_estimates(
        spec.parameter_names, x, cov, np.array(spec.lower_bounds), np.array(spec.upper_bounds), box
    )
    return Summary(parameters=params, covariance_log10=cov, trajectories=trajectories, nrmse=table)


def _no_data(
    config: StudyConfig, state: OnlineState, timings: dict[str, float], rebuilt: StateRebuilt | None
) -> Estimate:
    spec = config.model
    return Estimate(
        status=EstimateStatus.INSUFFICIENT_DATA,
        message="no measurements on any fit experiment yet",
        parameters=prior_only_estimates(spec.parameter_names, np.array(spec.lower_bounds), np.array(spec.upper_bounds)),
        objective=None,
        n_measurements=0,
        degrees_of_freedom=None,
        nrmse_total=None,
        nrmse={},
        trajectories={},
        covariance_log10=None,
        m_id=_m_id_block(state, spec),
        n_eval=EvaluationCounts(screening_cached_samples=state.cache.n if state.cache is not None else 0),
        starts=0,
        exploration=None,
        timings=timings,
        seed=config.seed,
        screening_interpolated=None,
        state_rebuilt=rebuilt,
    )


# ----------------------------------------------------------------------------------- the update
class FitFailedError(ArithmeticError):
    """The refinement found no parameter value with a finite objective Φ: the update fails (the
    service stores a ``failed`` estimate, with no objective and no NRMSE)."""


def reidentify(
    config: StudyConfig,
    experiments: Sequence[Experiment],
    measurements: Sequence[Measurement],
    state: OnlineState | None,
    *,
    distributed: Any = None,
) -> tuple[Estimate, OnlineState]:
    """One online update: the estimate and the state to keep (``state`` is updated in place when
    it is usable). ``distributed``: a ``distributed.Client`` to screen on, or ``None``."""
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    spec = config.model
    # initial values of states added by effects; the group indicators of per-group parameters
    experiments = config.assign_groups(extend_experiments(spec, experiments))
    compiled = compile_model(spec)
    compiled.prefetch_sensitivities()
    state, rebuilt = _usable_state(state, compiled.key)
    if state.m_id is None:
        t0 = time.perf_counter()
        state.m_id, state.m_id_assumption = _m_id(config)
        timings["identifiability_s"] = time.perf_counter() - t0
    fit_ids = {e.id for e in experiments if e.role == "fit"}
    fit_meas = [m for m in measurements if m.experiment_id in fit_ids]
    rng = np.random.default_rng([config.seed, state.updates])
    if not fit_meas:
        timings["total_s"] = time.perf_counter() - t_start
        return _no_data(config, state, timings, rebuilt), state
    problem = Problem(spec, [e for e in experiments if e.id in fit_ids], fit_meas, config.noise)

    t0 = time.perf_counter()
    ranking, new_sims = update_screening(state, compiled, problem, experiments, config, distributed=distributed)
    timings["screening_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    box = tighten_box(state, ranking, config, problem.fit_experiments)
    timings["tightening_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    fit = refine(config, state, problem, choose_starts(config, state, box, ranking, rng), new_sims)
    timings["refinement_s"] = time.perf_counter() - t0
    if not math.isfinite(float(fit.best.phi)):  # never an "ok" estimate with objective null, NRMSE 0
        raise FitFailedError("no start reached a finite objective: the model's simulations of the fit "
                             "experiments fail or give non-finite outputs for every parameter value tried")
    t0 = time.perf_counter()
    summary = summarise(config, compiled, problem, fit, box, experiments, measurements)
    timings["uncertainty_s"] = time.perf_counter() - t0

    state.previous_x = np.asarray(fit.best.x)
    state.updates += 1
    timings["total_s"] = time.perf_counter() - t_start
    assert state.cache is not None
    n_data, n_par = len(fit_meas), len(spec.parameter_names)
    estimate = Estimate(
        status=EstimateStatus.OK if n_data >= n_par else EstimateStatus.INSUFFICIENT_DATA,
        parameters=summary.parameters,
        objective=float(fit.best.phi),
        n_measurements=n_data,
        degrees_of_freedom=n_data - n_par,
        nrmse_total=nrmse_sum(summary.nrmse),
        nrmse_mean=nrmse_mean(summary.nrmse),
        nrmse=summary.nrmse,
        trajectories=summary.trajectories,
        covariance_log10=summary.covariance_log10,
        m_id=_m_id_block(state, spec),
        n_eval=EvaluationCounts(
            screening_new_simulations=new_sims,
            screening_cached_samples=int(state.cache.n),
            refinement=fit.n_eval,
            state_simulations=int(problem.counter.state_sims),
            sensitivity_simulations=int(problem.counter.sensitivity_sims),
        ),
        starts=len(fit.runs),
        exploration=fit.exploration,
        timings=timings,
        seed=config.seed,
        screening_interpolated=bool(ranking.interpolated),
        state_rebuilt=rebuilt,
    )
    return estimate, state


# ------------------------------------------------------------------------------------ predict
def _log10_vector(spec: ModelSpec, parameters: Mapping[str, float | None]) -> np.ndarray:
    values = []
    for name in spec.parameter_names:
        v = parameters.get(name)
        if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
            raise PredictionInputError(
                "no usable (finite, positive) value for this parameter", field=f"parameters.{name}"
            )
        values.append(float(v))
    return np.log10(np.array(values, dtype=float))


def predict(
    config: StudyConfig,
    parameters: Mapping[str, float | None],
    covariance_log10: np.ndarray | None,
    experiment: Experiment,
    t_grid: Sequence[float] | None = None,
) -> Trajectory:
    """Predicted outputs with 95 % bands for one (hypothetical) experiment at θ = ``parameters``
    (``{name: value}``, linear units, every model parameter) with the covariance (p, p) of
    log10 θ̂ (``None``: no bands), on ``t_grid`` (default: the experiment's dense grid)."""
    spec = config.model
    compiled = compile_model(spec)
    x = _log10_vector(spec, parameters)
    cov = None if covariance_log10 is None else np.asarray(covariance_log10, dtype=float)
    if cov is not None and cov.shape != (x.size, x.size):
        raise PredictionInputError(f"must be {x.size}×{x.size} (parameters × parameters)", field="covariance_log10")
    experiment = config.assign_groups(extend_experiments(spec, [experiment]))[0]
    if t_grid is None:
        return bands(compiled, x, cov, [experiment], spec.constants)[experiment.id]
    exp = experiment.with_t_out(list(t_grid))
    return bands(compiled, x, cov, [exp], spec.constants, grids=[np.asarray(exp.t_out, dtype=float)])[exp.id]
