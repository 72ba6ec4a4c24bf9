"""Typed responses (pydantic). Every model allows extra fields, so a newer server never breaks an
older client; the fields below are the documented contract (``docs/api.md``)."""

from __future__ import annotations

from datetime import datetime
from typing import TYPE_CHECKING, Any, cast

from pydantic import BaseModel, ConfigDict, Field

from . import _convert

if TYPE_CHECKING:
    import numpy
    import pandas

__all__ = [
    "ApiKey", "CandidateEffect", "Design", "DesignList", "DiagnosisBaseline", "DiagnosisFailure", "DiagnosisTests",
    "Diagnostics",
    "Discrimination", "Estimate", "Experiment", "ExperimentList", "InputHistory", "InputsVersion", "Job",
    "MaxDifference", "Measurement", "MeasurementAck", "MeasurementChange", "MeasurementList", "MeasurementRecord",
    "Model", "ModelChange",
    "ModelVersion", "ModelVersionList", "NewParameter", "ParameterEstimate", "Prediction", "RankingSettings",
    "RunnerUp", "RunnerUpDesign", "SeriesTest", "SkippedCandidate", "Study", "ValidationDiagnosis",
    "ValidationUncertainty", "VersionError", "VersionParameter",
]

Inputs = dict[str, list[list[float]]]
Trajectories = dict[str, dict[str, list[float | None]]]


class BaseResponse(BaseModel):
    model_config = ConfigDict(extra="allow", populate_by_name=True)


# ----------------------------------------------------------------------------------- experiments
class Experiment(BaseResponse):
    """A cultivation as stored: the body it was created with plus bookkeeping."""

    id: str
    role: str = "fit"
    group: str | None = None  # the experiment's group for the study's per-group parameters
    initial_state: dict[str, float] = Field(default_factory=dict)
    inputs: Inputs = Field(default_factory=dict)
    constants: dict[str, float] = Field(default_factory=dict)
    t0: float = 0.0
    t_end: float
    t_out: list[float] = Field(default_factory=list)
    withdrawals: list[list[float]] = Field(default_factory=list)  # sample withdrawals [[t, volume], …]
    description: str = ""
    n_measurements: int = 0
    t_latest: float | None = None
    inputs_version: int = 1
    created_at: datetime | None = None
    updated_at: datetime | None = None


class ExperimentList(BaseResponse):
    data: list[Experiment]
    count: int


class InputsVersion(BaseResponse):
    """One version of an experiment's inputs; ``t_locked``: the latest measurement time then."""

    seq: int
    inputs: Inputs
    t_locked: float | None = None
    revision: int
    created_at: datetime | None = None


class InputHistory(BaseResponse):
    experiment_id: str
    current: Inputs
    history: list[InputsVersion]


# ---------------------------------------------------------------------------------- measurements
class Measurement(BaseModel):
    """One measured output at time ``t`` (h); ``sigma`` (> 0) overrides the noise model."""

    model_config = ConfigDict(extra="forbid")

    t: float
    output: str
    value: float
    sigma: float | None = None


class MeasurementRecord(BaseResponse):
    """A stored measurement and the data revision that added it. An excluded one (``excluded``)
    stays listed with who excluded it (key id and label), when, why and the revision that made;
    a correction ``supersedes`` the measurement it replaces (that one's ``superseded_by``)."""

    id: int | None = None
    t: float
    output: str
    value: float
    sigma: float | None = None
    revision: int
    excluded: bool = False
    excluded_at: datetime | None = None
    excluded_by: str | None = None
    excluded_by_label: str | None = None
    exclusion_reason: str | None = None
    excluded_revision: int | None = None
    superseded_by: int | None = None
    supersedes: int | None = None


class MeasurementChange(BaseResponse):
    """An exclusion or a correction: the study's new data ``revision``, the ``excluded`` row and,
    for a correction, the new measurement (``correction``)."""

    revision: int
    excluded: MeasurementRecord
    correction: MeasurementRecord | None = None


