"""Request and response bodies (pydantic), one family per resource (diagnostics:
``service.diagnosis_schemas``; design: ``service.design_schemas``).

Inputs forbid unknown fields and non-finite numbers (``NaN``/``Infinity`` literals, overflowing
``1e999``) and are strict: a number sent as a string (``"5"``) or a boolean (``true``) is refused,
an integer is accepted where a float is expected; errors then name the field, e.g.
``measurements[3].sigma``.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, AliasChoices, BaseModel, ConfigDict, Discriminator, Field, StringConstraints, Tag

from igbt_core.simulate.experiment import MAX_WITHDRAWALS
from igbt_core.simulate.feeds import MAX_FEED_POINTS, MAX_PIECES

__all__ = [
    "ApiKeyCreate", "ApiKeyPublic", "CustomParameterIn", "CustomTermIn",
    "EffectRequest", "ErrorDetail",
    "ErrorResponse", "EstimatePublic", "ExperimentCreate", "ExperimentPublic", "ExperimentUpdate", "ExperimentsPublic",
    "AccumulatedFeed", "ExponentialFeed", "ExponentialFeedIn",
    "ExplorationPublic", "HealthPublic", "InputsHistoryPublic", "InputsUpdate", "InputsVersionPublic",
    "JobPublic", "MIdPublic", "MeasurementChangePublic", "MeasurementCorrect", "MeasurementExclude",
    "MeasurementIn", "MeasurementPublic", "MeasurementsAccepted",
    "MeasurementsCreate", "MeasurementsPublic", "ModelChangePublic", "ModelPublic", "ModelVersionPublic",
    "ModelVersionsPublic", "NoiseIn", "ParameterEstimate", "PredictPublic", "PredictRequest",
    "ReadyPublic",
    "StateRebuiltPublic", "StudyConfigIn", "StudyPublic", "VersionError",
    "VersionParameter",
]

def _utc(dt: datetime) -> datetime:
    return dt if dt.tzinfo else dt.replace(tzinfo=UTC)  # SQLite returns naive UTC timestamps


UtcDatetime = Annotated[datetime, AfterValidator(_utc)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Name = Annotated[str, StringConstraints(pattern=r"^[A-Za-z][A-Za-z0-9_]{0,63}$")]
ExperimentId = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")]
Piece = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3, description="[t_start, t_end, value]")]
Inputs = Annotated[dict[Name, Annotated[list[Piece], Field(max_length=MAX_PIECES)]], Field(max_length=10)]
Role = Literal["fit", "validate"]
#: an experiment's group (a strain, a replicate series) for per-group parameters (``per_group``)
GroupLabel = Annotated[str, StringConstraints(pattern=r"^[A-Za-z][A-Za-z0-9_]{0,19}$")]


class _In(BaseModel):
    """A request body: unknown fields, non-finite numbers and coercion are refused (strict: a
    number must be a JSON number — ``"5"`` and ``true`` are not; an integer is a valid float)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


# ---------------------------------------------------------------------------------------- errors
class ErrorDetail(BaseModel):
    type: str
    message: str
    field: str | None = None
    details: list[dict[str, Any]] | None = None


class ErrorResponse(BaseModel):
    error: ErrorDetail


# ----------------------------------------------------------------------------------- experiments
_EXP_EXAMPLE: Any = {
    "id": "AV2",
    "role": "fit",
    "initial_state": {"c_S": 20.0, "c_X": 2.0, "c_P": 0.0, "V": 1.0},
    "inputs": {"u_S": [[18.0, 96.0, 0.001]]},
    "constants": {"c_S_in": 200.0},
    "t_end": 96.0,
}


# ---------------------------------------------------------------------------------- feed profiles
class ExponentialFeedIn(_In):
    """``F = rate·exp(mu·(t − t_start))`` on ``[t_start, t_end]`` (docs/models.md)."""

    t_start: FiniteFloat
    t_end: FiniteFloat
    rate: FiniteFloat
    mu: FiniteFloat
    pieces: Annotated[int, Field(ge=1, le=MAX_PIECES)] | None = Field(
        None, description="equal pieces, each with its interval's mean rate (default: the fewest for which the "
                          "rate changes < 1 % per piece)")


