"""``GET /diagnostics`` response bodies: the stored diagnosis (``service.diagnoses``) and its parts."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from .schemas import JobPublic, UtcDatetime

__all__ = [
    "BaselinePublic",
    "CandidatePublic",
    "DiagnosisTestsPublic",
    "DiagnosticsPublic",
    "DiscriminationPublic",
    "FailurePublic",
    "MaxDifferencePublic",
    "NewParameterPublic",
    "RankingSettingsPublic",
    "RunnerUpPublic",
    "SeriesTestPublic",
    "SkippedCandidatePublic",
    "ValidationDiagnosisPublic",
]

Num = float | None  # a number of a diagnosis; null when not finite (or not defined)


class _DiagnosisPart(BaseModel):
    """A part of a stored diagnosis. Every field is optional: a diagnosis stored by an older version
    may lack some (they are then absent from the answer, never invented); a key this version does not
    declare is passed through unchanged."""

    model_config = ConfigDict(extra="allow")


class FailurePublic(_DiagnosisPart):
    """A located systematic misfit: a time window of one experiment, or a region of predicted outputs."""

    id: str | None = Field(None, description="data:output@experiments:window:direction")
    kind: str | None = Field(None, description="time_window · region")
    data: str | None = Field(None, description="fit · validation")
    output: str | None = None
    experiments: list[str] | None = None
    direction: str | None = Field(None, description="under-predicted (mean residual > 0) · over-predicted")
    mean_residual: Num = Field(None, description="mean standardized residual over the window, in σ")
    scan_statistic: Num = Field(None, description="Σr/√n over the window")
    threshold: Num = None
    n: int | None = None
    t_start: Num = None
    t_end: Num = None
    region: dict[str, list[Num]] | None = Field(None, description="predicted outputs' [min, max] over the window")
    condition: str | None = Field(None, description="the output a region scan sorted by (null: a time window)")
    text: str | None = None


class SeriesTestPublic(_DiagnosisPart):
    """Tests of one residual series (``experiment`` ``"*"``: pooled over experiments)."""

    experiment: str | None = None
    output: str | None = None
    n: int | None = None
    mean: Num = None
    rms: Num = None
    chi2: Num = None
    runs: int | None = None
    runs_expected: Num = None
    runs_z: Num = None
    runs_p: Num = Field(None, description="one-sided: too few runs")
    lag1: Num = None
    durbin_watson: Num = None


class DiagnosisTestsPublic(_DiagnosisPart):
    by_output: dict[str, SeriesTestPublic] | None = None
    by_series: list[SeriesTestPublic] | None = None


class ValidationUncertaintyPublic(_DiagnosisPart):
    """How the parameter uncertainty entered the validation test (docs/calibration.md): ``method``
    linear | ensemble | profile | none, why, the largest RSE, the linear test beside it, the
    ensemble's or the joint refit's record, the seed."""

    method: str | None = None
    reason: str | None = None
    max_rse: Num = None
    linear_objective_adjusted: Num = None
    linear_chi2_p_value: Num = None
    linear_failures: int | None = None
    ensemble: dict[str, Num] | None = None
    profile: dict[str, Any] | None = None
    seed: int | None = None


class ValidationDiagnosisPublic(_DiagnosisPart):
    """The validation experiments at the estimate (innovations: parameter uncertainty included)."""

    objective: Num = None
    objective_adjusted: Num = None
    n_measurements: int | None = None
    chi2_p_value: Num = None
    nrmse: dict[str, dict[str, Num]] | None = None
    residuals: dict[str, dict[str, list[Num]]] | None = None
    uncertainty: ValidationUncertaintyPublic | None = None


class BaselinePublic(_DiagnosisPart):
    """The refitted baseline every candidate is compared with."""

    objective: Num = None
    parameters: dict[str, Num] | None = None
    nrmse_total: Num = None
    n_eval: int | None = None


class NewParameterPublic(_DiagnosisPart):
    value: Num = None
    ci95: list[Num] | None = None
    unit: str | None = None
    prior_bounds: list[Num] | None = None
    neutral: Num = None
    at_bound: bool | None = None
    identifiable_from: list[str] | None = None
    description: str | None = None


class CandidatePublic(_DiagnosisPart):
    """One candidate effect on one target, refitted, with its evidence (candidate − baseline)."""

    effect: str | None = None
    target: str | None = None
    title: str | None = None
    rank: int | None = None
    significant: bool | None = None
    nested: bool | None = None
    delta_parameters: int | None = None
    objective: Num = None
    delta_objective: Num = Field(None, description="ΔΦ")
    lr_statistic: Num = None
    lr_p_value: Num = Field(None, description="null for a replacement (not nested) effect")
    delta_aic: Num = None
    delta_bic: Num = None
    validation: str | None = Field(None, description="confirmed · neutral · contradicted · none")
    validation_delta_objective: Num = None
    validation_nrmse_change: Num = None
    nrmse_total: Num = None
    nrmse_total_change: Num = None
    new_parameters: dict[str, NewParameterPublic] | None = None
    parameters: dict[str, Num] | None = None
    removes: list[str] | None = None
    remaining: list[str] | None = None
    introduces: list[str] | None = None
    adequate_after: bool | None = None
    n_eval: int | None = None
    seconds: Num = None
    effects: list[str] | None = None
    notes: list[str] | None = None


class MaxDifferencePublic(_DiagnosisPart):
    experiment: str | None = None
    output: str | None = None
    t: Num = None
    max_difference_sigma: Num = None


class DiscriminationPublic(_DiagnosisPart):
    current: MaxDifferencePublic | None = None
    hint: str | None = None
    text: str | None = None


class RunnerUpDesignPublic(_DiagnosisPart):
    id: int | None = Field(None, description="the design's id: GET /design/{id}, POST /design/{id}/apply")
    status: str | None = Field(None, description="its status when the diagnosis was stored")
    href: str | None = None
    rivals: list[str] | None = None
    command: str | None = Field(None, description="igbt diagnose (offline): the igbt design command of the pair")


class RunnerUpPublic(_DiagnosisPart):
    effect: str | None = None
    target: str | None = None
    delta_bic: Num = None
    margin_bic: Num = None
    near_equivalent: bool | None = None
    discrimination: DiscriminationPublic | None = Field(None, description="only when near-equivalent")
    design: RunnerUpDesignPublic | None = Field(
        None, description="only when near-equivalent: the discrimination design queued with the diagnosis")


class SkippedCandidatePublic(_DiagnosisPart):
    effect: str | None = None
    target: str | None = None
    reason: str | None = None


class RankingSettingsPublic(_DiagnosisPart):
    n_starts: int | None = None
    max_nfev: int | None = None
    box_log10: Num = None


class DiagnosticsPublic(BaseModel):
    """The diagnosis of the latest ok estimate of the current model version (``service.diagnoses``:
    residual diagnostics, the ranked candidate effects and the verdict) plus bookkeeping. ``status``
    ``pending``: being computed (poll, or long-poll with ``wait``; ``message`` says what it waits
    for); ``failed``: ``error`` says why. A field the diagnosis does not have (pending, failed, or
    stored by an older version) is absent; non-finite numbers are null."""

    model_config = ConfigDict(extra="allow", json_schema_extra={"examples": [{
        "status": "ok", "revision": 60, "model_version": 1, "data_revision": 60, "stale": False,
        "adequate": False,
        "summary": "The model is not consistent with the measurements: χ² = 122.3 on 88 degrees of freedom …",
        "verdict": "effect_found",
        "recommendation": "Add Haldane substrate inhibition on r_X (haldane): Φ falls by 37.7 …",
        "failures": [{"id": "validation:c_S@CV:24-51h:under-predicted", "kind": "time_window", "output": "c_S",
                      "experiments": ["CV"], "direction": "under-predicted", "mean_residual": 3.5,
                      "t_start": 24.0, "t_end": 51.0, "text": "c_S under-predicted by 3.5 σ …"}],
        "candidates": [{"effect": "haldane", "target": "r_X", "rank": 1, "significant": True, "nested": True,
                        "delta_objective": -37.7, "lr_p_value": 4.1e-10, "delta_aic": -35.7, "delta_bic": -33.2,
                        "validation": "confirmed", "validation_nrmse_change": -0.23,
                        "new_parameters": {"K_ISX": {"value": 3.26, "ci95": [0.104, 101.9], "unit": "g/L"}}}],
        "runner_up": {"effect": "crowding", "target": "r_X", "delta_bic": -12.5, "margin_bic": 20.6,
                      "near_equivalent": False},
        "job": {"id": 12, "status": "done", "requested_revision": 60, "started_revision": 60, "attempts": 1,
                "error": None},
        "error": None, "created_at": "2024-06-01T09:00:00Z"}]})

    # bookkeeping
    status: Literal["pending", "ok", "failed"]
    revision: int | None = Field(description="data revision of the estimate diagnosed (null: no ok estimate yet)")
    model_version: int
    data_revision: int = Field(description="the study's current data revision")
    stale: bool = Field(description="true when newer data exist than the diagnosed estimate reflects")
    message: str | None = Field(None, description="pending: what the diagnosis waits for")
    job: JobPublic | None = None
    error: str | None = None
    created_at: UtcDatetime | None = None
    # residual diagnostics of the (refitted) baseline
    adequate: bool | None = None
    summary: str = ""
    objective: Num = Field(None, description="Φ = χ² on the fit experiments")
    n_measurements: int | None = None
    n_parameters: int | None = None
    dof: int | None = None
    reduced_chi2: Num = None
    chi2_p_value: Num = None
    alpha: Num = None
    failures: list[FailurePublic] = Field(default_factory=list, description="fit data first, then validation")
    tests: DiagnosisTestsPublic | None = Field(None, description="runs tests, lag-1, Durbin–Watson")
    residuals: dict[str, dict[str, list[Num]]] | None = Field(
        None, description="{experiment: {output: standardized residuals, t_<output>: times}}")
    nrmse: dict[str, dict[str, Num]] | None = None
    nrmse_total: Num = Field(None, description="Σ NRMSE over fit and validation experiments")
    parameters: dict[str, Num] | None = Field(None, description="the diagnosed estimate")
    validation: ValidationDiagnosisPublic | None = None
    # ranking of the candidate effects
    verdict: str | None = Field(None, description="effect_found · adequate · unexplained_misfit")
    recommendation: str | None = None
    baseline: BaselinePublic | None = None
    candidates: list[CandidatePublic] = Field(default_factory=list, description="ranked best first")
    runner_up: RunnerUpPublic | None = None
    skipped: list[SkippedCandidatePublic] | None = None
    seconds: Num = None
    settings: RankingSettingsPublic | None = None