class MeasurementList(BaseResponse):
    experiment_id: str
    data: list[MeasurementRecord]
    count: int


class MeasurementAck(BaseResponse):
    """The 202 answer: the study's data ``revision`` after the post, new and duplicate counts.
    ``replayed``: the server answered from its idempotency record (an earlier attempt was stored)."""

    revision: int
    accepted: int
    duplicates: int
    replayed: bool = False


# -------------------------------------------------------------------------------------- estimate
class ParameterEstimate(BaseResponse):
    """One parameter: value, 95 % CI (``ci95_clipped_to_prior``: cut at the prior box), whether it is
    practically identifiable (relative standard error ln(10)·``log10_sd`` below 50 %), prior and
    tightened bounds, the outputs it is identifiable from."""

    value: float | None = None
    ci95: list[float | None] | None = None
    ci95_clipped_to_prior: bool | None = None
    practically_identifiable: bool | None = None
    log10_sd: float | None = None
    prior_bounds: list[float | None] | None = None
    tightened_bounds: list[float | None] | None = None
    identifiable_from: list[str] | None = None


class Job(BaseResponse):
    id: int
    status: str
    requested_revision: int
    started_revision: int | None = None
    attempts: int = 0
    error: str | None = None


class Estimate(BaseResponse):
    """The current estimate. ``status``: ``pending`` (none yet), ``ok``, ``insufficient_data`` or
    ``failed`` (``error`` says why); ``revision``: the data revision it reflects. ``nrmse_total``:
    Σ NRMSE over experiments × outputs (eq 24); ``nrmse_mean``: its mean per experiment × output.

    ``covariance_log10``: of log10 θ̂ (parameters × parameters, in the model's order); ``m_id``:
    ``{"matrix", "outputs", "parameters", "assumption"}``; ``exploration``: ``{"ran", "reason"}``;
    ``state_rebuilt``: ``{"reason"}`` when the kept screening state could not be used."""

    revision: int | None = None
    data_revision: int = 0
    status: str
    model_version: int
    stale: bool = False
    message: str | None = None
    parameters: dict[str, ParameterEstimate] = Field(default_factory=dict)
    objective: float | None = None
    n_measurements: int | None = None
    degrees_of_freedom: int | None = None
    nrmse_total: float | None = None
    nrmse_mean: float | None = None
    nrmse: dict[str, dict[str, float | None]] = Field(default_factory=dict)
    trajectories: Trajectories = Field(default_factory=dict)
    covariance_log10: list[list[float | None]] | None = None
    m_id: dict[str, Any] | None = None
    n_eval: dict[str, Any] = Field(default_factory=dict)
    starts: int | None = None
    exploration: dict[str, Any] | None = None
    timings: dict[str, Any] = Field(default_factory=dict)
    seed: int | None = None
    screening_interpolated: bool | None = None
    state_rebuilt: dict[str, Any] | None = None
    error: str | None = None
    job: Job | None = None
    created_at: datetime | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def parameter_values(self) -> dict[str, float | None]:
        """``{parameter: value}``."""
        return {name: p.value for name, p in self.parameters.items()}

    def trajectory_arrays(self, experiment: str) -> dict[str, numpy.ndarray]:
        """``{"t": (n,), "c_X": (n,), "c_X_lo": (n,), …}`` as float arrays (``null`` → NaN); needs numpy."""
        return _convert.trajectory_arrays(self.trajectories, experiment)

    def to_dataframe(self, experiment: str) -> pandas.DataFrame:
        """The experiment's trajectories as a DataFrame indexed by ``t`` (h); needs pandas."""
        return _convert.trajectory_dataframe(self.trajectories, experiment)


class Prediction(BaseResponse):
    """Trajectories with bands for hypothetical inputs, from estimate ``estimate_revision``."""

    experiment_id: str
    estimate_revision: int
    model_version: int
    t_end: float
    trajectories: Trajectories

    def trajectory_arrays(self, experiment: str | None = None) -> dict[str, numpy.ndarray]:
        """As :meth:`Estimate.trajectory_arrays` (default: the predicted experiment)."""
        return _convert.trajectory_arrays(self.trajectories, experiment or self.experiment_id)

    def to_dataframe(self, experiment: str | None = None) -> pandas.DataFrame:
        return _convert.trajectory_dataframe(self.trajectories, experiment or self.experiment_id)