class AccumulatedFeed(_In):
    """A cumulative-feed series; stored as the pieces ``[t_i, t_i+1, ΔA/Δt]``."""

    accumulated: Annotated[list[Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)]],
                           Field(min_length=2, max_length=MAX_FEED_POINTS,
                                 description="[[t, A], …]: t increasing, A (e.g. µL fed) non-decreasing")]


class ExponentialFeed(_In):
    """An exponential feed; stored as pieces whose fed amount is exact at every piece end."""

    exponential: ExponentialFeedIn


def _input_kind(value: Any) -> str:
    """Which form an input is given in (the tag of :data:`InputIn`; anything else is validated as pieces)."""
    if isinstance(value, dict):
        return "(exponential)" if "exponential" in value and "accumulated" not in value else "(accumulated)"
    return "(pieces)"


#: an input as it may be given: pieces, or a feed profile that is stored as pieces. The tags are in
#: parentheses so that an error's field leaves them out (``service.errors.field_path``):
#: ``inputs.u_S[0]``, ``inputs.F.accumulated[2]``
InputIn = Annotated[
    Annotated[Annotated[list[Piece], Field(max_length=MAX_PIECES)], Tag("(pieces)")]
    | Annotated[AccumulatedFeed, Tag("(accumulated)")]
    | Annotated[ExponentialFeed, Tag("(exponential)")],
    Discriminator(_input_kind),
]
InputsIn = Annotated[dict[Name, InputIn], Field(max_length=10, description=(
    "input name → pieces [[t_start, t_end, value], …] (0 outside the pieces), or a feed profile "
    "{\"accumulated\": [[t, A], …]} or {\"exponential\": {t_start, t_end, rate, mu, pieces?}}, "
    "stored as pieces (docs/models.md)"))]
Withdrawal = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2, description="[t, volume]")]
Withdrawals = Annotated[list[Withdrawal], Field(max_length=MAX_WITHDRAWALS, description=(
    "sample withdrawals [[t, volume], …] (the model's 'volume' state; volume in its unit): at t the volume "
    "falls by the volume and every extensive state by the same fraction (docs/models.md)"))]


class ExperimentCreate(_In):
    """A cultivation: initial state (states or concentrations plus ``V``), piecewise-constant inputs
    ``[[t_start, t_end, value], …]`` (0 outside the pieces), constants and the planned ``t_end`` (h)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={"examples": [_EXP_EXAMPLE]})

    id: ExperimentId
    role: Role = "fit"
    group: GroupLabel | None = Field(None, description="the experiment's group (e.g. its strain) for the "
                                                       "study's per-group parameters (per_group)")
    initial_state: Annotated[dict[Name, FiniteFloat], Field(max_length=50)]
    inputs: InputsIn = Field(default_factory=dict)
    constants: Annotated[dict[Name, FiniteFloat], Field(max_length=50)] = Field(default_factory=dict)
    withdrawals: Withdrawals = Field(default_factory=list)
    t0: FiniteFloat = 0.0
    t_end: FiniteFloat
    t_out: Annotated[list[FiniteFloat], Field(max_length=20_000)] = Field(
        default_factory=list, description="planned sampling times (optional)")
    description: Annotated[str, Field(max_length=2000)] = ""


class ExperimentUpdate(_In):
    """Full replacement. Once measured, ``initial_state``, ``constants`` and ``t0`` are fixed and inputs
    before the latest measurement time cannot change."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={
        "examples": [{k: v for k, v in _EXP_EXAMPLE.items() if k != "id"} | {"t_end": 120.0}]})

    id: ExperimentId | None = None
    role: Role = "fit"
    group: GroupLabel | None = Field(None, description="the experiment's group for per-group parameters")
    initial_state: Annotated[dict[Name, FiniteFloat], Field(max_length=50)]
    inputs: InputsIn = Field(default_factory=dict)
    constants: Annotated[dict[Name, FiniteFloat], Field(max_length=50)] = Field(default_factory=dict)
    withdrawals: Withdrawals = Field(default_factory=list)
    t0: FiniteFloat = 0.0
    t_end: FiniteFloat
    t_out: Annotated[list[FiniteFloat], Field(max_length=20_000)] = Field(default_factory=list)
    description: Annotated[str, Field(max_length=2000)] = ""


