"""``/experiments/{id}/measurements``: durable, idempotent, deduplicated ingest."""

from __future__ import annotations

import hashlib
import json
import time
from typing import Annotated, Any

from fastapi import APIRouter, Header, Query, Request, status
from fastapi.responses import JSONResponse
from sqlalchemy.orm import Session

from .. import jobs, store
from ..deps import CommitterDep, MetricsDep, ModelsDep, ReadAuth, SessionDep, SettingsDep, WriteAuth
from ..errors import IdempotencyConflictError, InputValidationError, PayloadTooLargeError, error_responses
from ..schemas import MeasurementPublic, MeasurementsAccepted, MeasurementsCreate, MeasurementsPublic
from ..validation import T_MAX, check_measurement, measurement_limits
from ._common import experiment_or_404, spec_of, wake_worker

router = APIRouter(prefix="/experiments", tags=["measurements"], responses=error_responses(422))

IdempotencyKey = Annotated[str | None, Header(alias="Idempotency-Key", min_length=1, max_length=200,
                                              pattern=r"^[\x21-\x7e]+$",
                                              description="retry-safe: the same key and body store once")]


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
        spec = spec_of(session, study)
        outputs = set(spec["outputs"])
        limits = measurement_limits(spec, study.config.get("noise"), exp.initial_state, exp.constants, models=models)
        for i, m in enumerate(body.measurements):
            if m.output not in outputs:
                raise InputValidationError(f"unknown output {m.output!r}; the model has {', '.join(sorted(outputs))}",
                                           field=f"measurements[{i}].output")
            if m.t < exp.t0:
                raise InputValidationError(f"before the experiment starts (t0={exp.t0:g})",
                                           field=f"measurements[{i}].t")
            if m.t > T_MAX:
                raise InputValidationError(f"times must lie within ±{T_MAX:g} h", field=f"measurements[{i}].t")
            check_measurement(limits, f"measurements[{i}]", m.output, m.value, m.sigma)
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
    data = [MeasurementPublic.model_validate(m) for m in store.list_measurements(session, exp.pk, since_revision)]
    return MeasurementsPublic(experiment_id=exp.exp_id, data=data, count=len(data))
