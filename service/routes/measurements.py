"""``/experiments/{id}/measurements``: durable, idempotent, deduplicated ingest; exclusion and
correction of one measurement with an audit trail (nothing is deleted)."""

from __future__ import annotations

import hashlib
import json
import time
from typing import Annotated, Any

from fastapi import APIRouter, Header, Path, Query, Request, status
from fastapi.responses import JSONResponse
from sqlalchemy.orm import Session

from .. import jobs, store
from ..db import write_session
from ..deps import (
    CommitterDep,
    MetricsDep,
    ModelsDep,
    Principal,
    ReadAuth,
    SessionDep,
    SettingsDep,
    WriteAuth,
    WriterDep,
)
from ..errors import (
    ConflictError,
    IdempotencyConflictError,
    InputValidationError,
    NotFoundError,
    PayloadTooLargeError,
    error_responses,
)
from ..models import ApiKey, Experiment, Measurement, Study
from ..schemas import (
    MeasurementChangePublic,
    MeasurementCorrect,
    MeasurementExclude,
    MeasurementPublic,
    MeasurementsAccepted,
    MeasurementsCreate,
    MeasurementsPublic,
)
from ..validation import T_MAX, MeasurementLimits, ModelCache, check_measurement, measurement_limits
from ._common import experiment_or_404, wake_worker

router = APIRouter(prefix="/experiments", tags=["measurements"], responses=error_responses(422))

IdempotencyKey = Annotated[str | None, Header(alias="Idempotency-Key", min_length=1, max_length=200,
                                              pattern=r"^[\x21-\x7e]+$",
                                              description="retry-safe: the same key and body store once")]


def _limits(session: Session, study: Study, exp: Experiment, models: ModelCache) -> tuple[MeasurementLimits, set[str]]:
    """What the experiment's measurements may be (``service.validation``) and the model's outputs."""
    mv = store.get_model_version(session, study.id, study.model_version)
    assert mv is not None, "every study has its current model version"
    limits = measurement_limits(mv.spec, study.config.get("noise"), exp.initial_state, exp.constants, models=models,
                                content_hash=mv.content_hash)
    return limits, set(mv.spec["outputs"])


def _fingerprint(experiment_id: str, body: MeasurementsCreate) -> str:
    payload = {"path": f"/experiments/{experiment_id}/measurements", "body": body.model_dump(mode="json")}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


@router.post("/{experiment_id}/measurements", status_code=status.HTTP_202_ACCEPTED,
             response_model=MeasurementsAccepted, responses=error_responses(400, 401, 403, 404, 409, 413, 422))
def post_measurements(experiment_id: str, body: MeasurementsCreate, principal: WriteAuth, committer: CommitterDep,
                      settings: SettingsDep, metrics: MetricsDep, models: ModelsDep, request: Request,
                      idempotency_key: IdempotencyKey = None) -> JSONResponse:
    """Append measurements. Answers 202 only after they are committed. Identical measurements
    (same experiment, t, output, value) are stored once and counted as ``duplicates``; with an
    ``Idempotency-Key`` the whole request is stored once and the first answer is replayed.
    A batch with any new measurement increments the data revision and queues a re-identification."""
    started = time.perf_counter()
    limit = settings.max_measurements_per_request
    if len(body.measurements) > limit:
        raise PayloadTooLargeError(f"at most {limit} measurements per request; got {len(body.measurements)}",
                              field="measurements")
    fingerprint = _fingerprint(experiment_id, body) if idempotency_key else ""

    def work(session: Session) -> tuple[dict[str, Any], int, dict[str, str], int]:
        study = store.lock_study(session, principal.study_id)
        if idempotency_key:
            record = store.get_idempotency(session, study.id, idempotency_key)
            if record is not None:
                if record.request_sha256 != fingerprint:
                    raise IdempotencyConflictError("Idempotency-Key was used for a different request",
                                                   field="Idempotency-Key")
                return record.response, record.status_code, {"Idempotent-Replayed": "true"}, 0
        exp = experiment_or_404(session, study.id, experiment_id)
        limits, outputs = _limits(session, study, exp, models)
        for i, m in enumerate(body.measurements):
            if m.output not in outputs:
                raise InputValidationError(f"unknown output {m.output!r}; the model has {', '.join(sorted(outputs))}",
                                           field=f"measurements[{i}].output")
            if m.t < exp.t0:
                raise InputValidationError(f"before the experiment starts (t0={exp.t0:g})",
                                           field=f"measurements[{i}].t")
            if m.t > T_MAX:
                raise InputValidationError(f"times must lie within ±{T_MAX:g} h", field=f"measurements[{i}].t")
            check_measurement(limits, f"measurements[{i}].", m.output, m.value, m.sigma)
        seen = store.existing_measurement_keys(session, exp.pk, (m.t for m in body.measurements))
        rows = []
        for m in body.measurements:
            key = (m.t, m.output, m.value)
            if key not in seen:
                seen.add(key)
                rows.append((m.t, m.output, m.value, m.sigma))
        revision = study.revision
        if rows:
            revision = store.bump_revision(session, study)
            store.add_measurements(session, exp.pk, rows, revision)
            jobs.enqueue(session, study.id, revision)
        answer = MeasurementsAccepted(revision=revision, accepted=len(rows),
                                      duplicates=len(body.measurements) - len(rows)).model_dump()
        if idempotency_key:
            store.put_idempotency(session, study.id, idempotency_key, fingerprint, 202, answer)
        return answer, 202, {}, len(rows)

    # durable before the answer: the group's single commit (one fsync) covers this request
    answer, code, headers, n_new = committer.submit(work)
    if headers:
        return JSONResponse(answer, status_code=code, headers=headers)
    metrics.ingest_seconds.observe(time.perf_counter() - started)
    if n_new:
        wake_worker(request, principal.study_id)
    return JSONResponse(answer, status_code=202)