class InputsUpdate(_In):
    """New inputs for the names given (others stay as they are); the past is immutable."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={
        "examples": [{"inputs": {"u_S": [[18.0, 40.0, 0.001], [40.0, 96.0, 0.004]]}, "t_end": 96.0}]})

    inputs: InputsIn = Field(default_factory=dict)
    t_end: FiniteFloat | None = None
    withdrawals: Withdrawals | None = Field(
        None, description="the experiment's withdrawals, replacing the stored ones (null: unchanged); those at or "
                          "before the latest measurement time cannot change")


class ExperimentPublic(_Out):
    model_config = ConfigDict(from_attributes=True, json_schema_extra={"examples": [
        _EXP_EXAMPLE | {"t0": 0.0, "t_out": [], "description": "", "n_measurements": 12, "t_latest": 9.0,
                        "inputs_version": 1, "created_at": "2024-06-01T08:00:00Z",
                        "updated_at": "2024-06-01T08:00:00Z"}]})

    id: str
    role: str
    group: str | None = Field(None, description="the experiment's group for per-group parameters (per_group)")
    initial_state: dict[str, float]
    inputs: dict[str, list[list[float]]]
    constants: dict[str, float]
    t0: float
    t_end: float
    t_out: list[float]
    withdrawals: list[list[float]] = Field(default_factory=list, description="sample withdrawals [[t, volume], …]")
    description: str
    n_measurements: int = Field(description="stored measurements")
    t_latest: float | None = Field(description="latest measurement time; inputs before it are immutable")
    inputs_version: int
    created_at: UtcDatetime
    updated_at: UtcDatetime


class ExperimentsPublic(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"count": 1, "data": [
        _EXP_EXAMPLE | {"t0": 0.0, "t_out": [], "description": "", "n_measurements": 12, "t_latest": 9.0,
                        "inputs_version": 1, "created_at": "2024-06-01T08:00:00Z",
                        "updated_at": "2024-06-01T08:00:00Z"}]}]})

    data: list[ExperimentPublic]
    count: int


class InputsVersionPublic(_Out):
    seq: int
    inputs: dict[str, list[list[float]]]
    t_locked: float | None
    revision: int
    created_at: UtcDatetime


class InputsHistoryPublic(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "experiment_id": "AV2", "current": {"u_S": [[18.0, 40.0, 0.001], [40.0, 96.0, 0.004]]},
        "history": [
            {"seq": 1, "inputs": {"u_S": [[18.0, 96.0, 0.001]]}, "t_locked": None, "revision": 2,
             "created_at": "2024-06-01T08:00:00Z"},
            {"seq": 2, "inputs": {"u_S": [[18.0, 40.0, 0.001], [40.0, 96.0, 0.004]]}, "t_locked": 39.0,
             "revision": 31, "created_at": "2024-06-02T23:00:00Z"}]}]})

    experiment_id: str
    current: dict[str, list[list[float]]]
    history: list[InputsVersionPublic]


# ---------------------------------------------------------------------------------- measurements
class MeasurementIn(_In):
    t: FiniteFloat = Field(description="time (h), ≥ the experiment's t0")
    output: Annotated[str, Field(min_length=1, max_length=64)]
    value: FiniteFloat
    sigma: PositiveFloat | None = Field(None, description="standard deviation; default from the noise model")


class MeasurementsCreate(_In):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={"examples": [
        {"measurements": [{"t": 3.0, "output": "c_S", "value": 25.58}, {"t": 3.0, "output": "c_X", "value": 3.59},
                          {"t": 3.0, "output": "c_P", "value": 0.02, "sigma": 0.25}]}]})

    measurements: Annotated[list[MeasurementIn], Field(min_length=1)]


class MeasurementsAccepted(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"revision": 7, "accepted": 3, "duplicates": 0}]})

    revision: int = Field(description="the study's data revision after this request")
    accepted: int
    duplicates: int


class MeasurementPublic(_Out):
    """A stored measurement. An excluded one stays listed with its audit fields (who: the key id
    and its label; when; why; the data revision the exclusion created); a correction ``supersedes``
    the measurement it replaces, which is excluded with ``superseded_by`` set."""

    id: int = Field(validation_alias=AliasChoices("id", "pk"), description="measurement id (for exclude/correct)")
    t: float
    output: str
    value: float
    sigma: float | None
    revision: int = Field(description="the data revision that stored it")
    excluded: bool = Field(False, description="true: estimation ignores it")
    excluded_at: UtcDatetime | None = None
    excluded_by: str | None = Field(None, description="id of the key that excluded it")
    excluded_by_label: str | None = Field(None, description="that key's label at the time")
    exclusion_reason: str | None = None
    excluded_revision: int | None = Field(None, description="the data revision the exclusion created")
    superseded_by: int | None = Field(None, description="id of the correcting measurement")
    supersedes: int | None = Field(None, description="id of the measurement this one corrects")


_MEAS_EXAMPLE: Any = {"id": 1, "t": 3.0, "output": "c_S", "value": 25.58, "sigma": None, "revision": 1,
                      "excluded": False, "excluded_at": None, "excluded_by": None, "excluded_by_label": None,
                      "exclusion_reason": None, "excluded_revision": None, "superseded_by": None,
                      "supersedes": None}


class MeasurementsPublic(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"experiment_id": "AV1", "count": 1,
                                                               "data": [_MEAS_EXAMPLE]}]})

    experiment_id: str
    data: list[MeasurementPublic]
    count: int


Reason = Annotated[str, StringConstraints(min_length=1, max_length=2000, strip_whitespace=True)]


class MeasurementExclude(_In):
    """Why the measurement is excluded (kept in the audit trail)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True, json_schema_extra={
        "examples": [{"reason": "sample mislabelled: it was AV2's"}]})

    reason: Reason