# ----------------------------------------------------------------------------------------- model
class Model(BaseResponse):
    """A model version: its ModelSpec JSON (``spec``) and provenance."""

    version: int
    content_hash: str = ""
    parent_version: int | None = None
    note: str = ""
    created_at: datetime | None = None
    spec: dict[str, Any] = Field(default_factory=dict)


class ModelChange(Model):
    """A model version just added or made current, with the data revision the change created
    (wait for the estimate of ``data_revision``)."""

    data_revision: int


class VersionError(BaseResponse):
    """One estimate of a model version: Φ, AIC = Φ + 2p, BIC = Φ + p ln m (m fit measurements), NRMSE
    (``nrmse_total`` the paper's sum over experiments × outputs, ``nrmse_mean`` its mean per
    experiment × output: comparable across data revisions)."""

    revision: int
    status: str
    objective: float | None = None
    nrmse_total: float | None = None
    nrmse_mean: float | None = None
    nrmse: dict[str, dict[str, float | None]] = Field(default_factory=dict)
    aic: float | None = None
    bic: float | None = None
    n_parameters: int | None = None
    n_measurements: int | None = None


class VersionParameter(BaseResponse):
    """A parameter of a version's latest ``ok`` estimate: value and 95 % CI."""

    value: float | None = None
    ci95: list[float | None] | None = None


class ModelVersion(BaseResponse):
    """A model version with its error history (one entry per estimated data revision)."""

    version: int
    content_hash: str = ""
    parent_version: int | None = None
    note: str = ""
    created_at: datetime | None = None
    current: bool = False
    effects: list[str] = Field(default_factory=list)
    n_parameters: int | None = None
    errors: list[VersionError] = Field(default_factory=list)
    estimate_revision: int | None = None
    parameters: dict[str, VersionParameter] = Field(default_factory=dict)


class ModelVersionList(BaseResponse):
    data: list[ModelVersion]
    count: int


class _ItemAccess:
    """``part["name"]`` reads a field of a diagnosis part too, as when the parts were plain dicts.
    Every field of a part is optional: a diagnosis stored by an older server may lack some."""

    def __getitem__(self, key: str) -> Any:
        model = cast(BaseModel, self)
        if key in type(model).model_fields:
            return getattr(model, key)
        extra = model.model_extra or {}
        if key in extra:
            return extra[key]
        raise KeyError(key)


class DiagnosisFailure(_ItemAccess, BaseResponse):
    """A located systematic misfit: a time window of one experiment (``kind`` ``time_window``) or a
    region of predicted outputs (``region``), on ``data`` ``fit`` or ``validation``."""

    id: str | None = None
    kind: str | None = None
    data: str | None = None
    output: str | None = None
    experiments: list[str] | None = None
    direction: str | None = None
    mean_residual: float | None = None
    scan_statistic: float | None = None
    threshold: float | None = None
    n: int | None = None
    t_start: float | None = None
    t_end: float | None = None
    region: dict[str, list[float | None]] | None = None
    condition: str | None = None
    text: str | None = None


class SeriesTest(_ItemAccess, BaseResponse):
    """χ², runs test, lag-1 autocorrelation and Durbin–Watson of one residual series."""

    experiment: str | None = None
    output: str | None = None
    n: int | None = None
    mean: float | None = None
    rms: float | None = None
    chi2: float | None = None
    runs: int | None = None
    runs_expected: float | None = None
    runs_z: float | None = None
    runs_p: float | None = None
    lag1: float | None = None
    durbin_watson: float | None = None


class DiagnosisTests(_ItemAccess, BaseResponse):
    by_output: dict[str, SeriesTest] | None = None
    by_series: list[SeriesTest] | None = None


