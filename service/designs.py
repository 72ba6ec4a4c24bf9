"""Experiment design in the service and the offline CLI: the design space from a study's (or a
dataset's) experiments, the rivals from a diagnosis, the compute of a ``design`` job, its JSON,
and the ``designs`` rows.

:func:`design_space` is shared by ``igbt design`` (:mod:`service.design_cli`) and the ``design``
job (:func:`compute_design`, run in the worker's compute process from a
:class:`service.compute.DesignInput`), so both set a design up the same way: the reference
experiment's length, sample count, constants and initial state; concentrations of its initial
state within ¼…4×; every input the data use within ``[0, 3 × its largest level]``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from igbt_core.design import (
    Baseline,
    Constraints,
    DesignError,
    DesignPoint,
    DesignResult,
    DesignSpace,
    InputRange,
    SamplingPlan,
    uniform_times,
)
from igbt_core.estimation.problem import Measurement
from igbt_core.models import ModelSpec
from igbt_core.simulate import Experiment

from .models import DesignRow, utcnow

if TYPE_CHECKING:
    from .compute import DesignInput

__all__ = [
    "SpaceOptions", "add_design", "compute_design", "default_rivals", "design_space", "get_design",
    "list_designs", "next_queued", "ranked_candidates", "result_json", "store_result",
]

Range = tuple[str, float, float]


@dataclass(frozen=True)
class SpaceOptions:
    """What a design request says about the decision variables and constraints (``None``: the
    default from the reference experiment). ``reference``: the experiment id to start from and
    compare with (default: the last fit one); ``redesign``: redesign that experiment itself (its id,
    initial state fixed) instead of a new one called ``new_id``."""

    t_end: float | None = None
    samples: int | None = None
    pieces: int | None = None
    initial: tuple[Range, ...] = ()
    inputs: tuple[Range, ...] = ()
    min_spacing: float = 0.0
    window: tuple[float, float] | None = None
    shared_sampling: bool = True
    max_volume: float | None = None
    volume: str = "V"
    bounds: tuple[Range, ...] = ()
    total_input: tuple[tuple[str, float], ...] = field(default_factory=tuple)
    reference: str | None = None
    redesign: bool = False
    new_id: str | None = None


def design_space(spec: ModelSpec, experiments: Sequence[Experiment], measurements: Sequence[Measurement],
                 opts: SpaceOptions) -> tuple[DesignSpace, Constraints, Baseline]:
    """The design space, constraints and baseline (repeating the reference, evenly sampled)."""
    fit = [e for e in experiments if e.role == "fit"] or list(experiments)
    if not fit:
        raise DesignError("the study has no experiment to start a design from", field="experiment_id")
    if opts.reference is not None:
        ref = next((e for e in experiments if e.id == opts.reference), None)
        if ref is None:
            raise DesignError(f"no experiment {opts.reference!r}", field="experiment_id")
    else:
        ref = fit[-1]
    measured = {m.output for m in measurements if m.experiment_id == ref.id} or set(spec.outputs)
    outputs = tuple(o for o in spec.outputs if o in measured)
    n_times = len({m.t for m in measurements if m.experiment_id == ref.id}) or 12
    samples = opts.samples if opts.samples is not None else max(1, min(n_times, 200))
    t_end = opts.t_end if opts.t_end is not None else ref.t_end
    inputs = _input_ranges(spec, experiments, opts.inputs)
    pieces = opts.pieces if opts.pieces is not None else (10 if inputs else 0)
    constraints = Constraints(
        max_volume=opts.max_volume, volume=opts.volume, bounds={n: (lo, hi) for n, lo, hi in opts.bounds},
        total_input=dict(opts.total_input),
    )
    plan = SamplingPlan(outputs, samples, opts.min_spacing, opts.window, opts.shared_sampling)
    if opts.redesign:
        space, baseline = _redesign_space(ref, measurements, plan, t_end, pieces, inputs)
        return space, constraints, baseline
    ids = {e.id for e in experiments}
    new_id = opts.new_id or next(f"design_{k}" for k in range(1, len(ids) + 2) if f"design_{k}" not in ids)
    template = replace(ref, id=new_id, role="fit", inputs={} if pieces else dict(ref.inputs), t_out=(), t0=0.0)
    initial = _initial_ranges(spec, ref, opts.initial)
    space = DesignSpace(template, t_end, plan, pieces, inputs if pieces else (), initial)
    times = uniform_times(ref.t0, ref.t_end, samples)
    baseline = Baseline(f"repeating {ref.id} ({samples} even samples)",
                        DesignPoint(ref.with_t_out(()), {o: times for o in outputs}))
    return space, constraints, baseline


def _redesign_space(ref: Experiment, measurements: Sequence[Measurement], plan: SamplingPlan, t_end: float,
                    pieces: int, inputs: tuple[InputRange, ...]) -> tuple[DesignSpace, Baseline]:
    """A running experiment's future: its inputs as run up to the latest measurement, the pieces and
    the samples after it (initial state fixed). The baseline continues it as planned, with the same
    number of even samples after the latest measurement."""
    t_lock = max((m.t for m in measurements if m.experiment_id == ref.id), default=ref.t0)
    template = replace(ref, role="fit", inputs=dict(ref.inputs), t_out=())
    initial = {k: (float(v), float(v)) for k, v in ref.initial_state.items()}
    space = DesignSpace(template, t_end, plan, pieces, inputs if pieces else (), initial, t_free=float(t_lock))
    t_plan = ref.t_end if ref.t_end > t_lock else t_end
    times = uniform_times(float(t_lock), t_plan, plan.count)
    baseline = Baseline(f"continuing {ref.id} as planned ({plan.count} even samples after t={t_lock:g})",
                        DesignPoint(replace(ref, t_end=t_plan, t_out=()), {o: times for o in plan.outputs}))
    return space, baseline


def _input_ranges(spec: ModelSpec, experiments: Sequence[Experiment], given: Sequence[Range]) -> tuple[InputRange, ...]:
    named = {n: (lo, hi) for n, lo, hi in given}
    out = [InputRange(n, lo, hi) for n, (lo, hi) in named.items()]
    for name in spec.inputs:
        if name in named:
            continue
        levels = [float(v) for e in experiments for _, _, v in e.inputs.get(name, [])]
        if levels and max(levels) > 0:
            out.append(InputRange(name, 0.0, 3.0 * max(levels)))
    return tuple(out)


def _initial_ranges(spec: ModelSpec, ref: Experiment, given: Sequence[Range]) -> dict[str, tuple[float, float]]:
    named = {n: (lo, hi) for n, lo, hi in given}
    out: dict[str, tuple[float, float]] = {}
    for key, v in ref.initial_state.items():
        if key not in named and key in spec.outputs and key not in spec.state_names and float(v) > 0:
            out[key] = (float(v) / 4.0, 4.0 * float(v))
    out.update(named)
    return out


# ------------------------------------------------------------------------------ the rivals
def default_rivals(ranked: Sequence[tuple[str, str, float]]) -> tuple[tuple[str, str], ...]:
    """The rivals of a discrimination design nobody named, the same in the service and in
    ``igbt design``: the two best by BIC among the current model (ΔBIC 0, ``("current", "")``) and
    the diagnosis's fitted candidates ``(effect, target, ΔBIC against the current model)``. With a
    missing effect that is the two best candidates; with an adequate model, the model and its
    strongest challenger. Fewer than two: no candidate was fitted."""
    pool = [("current", "", 0.0), *((e, t, float(d)) for e, t, d in ranked if math.isfinite(float(d)))]
    pool.sort(key=lambda r: r[2])  # stable: the current model wins a tie
    return tuple((e, t) for e, t, _ in pool[:2])


def ranked_candidates(body: Mapping[str, Any] | None) -> tuple[tuple[str, str, float], ...]:
    """``(effect, target, ΔBIC)`` of a stored diagnosis body's candidates (ΔBIC NaN when missing)."""
    cands = body.get("candidates", []) if isinstance(body, Mapping) else []
    out = []
    for c in cands:
        d = c.get("delta_bic")
        out.append((str(c["effect"]), str(c["target"]), float(d) if isinstance(d, int | float) else math.nan))
    return tuple(out)


