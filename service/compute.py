"""The boundary to the numerics: study configs, one typed input per compute job, and the functions
that run them where compute runs (a worker's or the predictor's :class:`~service.executor.ComputeExecutor`),
never in a request thread.

A study's config is stored once, without its model: the model lives in the study's model
versions, and :func:`study_config` joins the stored settings with the model of the version a job
runs on. Job inputs hold core objects (``StudyConfig``, ``Experiment``, ``Measurement``); they
are frozen dataclasses and cross the process boundary pickled. :func:`run` dispatches on the
input's type.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from igbt_core.errors import ConfigError, SpecError
from igbt_core.estimation.config import StudyConfig
from igbt_core.estimation.groups import PerGroup
from igbt_core.estimation.noise import NoiseModel
from igbt_core.identifiability.assumption import IdentifiabilityAssumption
from igbt_core.models import ModelSpec, get_builtin

from .executor import ComputeExecutor

if TYPE_CHECKING:  # the job inputs' types; importing them at run time would load the integrator (numba)
    from igbt_core.estimation.problem import Measurement
    from igbt_core.simulate import Experiment

__all__ = [
    "INITIAL_MODEL_VERSION", "ComputeExecutor", "DesignInput", "DiagnoseInput", "JobInput", "PredictInput",
    "ReidentifyInput",
    "build_config", "default_config", "jsonable", "public_config", "public_error", "run", "run_design", "run_diagnose",
    "run_predict",
    "run_reidentify", "stored_config", "study_config",
]

INITIAL_MODEL_VERSION = 1  # the model a study is created with; a supplied M_id belongs to it


# ------------------------------------------------------------------------------- study configs
def default_config() -> StudyConfig:
    """``StudyConfig.default()`` (built-in fedbatch model, case-study bounds and noise)."""
    return StudyConfig.default()


def build_config(data: Mapping[str, Any], *, max_spec_bytes: int, max_screening_budget: int) -> StudyConfig:
    """A ``StudyConfig`` from the service's study-config format (see ``schemas.StudyConfigIn``).

    Raises ``pydantic.ValidationError`` for a malformed request, and
    :class:`~igbt_core.errors.ConfigError` / ``SpecError`` naming the field (``model.rates.r_X``,
    ``bounds.K_SX``, ``n_sim``, …) for a well-formed but invalid one.
    """
    from .schemas import StudyConfigIn

    req = StudyConfigIn.model_validate(dict(data))
    spec = _config_model(req.model, req.bounds, max_spec_bytes)
    noise = _config_noise(req.noise, spec)
    if req.n_sim > max_screening_budget:
        raise ConfigError(f"screening budget above the limit {max_screening_budget}", field="n_sim")
    if req.n_best > req.n_sim:
        raise ConfigError("must not exceed n_sim", field="n_best")
    per_group = PerGroup.from_json(req.per_group)
    spec = per_group.expand(spec)  # per-group parameters: the expanded model (StudyConfig keeps it)
    if isinstance(req.m_id, list):
        n_out, n_par = len(spec.output_names), len(spec.parameter_names)
        if len(req.m_id) != n_out or any(len(row) != n_par for row in req.m_id):
            raise ConfigError(f"must be a {n_out}×{n_par} matrix (outputs × parameters)", field="m_id")
    extra = {"max_nfev": req.max_nfev} if req.max_nfev is not None else {}
    m_id: str | list[list[int]] = req.m_id if isinstance(req.m_id, str) else [list(r) for r in req.m_id]
    assumption = IdentifiabilityAssumption.from_json(req.identifiability.model_dump() if req.identifiability else None)
    return StudyConfig(model=spec, noise=noise, n_sim=req.n_sim, n_best=req.n_best, n_ref=req.n_ref, m_id=m_id,
                       seed=req.seed, identifiability=assumption, per_group=per_group, **extra)


def _config_model(model: str | dict[str, Any], bounds: Mapping[str, list[float]] | None,
                  max_spec_bytes: int) -> ModelSpec:
    if isinstance(model, str):
        spec = get_builtin(model)
    else:
        if len(json.dumps(model).encode()) > max_spec_bytes:
            raise ConfigError(f"spec larger than {max_spec_bytes} bytes", field="model")
        try:
            spec = ModelSpec.from_json(model)
        except SpecError as exc:
            raise exc.with_field(f"model.{exc.field}") from None
    if bounds:
        for name, (lo, hi) in bounds.items():
            if hi <= lo:
                raise ConfigError("upper must exceed lower", field=f"bounds.{name}")
        spec = spec.with_bounds({k: (v[0], v[1]) for k, v in bounds.items()})
    return spec


def _config_noise(noise: Any, spec: ModelSpec) -> NoiseModel:
    if noise is None:
        default = NoiseModel.case_study()
        missing = [o for o in spec.output_names if o not in default.a]
        if missing:
            raise ConfigError(f"required: no default noise coefficients for output {missing[0]!r}", field="noise")
        outputs = spec.output_names
        return NoiseModel(a={o: default.a[o] for o in outputs}, b={o: default.b[o] for o in outputs})
    try:
        model = NoiseModel(a=dict(noise.a), b=dict(noise.b))
    except ValueError as exc:  # NoiseModel's own checks: a message, no field
        raise ConfigError(str(exc), field="noise") from None
    missing = [o for o in spec.output_names if o not in model.a]
    if missing:
        raise ConfigError("no noise coefficient for this output", field=f"noise.a.{missing[0]}")
    return model


def stored_config(config: StudyConfig) -> dict[str, Any]:
    """What ``studies.config`` holds: the settings without the model (that is model version 1)."""
    return config.to_json(include_model=False)


def study_config(stored: Mapping[str, Any], spec: ModelSpec, *, model_version: int) -> StudyConfig:
    """The config a job on ``model_version`` (whose model is ``spec``) runs with: the stored
    settings and that model. A supplied M_id (``table3``, a matrix) belongs to the model the study
    was created with (:data:`INITIAL_MODEL_VERSION`); any other version computes its own."""
    settings = dict(stored)
    if model_version != INITIAL_MODEL_VERSION:
        settings["m_id"] = "computed"  # as StudyConfig.with_model
    return StudyConfig.from_json(settings, model=spec)  # a stored "model" (before migration 0003) is refused


def public_config(stored: Mapping[str, Any], initial_spec: Mapping[str, Any]) -> dict[str, Any]:
    """The config as ``GET /study`` shows it: the settings and the model the study was created
    with (``StudyConfig.to_json()`` of the creating config)."""
    return {"model": dict(initial_spec), **dict(stored)}


# ---------------------------------------------------------------------------------- JSON safety
def jsonable(obj: Any) -> Any:
    """Plain JSON types; numpy scalars/arrays converted, non-finite floats → ``None``."""
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj


# ------------------------------------------------------------------------------ failures, public
PUBLIC_ERROR_CHARS = 200
# an absolute path (POSIX or Windows), not a ratio of units like g_X/g_S
_PATH = re.compile(r"""(?<![\w.])(?:[A-Za-z]:)?[/\\][^\s'"(),;:]*""")
_CONTROL = re.compile(r"\x1b\[[0-9;]*m|[\x00-\x1f\x7f]")  # colour codes first, then other controls


def public_error(exc: BaseException) -> str:
    """What a client may read of a failed job: the exception's type and the first line of its
    message, without server paths, generated source or tracebacks, at most
    :data:`PUBLIC_ERROR_CHARS` characters (the whole exception goes to the log)."""
    name = type(exc).__name__
    first = next((line.strip() for line in str(exc).splitlines() if line.strip()), "")
    if first.startswith(("File ", "Traceback", "During handling")):
        first = ""
    first = _PATH.sub("<path>", _CONTROL.sub("", first))
    if len(first) > PUBLIC_ERROR_CHARS:
        first = first[: PUBLIC_ERROR_CHARS - 1].rstrip() + "…"
    return f"{name}: {first}" if first else name


# ----------------------------------------------------------------------------------- job inputs
@dataclass(frozen=True)
class ReidentifyInput:
    """A re-identification of a study at one data revision: its config (with the model version's
    model), every experiment, the measurements of that revision, and the kept ``OnlineState`` bytes."""

    config: StudyConfig
    experiments: tuple[Experiment, ...]
    measurements: tuple[Measurement, ...]
    state: bytes | None = None


@dataclass(frozen=True)
class DiagnoseInput:
    """A diagnosis of one estimate: the estimate's parameter values ``{name: value}`` and the seed
    ``(study seed, estimate revision)`` of the effect ranking."""

    config: StudyConfig
    experiments: tuple[Experiment, ...]
    measurements: tuple[Measurement, ...]
    parameters: Mapping[str, float | None]
    seed: tuple[int, ...]


@dataclass(frozen=True)
class PredictInput:
    """A prediction for one (hypothetical) experiment at the latest ok estimate: its parameter
    values ``{name: value}`` and covariance (p, p) of log10 θ̂ (``None``: no bands), on ``t_grid``
    (``None``: the experiment's dense grid)."""

    config: StudyConfig
    parameters: Mapping[str, float | None]
    covariance_log10: np.ndarray | None
    experiment: Experiment
    t_grid: tuple[float, ...] | None = None


@dataclass(frozen=True)
class DesignInput:
    """One experiment design (the ``designs`` row ``design_pk``) at the estimate ``parameters``
    ``{name: value}`` of the study's data: ``objective`` precision|discrimination; ``criterion``
    D|A|E|Ds (``parameters_of_interest`` for Ds); ``robust`` parameter samples (precision);
    ``rivals`` ``(effect, target)`` (``("current", "")`` the model itself) with the diagnosis's
    ``candidates`` ``(effect, target, {name: value}, ΔBIC)``; the decision variables and constraints
    ``space`` (``service.designs.SpaceOptions``); the optimiser ``budget``; the ``seed``."""

    config: StudyConfig
    experiments: tuple[Experiment, ...]
    measurements: tuple[Measurement, ...]
    parameters: Mapping[str, float | None]
    design_pk: int
    objective: str
    criterion: str
    space: Any  # service.designs.SpaceOptions (frozen)
    seed: int
    budget: int = 300
    robust: int = 0
    parameters_of_interest: tuple[str, ...] = ()
    rivals: tuple[tuple[str, str], ...] = ()
    candidates: tuple[tuple[str, str, Mapping[str, float], float], ...] = ()


JobInput = ReidentifyInput | DiagnoseInput | PredictInput | DesignInput


def run(job: JobInput, *, distributed: Any = None) -> Any:
    """Run one compute job, chosen by the input's type. ``distributed``: the ``distributed.Client``
    re-identification screens on (``None``: in this process)."""
    if isinstance(job, ReidentifyInput):
        return run_reidentify(job, distributed=distributed)
    if isinstance(job, DiagnoseInput):
        return run_diagnose(job)
    if isinstance(job, PredictInput):
        return run_predict(job)
    if isinstance(job, DesignInput):
        return run_design(job)
    raise TypeError(f"not a job input: {type(job).__name__}")


# ------------------------------------------------------------------------- the compute functions
def run_reidentify(job: ReidentifyInput, *, distributed: Any = None) -> tuple[dict[str, Any], bytes]:
    """One re-identification: ``reidentify(config, experiments, measurements, state)``.

    Returns the estimate's JSON body (``service.estimates.estimate_body``, stored as it is) and the
    new ``OnlineState`` bytes. A stored state that cannot be read is rebuilt: screening starts
    afresh and the estimate's ``state_rebuilt`` says why.
    """
    from igbt_core.estimation import online  # the integrator and numba: only where a job computes

    from .estimates import estimate_body

    prev = online.OnlineState.load(job.state)
    estimate, new_state = online.reidentify(
        job.config, list(job.experiments), list(job.measurements), prev, distributed=distributed)
    return estimate_body(estimate), new_state.to_bytes()


def run_diagnose(job: DiagnoseInput) -> dict[str, Any]:
    """Diagnose an estimate and rank candidate effects: ``igbt_core.discovery.improve.improvement_report``
    over the study's experiments (fit and validation; states added by effects filled in) at the
    estimate's parameter values ``{name: value}``, seeded with ``seed``. Returns the report's JSON
    (:func:`service.diagnoses.improvement_json`)."""
    from igbt_core.discovery import improvement_report, validation_problem
    from igbt_core.estimation.problem import Problem
    from igbt_core.simulate.initial_states import extend_experiments

    from .diagnoses import improvement_json

    config, parameters, seed = job.config, job.parameters, job.seed
    spec = config.model
    exps = list(config.assign_groups(extend_experiments(spec, list(job.experiments))))  # per-group indicators
    meas = list(job.measurements)
    values = [parameters.get(n) for n in spec.parameter_names]
    missing = [n for n, v in zip(spec.parameter_names, values, strict=True)
               if not isinstance(v, int | float) or not math.isfinite(v) or v <= 0]
    if missing:
        raise ValueError(f"estimate: no usable value for parameter {missing[0]!r}")
    problem = Problem(spec, exps, meas, config.noise)
    x = np.log10(np.array(values, dtype=float))
    report = improvement_report(problem, x, rng=np.random.default_rng(list(seed)),
                                validation_problem=validation_problem(problem))
    return improvement_json(report)


def run_predict(job: PredictInput) -> dict[str, Any]:
    """Predicted trajectories with bands for one (hypothetical) experiment: ``{"t": […], output: […],
    output_lo: […], output_hi: […]}`` (JSON-safe, ``service.estimates.trajectory_json``)."""
    from .estimates import trajectory_json

    t_grid = None if job.t_grid is None else list(job.t_grid)
    from igbt_core.estimation import online

    return trajectory_json(online.predict(job.config, job.parameters, job.covariance_log10, job.experiment, t_grid))


def run_design(job: DesignInput) -> tuple[str, dict[str, Any] | None, dict[str, Any] | None, float]:
    """One design: ``(status done|failed, body, error {field, message}, seconds)``
    (:func:`service.designs.timed`); an impossible request is the ``failed`` status, not an exception."""
    from .designs import timed

    return timed(job)