class ValidationUncertainty(_ItemAccess, BaseResponse):
    """How the parameter uncertainty entered the validation test: ``method`` linear | ensemble |
    profile | none, ``reason``, the linear test beside it, the ensemble's or joint refit's record."""

    method: str | None = None
    reason: str | None = None
    max_rse: float | None = None
    linear_objective_adjusted: float | None = None
    linear_chi2_p_value: float | None = None
    linear_failures: int | None = None
    ensemble: dict[str, float | None] | None = None
    profile: dict[str, Any] | None = None
    seed: int | None = None


class ValidationDiagnosis(_ItemAccess, BaseResponse):
    """The validation experiments at the estimate (``objective_adjusted``: parameter uncertainty included)."""

    objective: float | None = None
    objective_adjusted: float | None = None
    n_measurements: int | None = None
    chi2_p_value: float | None = None
    nrmse: dict[str, dict[str, float | None]] | None = None
    residuals: dict[str, dict[str, list[float | None]]] | None = None
    uncertainty: ValidationUncertainty | None = None


class DiagnosisBaseline(_ItemAccess, BaseResponse):
    objective: float | None = None
    parameters: dict[str, float | None] | None = None
    nrmse_total: float | None = None
    n_eval: int | None = None


class NewParameter(_ItemAccess, BaseResponse):
    """A parameter a candidate effect adds: its fitted value, 95 % CI, prior, neutral value."""

    value: float | None = None
    ci95: list[float | None] | None = None
    unit: str | None = None
    prior_bounds: list[float | None] | None = None
    neutral: float | None = None
    at_bound: bool | None = None
    identifiable_from: list[str] | None = None
    description: str | None = None


class CandidateEffect(_ItemAccess, BaseResponse):
    """One candidate effect on one target with its evidence against the baseline (negative is better)."""

    effect: str | None = None
    target: str | None = None
    title: str | None = None
    rank: int | None = None
    significant: bool | None = None
    nested: bool | None = None
    delta_parameters: int | None = None
    objective: float | None = None
    delta_objective: float | None = None
    lr_statistic: float | None = None
    lr_p_value: float | None = None
    delta_aic: float | None = None
    delta_bic: float | None = None
    validation: str | None = None
    validation_delta_objective: float | None = None
    validation_nrmse_change: float | None = None
    nrmse_total: float | None = None
    nrmse_total_change: float | None = None
    new_parameters: dict[str, NewParameter] | None = None
    parameters: dict[str, float | None] | None = None
    removes: list[str] | None = None
    remaining: list[str] | None = None
    introduces: list[str] | None = None
    adequate_after: bool | None = None
    n_eval: int | None = None
    seconds: float | None = None
    effects: list[str] | None = None
    notes: list[str] | None = None


class MaxDifference(_ItemAccess, BaseResponse):
    experiment: str | None = None
    output: str | None = None
    t: float | None = None
    max_difference_sigma: float | None = None


class Discrimination(_ItemAccess, BaseResponse):
    """Two near-equivalent candidates: how far apart they are now, and what separates such a pair."""

    current: MaxDifference | None = None
    hint: str | None = None
    text: str | None = None


class RunnerUpDesign(_ItemAccess, BaseResponse):
    """The discrimination design the service queued with the diagnosis (``client.design.get(id)``)."""

    id: int | None = None
    status: str | None = None
    href: str | None = None
    rivals: list[str] | None = None
    command: str | None = None


class RunnerUp(_ItemAccess, BaseResponse):
    effect: str | None = None
    target: str | None = None
    delta_bic: float | None = None
    margin_bic: float | None = None
    near_equivalent: bool | None = None
    discrimination: Discrimination | None = None
    design: RunnerUpDesign | None = None


class SkippedCandidate(_ItemAccess, BaseResponse):
    effect: str | None = None
    target: str | None = None
    reason: str | None = None


class RankingSettings(_ItemAccess, BaseResponse):
    n_starts: int | None = None
    max_nfev: int | None = None
    box_log10: float | None = None