# ------------------------------------------------------------------------------ the design job
def compute_design(job: DesignInput) -> dict[str, Any]:
    """Run one design (in the compute process): the JSON of its :class:`DesignResult`. A
    ``DesignError`` (impossible request, no feasible design) propagates with its field."""
    from igbt_core.design import OptimiserSettings, design_experiment, precision_objective
    from igbt_core.estimation.problem import Problem
    from igbt_core.simulate.initial_states import extend_experiments

    spec = job.config.model
    if job.config.per_group:  # a designed experiment would need a group: its indicators would all be 0
        raise DesignError("experiment design does not support studies with per-group parameters yet",
                          field="per_group")
    space, constraints, baseline = design_space(spec, job.experiments, job.measurements, job.space)
    space.check(spec)
    constraints.check(spec, space)
    problem = Problem(spec, extend_experiments(spec, list(job.experiments)), list(job.measurements),
                      job.config.noise)
    x = _log10_values(spec, job.parameters)
    if job.objective == "precision":
        objective: Any = precision_objective(problem, x, criterion=job.criterion, parameters=job.parameters_of_interest,
                                             robust=job.robust, rng=np.random.default_rng(job.seed + 1))
    else:
        objective = _discrimination(problem, x, job)
    result = design_experiment(objective, space, constraints, rng=np.random.default_rng(job.seed), baseline=baseline,
                               settings=OptimiserSettings(budget=job.budget), seed=job.seed)
    return result_json(result)