class MeasurementCorrect(_In):
    """The corrected value (and σ; ``null``: the noise model) of a measurement, and why."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True, json_schema_extra={
        "examples": [{"value": 3.59, "sigma": None, "reason": "transcription error: 35.9 was 3.59"}]})

    value: FiniteFloat
    sigma: PositiveFloat | None = Field(None, description="standard deviation; default from the noise model")
    reason: Reason


class MeasurementChangePublic(BaseModel):
    """An exclusion or a correction: the new data revision (a refit is queued), the excluded row
    with its audit fields and, for a correction, the new measurement."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "revision": 8, "excluded": _MEAS_EXAMPLE | {
            "excluded": True, "excluded_at": "2024-06-01T09:00:00Z", "excluded_by": "k_3fa9c01b2d4e",
            "excluded_by_label": "lab", "exclusion_reason": "transcription error: 35.9 was 3.59",
            "excluded_revision": 8, "superseded_by": 2},
        "correction": _MEAS_EXAMPLE | {"id": 2, "value": 3.59, "revision": 8, "supersedes": 1}}]})

    revision: int = Field(description="the study's data revision after the change")
    excluded: MeasurementPublic
    correction: MeasurementPublic | None = None


# -------------------------------------------------------------------------------------- estimate
Bounds = Annotated[list[float | None], Field(min_length=2, max_length=2, description="[lower, upper]")]


class ParameterEstimate(BaseModel):
    """One parameter (linear units). Fields an older stored estimate lacks are ``null``."""

    value: float | None = None
    ci95: Bounds | None = Field(default=None,
                                description="95 % Wald interval from the Fisher information, within the prior")
    ci95_clipped_to_prior: bool | None = Field(default=None, description="the linearised interval left the prior box")
    practically_identifiable: bool | None = Field(
        default=None, description="first-order relative standard error ln(10)·log10_sd below 50 %")
    log10_sd: float | None = Field(default=None, description="standard deviation of log10 θ̂")
    prior_bounds: Bounds | None = None
    tightened_bounds: Bounds | None = Field(default=None, description="the identifiability-guided tightened box")
    identifiable_from: list[str] | None = Field(default=None,
                                                description="outputs whose elites tightened this parameter")