class Diagnostics(BaseResponse):
    """Is the model adequate? Where it fails, and the ranked candidate effects with evidence.

    ``status``: ``pending`` (being computed: :meth:`DiagnosticsResource.wait`; ``message`` says what
    it waits for), ``ok`` or ``failed`` (``error`` says why). ``revision``: the data revision of the
    diagnosed estimate; ``stale``: newer data exist. The residual diagnostics (``objective``,
    ``dof``, ``chi2_p_value``, ``failures``, ``tests``, ``residuals``, ``nrmse``, ``validation``) and
    the ranking (``verdict``, ``recommendation``, ``baseline``, ``candidates`` best first,
    ``runner_up``, ``skipped``, ``settings``) are typed; a field the answer lacks is ``None``."""

    status: str = "ok"
    revision: int | None = None
    model_version: int | None = None
    data_revision: int | None = None
    stale: bool = False
    message: str | None = None
    job: Job | None = None
    error: str | None = None
    created_at: datetime | None = None
    adequate: bool | None = None
    summary: str = ""
    objective: float | None = None
    n_measurements: int | None = None
    n_parameters: int | None = None
    dof: int | None = None
    reduced_chi2: float | None = None
    chi2_p_value: float | None = None
    alpha: float | None = None
    failures: list[DiagnosisFailure] = Field(default_factory=list)
    tests: DiagnosisTests | None = None
    residuals: dict[str, dict[str, list[float | None]]] | None = None
    nrmse: dict[str, dict[str, float | None]] | None = None
    nrmse_total: float | None = None
    parameters: dict[str, float | None] | None = None
    validation: ValidationDiagnosis | None = None
    verdict: str | None = None
    recommendation: str | None = None
    baseline: DiagnosisBaseline | None = None
    candidates: list[CandidateEffect] = Field(default_factory=list)
    runner_up: RunnerUp | None = None
    skipped: list[SkippedCandidate] | None = None
    seconds: float | None = None
    settings: RankingSettings | None = None


# ----------------------------------------------------------------------------------- study, keys
class Study(BaseResponse):
    """The caller's study; ``role``: the role of the key making the request."""

    id: str
    name: str
    revision: int
    model_version: int
    created_at: datetime | None = None
    role: str
    config: dict[str, Any] = Field(default_factory=dict)


class ApiKey(BaseResponse):
    """A new key; ``secret`` is shown only in this answer."""

    id: str
    study_id: str
    role: str
    label: str = ""
    secret: str


class RevokedKey(BaseResponse):
    """A revoked key (``DELETE /keys/{id}``): it stays in the key table with when and by which key
    (``"cli"``: ``igbt admin revoke-key``) it was revoked."""

    id: str
    study_id: str
    role: str
    label: str = ""
    created_at: datetime | None = None
    revoked_at: datetime
    revoked_by: str | None = None


# ------------------------------------------------------------------------------------------ design
class Design(BaseResponse):
    """A proposed experiment (``POST /design``). ``status``: ``queued``, ``running``, ``done`` or
    ``failed`` (``error`` ``{field, message}`` says why). When done, ``result`` holds the answer:
    ``design`` (a ``POST /experiments`` body plus ``t_samples``), ``criterion``, ``criterion_value``,
    ``baseline_value``, ``gain``, ``ci_before``/``ci_after`` (precision) or ``separation_sigma``,
    ``predictions`` and ``part_most`` (discrimination), ``text``, ``seed``, ``seconds``.
    ``applied_to``: the experiment it was applied to (``None``: not yet)."""

    id: int
    status: str
    objective: str = "precision"
    model_version: int | None = None
    revision: int | None = None
    request: dict[str, Any] = Field(default_factory=dict)
    result: dict[str, Any] | None = None
    error: dict[str, Any] | None = None
    seed: int | None = None
    seconds: float | None = None
    applied_to: str | None = None
    created_at: datetime | None = None
    finished_at: datetime | None = None

    @property
    def done(self) -> bool:
        return self.status in ("done", "failed")


class DesignList(BaseResponse):
    data: list[Design] = Field(default_factory=list)
    count: int = 0