def _log10_values(spec: ModelSpec, values: Mapping[str, float | None]) -> np.ndarray:
    out = []
    for name in spec.parameter_names:
        v = values.get(name)
        if not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
            raise DesignError(f"the estimate has no usable value for {name!r}", field="estimate")
        out.append(math.log10(float(v)))
    return np.array(out)


def _discrimination(problem: Any, x: np.ndarray, job: DesignInput) -> Any:
    """Rivals: ``current`` (the estimate) and the diagnosis's candidates at their fitted values."""
    from igbt_core.design import discrimination_objective, rival
    from igbt_core.discovery import apply_effect, problem_for

    rivals = []
    fitted = {(e, t): p for e, t, p, _ in job.candidates}
    for effect, target in job.rivals:
        if effect == "current":
            rivals.append(rival(f"current ({problem.model.name})", problem, x))
            continue
        spec_r = apply_effect(problem.model, effect, target)
        values = fitted.get((effect, target))
        if values is None:
            raise DesignError(f"{effect}:{target} is not a fitted candidate of the diagnosis", field="rivals")
        rivals.append(rival(f"{effect}({target})", problem_for(spec_r, problem), _log10_values(spec_r, values)))
    return discrimination_objective(rivals, job.config.noise, np.random.default_rng(job.seed + 2))


def result_json(result: DesignResult) -> dict[str, Any]:
    """The answer body: :meth:`DesignResult.to_json` (the design in the ``POST /experiments`` body
    shape plus ``t_samples``, criterion values, gain, CIs or rivals' predictions, text, seed, seconds)."""
    return result.to_json()


# ------------------------------------------------------------------------------ the designs rows
def add_design(session: Session, study_id: str, model_version: int, revision: int, request: dict[str, Any],
               seed: int) -> DesignRow:
    row = DesignRow(study_id=study_id, model_version=model_version, revision=revision, status="queued",
                    request=request, seed=seed)
    session.add(row)
    session.flush()
    return row


def get_design(session: Session, study_id: str, pk: int) -> DesignRow | None:
    return session.scalars(select(DesignRow).where(DesignRow.study_id == study_id, DesignRow.pk == pk)).first()


def list_designs(session: Session, study_id: str) -> list[DesignRow]:
    return list(session.scalars(select(DesignRow).where(DesignRow.study_id == study_id).order_by(DesignRow.pk)))


def next_queued(session: Session, study_id: str) -> DesignRow | None:
    """The oldest design of the study still waiting."""
    return session.scalars(select(DesignRow).where(DesignRow.study_id == study_id, DesignRow.status == "queued")
                           .order_by(DesignRow.pk).limit(1)).first()


def store_result(session: Session, pk: int, status: str, body: dict[str, Any] | None,
                 error: dict[str, Any] | None, seconds: float | None, job_pk: int | None) -> None:
    session.execute(update(DesignRow).where(DesignRow.pk == pk).values(
        status=status, body=body, error=error, seconds=seconds, job_pk=job_pk, finished_at=utcnow()))


def timed(job: DesignInput) -> tuple[str, dict[str, Any] | None, dict[str, Any] | None, float]:
    """``compute_design`` as data: (status, body, error {field, message}, seconds); a
    ``DesignError`` (or another core error naming a field) is the design's ``failed`` status."""
    from igbt_core.errors import IgbtError

    t = time.perf_counter()
    try:
        body = compute_design(job)
    except IgbtError as exc:
        return "failed", None, {"field": exc.field, "message": exc.message}, time.perf_counter() - t
    return "done", body, None, time.perf_counter() - t