class MIdPublic(BaseModel):
    """The structural identifiability matrix M_id (outputs × parameters, 0/1) and its source."""

    matrix: list[list[int]]
    outputs: list[str]
    parameters: list[str]
    assumption: str


class ExplorationPublic(BaseModel):
    """Whether a warm update also ran the exploration starts, and why."""

    ran: bool
    reason: str


class StateRebuiltPublic(BaseModel):
    """The kept online state could not be used (unreadable, another model): screening started afresh."""

    reason: str


class JobPublic(_Out):
    id: int = Field(validation_alias=AliasChoices("id", "pk"))
    status: str
    requested_revision: int
    started_revision: int | None
    attempts: int
    error: str | None


class EstimatePublic(BaseModel):
    """The compute body (``igbt_core.estimation.online.reidentify``, made JSON by
    ``service.estimates.estimate_body``) plus bookkeeping; non-finite numbers are null. An estimate
    stored by an older version lacks some fields: they are null (or empty)."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "revision": 7, "data_revision": 7, "status": "ok", "model_version": 1, "stale": False, "message": None,
        "parameters": {"mu_maxX": {"value": 0.094, "ci95": [0.08, 0.11], "ci95_clipped_to_prior": False,
                                   "practically_identifiable": True, "log10_sd": 0.04, "prior_bounds": [0.001, 1.0],
                                   "tightened_bounds": [0.05, 0.2], "identifiable_from": ["c_S", "c_X"]}},
        "objective": 41.2, "n_measurements": 36, "degrees_of_freedom": 28, "nrmse_total": 1.31,
        "nrmse_mean": 0.437,
        "nrmse": {"AV1": {"c_S": 0.4, "c_X": 0.5, "c_P": 0.41}},
        "trajectories": {"AV1": {"t": [0.0, 1.0], "c_S": [27.0, 26.1], "c_S_lo": [26.5, 25.6], "c_S_hi": [27.5, 26.6]}},
        "covariance_log10": [[0.0016]],
        "m_id": {"matrix": [[1, 1]], "outputs": ["c_X"], "parameters": ["Y_SX", "mu_maxX"],
                 "assumption": "generic rank"},
        "n_eval": {"screening_new_simulations": 0, "screening_cached_samples": 500, "refinement": 12,
                   "state_simulations": 14, "sensitivity_simulations": 12},
        "starts": 1, "exploration": {"ran": False, "reason": "Φ rose by 2.1 for 3 new residuals (≤ 10.3): consistent"},
        "timings": {"screening_s": 0.01, "tightening_s": 0.001, "refinement_s": 0.03, "uncertainty_s": 0.01,
                    "total_s": 0.05},
        "seed": 0, "screening_interpolated": False, "state_rebuilt": None, "error": None,
        "job": {"id": 3, "status": "done", "requested_revision": 7, "started_revision": 7, "attempts": 1,
                "error": None},
        "created_at": "2024-06-01T08:00:05Z"}]})

    revision: int | None = Field(description="data revision this estimate reflects (null: none yet)")
    data_revision: int = Field(description="the study's current data revision")
    status: Literal["pending", "ok", "insufficient_data", "failed"]
    model_version: int
    stale: bool = Field(description="true when newer data exist than this estimate reflects")
    message: str | None = Field(default=None, description="why nothing was fitted (no data on a fit experiment yet)")
    parameters: dict[str, ParameterEstimate] = Field(default_factory=dict)
    objective: float | None = Field(default=None, description="Φ_PI (eq 3) at the estimate")
    n_measurements: int | None = Field(default=None, description="fit measurements used")
    degrees_of_freedom: int | None = Field(default=None, description="n_measurements − number of parameters")
    nrmse_total: float | None = Field(default=None, description=(
        "NRMSE_total (eq 24): Σ NRMSE over experiments × outputs; grows when an experiment is added"))
    nrmse_mean: float | None = Field(default=None, description=(
        "mean NRMSE per experiment × output (nrmse_total / finite entries): comparable across revisions"))
    nrmse: dict[str, dict[str, float | None]] = Field(default_factory=dict,
                                                      description="NRMSE (eq 23) per experiment and output")
    trajectories: dict[str, dict[str, list[float | None]]] = Field(
        default_factory=dict, description="{experiment: {t, output, output_lo, output_hi, …}} on a dense grid")
    covariance_log10: list[list[float | None]] | None = Field(
        default=None,
        description="covariance of log10 θ̂ (parameters × parameters, model order) from the Fisher information")
    m_id: MIdPublic | None = None
    n_eval: dict[str, int] = Field(default_factory=dict, description=(
        "evaluation counts: screening_new_simulations, screening_cached_samples, refinement, state_simulations, "
        "sensitivity_simulations"))
    starts: int | None = Field(default=None, description="local refinement runs of this update")
    exploration: ExplorationPublic | None = None
    timings: dict[str, float | None] = Field(default_factory=dict, description="seconds per stage")
    seed: int | None = None
    screening_interpolated: bool | None = Field(
        default=None, description="some measurement times were read off the cached screening grid by interpolation")
    state_rebuilt: StateRebuiltPublic | None = None
    error: str | None = None
    job: JobPublic | None = None
    created_at: UtcDatetime | None = None


class PredictRequest(_In):
    """Hypothetical inputs (replacing the named inputs from now on; the past stays), optional new
    ``t_end`` and output grid."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={"examples": [
        {"inputs": {"u_S": [[18.0, 50.0, 0.001], [50.0, 120.0, 0.003]]}, "t_end": 120.0}]})

    inputs: Inputs = Field(default_factory=dict)
    t_end: FiniteFloat | None = None
    t_grid: Annotated[list[FiniteFloat], Field(max_length=5000)] | None = None