@router.get("/{experiment_id}/measurements", response_model=MeasurementsPublic, responses=error_responses(401, 404))
def list_measurements(experiment_id: str, principal: ReadAuth, session: SessionDep,
                      since_revision: Annotated[int, Query(ge=0, le=2**62)] = 0) -> MeasurementsPublic:
    """Stored measurements sorted by time (then output); ``since_revision`` returns only newer ones."""
    exp = experiment_or_404(session, principal.study_id, experiment_id)
    data = [measurement_public(m) for m in store.list_measurements(session, exp.pk, since_revision)]
    return MeasurementsPublic(experiment_id=exp.exp_id, data=data, count=len(data))


def measurement_public(m: Measurement) -> MeasurementPublic:
    return MeasurementPublic.model_validate(m).model_copy(update={"excluded": m.excluded_at is not None})


MeasurementId = Annotated[int, Path(ge=1, le=2**62, description="the measurement's ``id`` (GET …/measurements)")]


def _measurement_or_404(session: Session, exp: Experiment, measurement_id: int) -> Measurement:
    row = store.get_measurement(session, exp.pk, measurement_id)
    if row is None:
        raise NotFoundError(f"measurement {measurement_id} not found in experiment {exp.exp_id!r}",
                            field="measurement_id")
    if row.excluded_at is not None:
        raise ConflictError(f"measurement {measurement_id} is already excluded ({row.exclusion_reason})",
                            field="measurement_id")
    return row


def _exclude(session: Session, study: Study, principal: Principal, row: Measurement, reason: str, revision: int,
             superseded_by: int | None = None) -> None:
    key = session.get(ApiKey, principal.key_id) if principal.key_id else None
    store.exclude_measurement(session, row, key_id=principal.key_id, key_label=key.label if key else None,
                              reason=reason, revision=revision, superseded_by=superseded_by)
    jobs.enqueue(session, study.id, revision)


@router.post("/{experiment_id}/measurements/{measurement_id}/exclude", response_model=MeasurementChangePublic,
             responses=error_responses(400, 401, 403, 404, 409, 413, 422))
def exclude_measurement(experiment_id: str, measurement_id: MeasurementId, body: MeasurementExclude,
                        principal: WriteAuth, writer: WriterDep, request: Request) -> MeasurementChangePublic:
    """Exclude a measurement from estimation. Nothing is deleted: the row stays listed with who
    (key id and label), when and why. Creates a data revision and queues a re-identification;
    409 if it is excluded already."""
    with write_session(writer) as session:
        study = store.lock_study(session, principal.study_id)
        row = _measurement_or_404(session, experiment_or_404(session, study.id, experiment_id), measurement_id)
        revision = store.bump_revision(session, study)
        _exclude(session, study, principal, row, body.reason, revision)
        out = MeasurementChangePublic(revision=revision, excluded=measurement_public(row))
    wake_worker(request, principal.study_id)
    return out


@router.post("/{experiment_id}/measurements/{measurement_id}/correct", status_code=status.HTTP_201_CREATED,
             response_model=MeasurementChangePublic, responses=error_responses(400, 401, 403, 404, 409, 413, 422))
def correct_measurement(experiment_id: str, measurement_id: MeasurementId, body: MeasurementCorrect,
                        principal: WriteAuth, writer: WriterDep, models: ModelsDep,
                        request: Request) -> MeasurementChangePublic:
    """Correct a measurement: a new measurement (same experiment, t and output; the new value and
    σ) supersedes it, and the old one is excluded with the reason (kept and listed). The new value
    passes the same checks as a posted one. Creates a data revision and queues a re-identification."""
    with write_session(writer) as session:
        study = store.lock_study(session, principal.study_id)
        exp = experiment_or_404(session, study.id, experiment_id)
        row = _measurement_or_404(session, exp, measurement_id)
        limits, _ = _limits(session, study, exp, models)
        check_measurement(limits, "", row.output, body.value, body.sigma)
        if body.value == row.value and body.sigma == row.sigma:
            raise InputValidationError("the correction equals the measurement", field="value")
        if body.value != row.value and (row.t, row.output, body.value) in store.existing_measurement_keys(
                session, exp.pk, [row.t]):
            raise ConflictError(f"{row.output} at t={row.t:g} with value {body.value:g} is stored already",
                                field="value")
        revision = store.bump_revision(session, study)
        _exclude(session, study, principal, row, body.reason, revision)
        new = store.add_measurement(session, exp.pk, row.t, row.output, body.value, body.sigma, revision,
                                    supersedes=row.pk)
        row.superseded_by = new.pk
        session.flush()
        out = MeasurementChangePublic(revision=revision, excluded=measurement_public(row),
                                      correction=measurement_public(new))
    wake_worker(request, principal.study_id)
    return out