class PredictPublic(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "experiment_id": "AV2", "estimate_revision": 7, "model_version": 1, "t_end": 120.0,
        "trajectories": {"AV2": {"t": [0.0, 60.0, 120.0], "c_X": [2.0, 9.1, 14.2], "c_X_lo": [2.0, 8.7, 13.1],
                                 "c_X_hi": [2.0, 9.5, 15.3]}}}]})

    experiment_id: str
    estimate_revision: int
    model_version: int
    t_end: float
    trajectories: dict[str, dict[str, list[float | None]]]


# ----------------------------------------------------------------------------------------- model
class ModelPublic(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "version": 1, "content_hash": "3f2a9c0d1e2b3a4c", "parent_version": None, "note": "initial",
        "created_at": "2024-06-01T08:00:00Z", "spec": {"name": "fedbatch", "states": ["…"], "parameters": ["…"]}}]})

    version: int
    content_hash: str
    parent_version: int | None
    note: str
    created_at: UtcDatetime
    spec: dict[str, Any]


class ModelChangePublic(ModelPublic):
    """A model version just added or activated (made current), with the data revision the change
    created (wait for ``GET /estimate?min_revision=data_revision``)."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "version": 2, "content_hash": "9b1e7c2d4a5f6e01", "parent_version": 1,
        "note": "haldane(r_X): Haldane substrate inhibition", "created_at": "2024-06-02T10:00:00Z",
        "spec": {"name": "fedbatch+haldane_X", "effects": ["haldane(r_X)"], "parameters": ["…"]},
        "data_revision": 61}]})

    data_revision: int = Field(description="the study's data revision after the change (a refit is queued)")


class CustomParameterIn(_In):
    lower: PositiveFloat
    upper: PositiveFloat
    nominal: PositiveFloat | None = Field(None, description="neutral value (the term switched off), for LR tests")
    unit: Annotated[str, Field(max_length=64)] = ""
    description: Annotated[str, Field(max_length=500)] = ""


class CustomTermIn(_In):
    """``target' → target' + (expression)`` for a state (mode ``add``), ``r → r·(expression)`` for a
    rate (mode ``multiply``); the expression may use the model's names and the new parameters."""

    target: Annotated[str, Field(min_length=1, max_length=200)]
    expression: Annotated[str, Field(min_length=1, max_length=2000)]
    parameters: Annotated[dict[Name, CustomParameterIn], Field(max_length=20)] = Field(default_factory=dict)
    mode: Literal["add", "multiply"] | None = None


OptionValue = FiniteFloat | Annotated[str, Field(max_length=64)] | None


class EffectRequest(_In):
    """A named effect of the library on a target (``{"effect", "target", "options"?}``) or a custom
    term (``{"custom": {…}}``); see ``docs/model-improvement.md``."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={"examples": [
        {"effect": "haldane", "target": "r_X"},
        {"effect": "lag", "target": "r_X", "options": {"initial": 1.0}},
        {"custom": {"target": "m_X", "expression": "- k_x*m_X",
                    "parameters": {"k_x": {"lower": 1e-6, "upper": 1.0, "nominal": 1e-6, "unit": "1/h"}}}}]})

    effect: Annotated[str, Field(min_length=1, max_length=64)] | None = None
    target: Annotated[str, Field(min_length=1, max_length=200)] | None = None
    options: Annotated[dict[Name, OptionValue], Field(max_length=20)] | None = None
    custom: CustomTermIn | None = None


class VersionError(BaseModel):
    """One estimate of a model version: Φ (−2 log-likelihood up to a constant, σ known), AIC = Φ + 2p,
    BIC = Φ + p ln m (m fit measurements), NRMSE."""

    revision: int
    status: str
    objective: float | None
    nrmse_total: float | None = Field(description="Σ NRMSE over experiments × outputs (eq 24)")
    nrmse_mean: float | None = Field(None, description="mean NRMSE per experiment × output: comparable across "
                                                       "revisions (nrmse_total jumps when an experiment is added)")
    nrmse: dict[str, dict[str, float | None]] = Field(default_factory=dict)
    aic: float | None = None
    bic: float | None = None
    n_parameters: int | None = None
    n_measurements: int | None = None


class VersionParameter(BaseModel):
    value: float | None = None
    ci95: list[float | None] | None = None


class ModelVersionPublic(BaseModel):
    version: int
    content_hash: str
    parent_version: int | None
    note: str
    created_at: UtcDatetime
    current: bool
    effects: list[str] = Field(default_factory=list, description="effects added to the base model, in order")
    n_parameters: int | None = None
    errors: list[VersionError] = Field(description="error history: one entry per estimated data revision")
    estimate_revision: int | None = Field(None, description="revision of the latest ok estimate")
    parameters: dict[str, VersionParameter] = Field(default_factory=dict,
                                                    description="the latest ok estimate's values and 95 % CIs")


class ModelVersionsPublic(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"count": 2, "data": [{
        "version": 1, "content_hash": "3f2a9c0d1e2b3a4c", "parent_version": None, "note": "initial",
        "created_at": "2024-06-01T08:00:00Z", "current": False, "effects": [], "n_parameters": 8,
        "errors": [{"revision": 60, "status": "ok", "objective": 122.3, "nrmse_total": 3.70, "nrmse_mean": 0.411,
                    "nrmse": {"AV1": {"c_S": 0.151, "c_X": 0.169, "c_P": 1.033}}, "aic": 138.3, "bic": 158.8,
                    "n_parameters": 8, "n_measurements": 96}],
        "estimate_revision": 60, "parameters": {"mu_maxX": {"value": 0.094, "ci95": [0.08, 0.11]}}}, {
        "version": 2, "content_hash": "9b1e7c2d4a5f6e01", "parent_version": 1,
        "note": "haldane(r_X): Haldane substrate inhibition", "created_at": "2024-06-02T10:00:00Z", "current": True,
        "effects": ["haldane(r_X)"], "n_parameters": 9,
        "errors": [{"revision": 61, "status": "ok", "objective": 84.6, "nrmse_total": 3.36, "nrmse_mean": 0.373,
                    "nrmse": {}, "aic": 102.6, "bic": 125.7, "n_parameters": 9, "n_measurements": 96}],
        "estimate_revision": 61, "parameters": {"K_ISX": {"value": 3.3, "ci95": [0.1, 100.0]}}}]}]})

    data: list[ModelVersionPublic]
    count: int


# ----------------------------------------------------------------------------------- study, keys
class NoiseIn(_In):
    a: dict[Name, Annotated[float, Field(ge=0, allow_inf_nan=False)]]
    b: dict[Name, Annotated[float, Field(ge=0, allow_inf_nan=False)]]


class IdentifiabilityIn(_In):
    """The assumptions under which M_id is computed (``igbt_core.identifiability.assumption``)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={"examples": [
        {"initial_conditions": "known", "inputs": "time_varying", "known_values": {"m_P": 0}}]})

    initial_conditions: Literal["unknown", "known"] | Annotated[list[Name], Field(max_length=200)] = "unknown"
    inputs: Literal["constant", "time_varying"] = "constant"
    known_values: Annotated[dict[Name, FiniteFloat], Field(max_length=200)] = Field(default_factory=dict)


class StudyConfigIn(_In):
    """How a study is configured (``create_study``): a built-in model name or a spec, the noise model
    (default: Table II for c_S, c_X, c_P), prior bounds overrides and method settings."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={"examples": [
        {"model": "fedbatch", "bounds": {"mu_maxX": [0.01, 1.0]}, "n_sim": 500, "n_best": 10, "n_ref": 5,
         "m_id": "computed", "seed": 0}]})

    model: str | dict[str, Any] = "fedbatch"
    noise: NoiseIn | None = None
    bounds: dict[Name, Annotated[list[PositiveFloat], Field(min_length=2, max_length=2)]] | None = None
    n_sim: Annotated[int, Field(ge=10)] = 500
    n_best: Annotated[int, Field(ge=1)] = 10
    n_ref: Annotated[int, Field(ge=1, le=50)] = 5
    max_nfev: Annotated[int, Field(ge=5, le=2000)] | None = Field(None, description="local solver budget per start")
    m_id: Literal["computed", "table3"] | list[list[Literal[0, 1]]] = "computed"
    identifiability: IdentifiabilityIn | None = Field(
        None, description="assumptions of the computed M_id (default: unknown initial conditions, "
                          "inputs constant between switches; see docs/models.md)")
    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = 0
    per_group: Annotated[dict[Name, Annotated[list[GroupLabel], Field(min_length=1, max_length=50)]],
                         Field(max_length=60)] | None = Field(
        None, description="parameters estimated once per group of experiments, e.g. {\"mu_max\": [\"s1\", \"s2\"]} "
                          "(estimated as mu_max__s1, mu_max__s2); every other parameter is shared (docs/models.md)")


class StudyPublic(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "id": "st_5f1c2a9e0b7d", "name": "fermenter-3", "revision": 7, "model_version": 1,
        "created_at": "2024-06-01T08:00:00Z", "role": "write", "config": {"n_sim": 500, "n_best": 10}}]})

    id: str
    name: str
    revision: int
    model_version: int
    created_at: UtcDatetime
    role: str = Field(description="the role of the key making this request")
    config: dict[str, Any]


class ApiKeyCreate(_In):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"role": "read", "label": "dashboard"}]})

    role: Literal["read", "write", "admin"]
    label: Annotated[str, Field(max_length=200)] = ""


class ApiKeyPublic(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "id": "k_3fa9c01b2d4e", "study_id": "st_5f1c2a9e0b7d", "role": "read", "label": "dashboard",
        "secret": "igbt_k_3fa9c01b2d4e_Wm9vYmFy…"}]})

    id: str
    study_id: str
    role: str
    label: str
    secret: str = Field(description="shown once; only its SHA-256 is stored")


# ---------------------------------------------------------------------------------------- health
class HealthPublic(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"status": "ok"}]})

    status: str


class ReadyPublic(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"status": "ready", "database": "ok",
                                                               "compute": "available"}]})

    status: str
    database: str
    compute: str
