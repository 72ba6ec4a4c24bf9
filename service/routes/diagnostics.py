"""``GET /diagnostics`` (long-poll): is the current model adequate, where does it fail, and which
physical effect is missing? Computed by workers as ``diagnose`` jobs, never in the request."""

from __future__ import annotations

import time
from datetime import UTC
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response

from .. import jobs, store
from ..changes import DisconnectWatch
from ..db import read_session, write_session
from ..deps import ReadAuth, SettingsDep
from ..diagnosis_schemas import DiagnosticsPublic
from ..errors import NoEstimateError, error_responses
from ..schemas import JobPublic
from ._common import wake_worker

router = APIRouter(tags=["diagnostics"], responses=error_responses(422))


def _iso(dt: Any) -> str | None:
    if dt is None:
        return None
    return (dt if dt.tzinfo else dt.replace(tzinfo=UTC)).isoformat()


def load_diagnostics(request: Request, study_id: str) -> tuple[dict[str, Any], int | None]:
    """The diagnosis of the latest ok estimate of the current model version, or a ``pending``
    body; the second value is the estimate revision to enqueue a diagnose job for (``None``: no
    job needed — it is ready, queued, or running for this estimate)."""
    with read_session(request.app.state.read_sessions) as session:
        study = store.get_study(session, study_id)
        assert study is not None
        est = store.latest_estimate(session, study_id, study.model_version, ok_only=True)
        job = store.latest_job(session, study_id, jobs.DIAGNOSE)
        head: dict[str, Any] = {"model_version": study.model_version, "data_revision": study.revision,
                                "job": JobPublic.model_validate(job).model_dump() if job else None}
        if est is None:
            if jobs.active_jobs(session, study_id, jobs.REIDENTIFY):
                return _pending(head, None, f"waiting for the first ok estimate of model version "
                                            f"{study.model_version} (a re-identification is queued or running)"), None
            raise NoEstimateError(f"no ok estimate of model version {study.model_version} yet: post measurements "
                                  "and wait for GET /estimate to report 'ok'")
        head |= {"revision": est.revision, "stale": est.revision < study.revision}
        row = store.get_diagnostics(session, study_id, study.model_version, est.revision)
        if row is not None:
            body = dict(row.body) if isinstance(row.body, dict) else {}
            body |= head | {"status": row.status, "error": row.error, "created_at": _iso(row.created_at)}
            return body, None
        active = jobs.active_jobs(session, study_id, jobs.DIAGNOSE)
        covered = any(j.status == "queued" or j.started_revision == est.revision for j in active)
        pending = _pending(head, est.revision, f"ranking candidate effects for the estimate of revision "
                                               f"{est.revision} (model version {study.model_version})")
        return pending, None if covered else est.revision


def _pending(head: dict[str, Any], revision: int | None, message: str) -> dict[str, Any]:
    return {"status": "pending", "revision": revision, "stale": revision is None or revision < head["data_revision"],
            "adequate": None, "summary": "", "failures": [], "candidates": [], "message": message, "error": None,
            "created_at": None} | head


def public_response(body: dict[str, Any]) -> Response:
    """``body`` validated against :class:`DiagnosticsPublic` and served with the keys it has (a
    stored diagnosis keeps its own, an older one lacks some); non-finite numbers become null."""
    public = DiagnosticsPublic.model_validate(body)
    return Response(public.model_dump_json(exclude_unset=True), media_type="application/json")


def _enqueue(request: Request, study_id: str, revision: int) -> None:
    with write_session(request.app.state.write_sessions) as session:
        study = store.lock_study(session, study_id)
        jobs.enqueue(session, study.id, revision, kind=jobs.DIAGNOSE)
    wake_worker(request, study_id, kind=jobs.DIAGNOSE)


@router.get("/diagnostics", response_model=DiagnosticsPublic, responses=error_responses(401, 409, 422))
async def get_diagnostics(request: Request, principal: ReadAuth, settings: SettingsDep,
                          wait: Annotated[float, Query(ge=0, le=3600, allow_inf_nan=False,
                                                       description="seconds to long-poll (capped)")] = 0.0,
                          ) -> Response:
    """Diagnostics of the latest ok estimate of the current model version: ``adequate``, ``summary``,
    located ``failures``, and the candidate effects ranked best first (``effect``, ``target``,
    ``delta_objective``, ``lr_p_value``, ``delta_aic``, ``delta_bic``, ``validation_nrmse_change``,
    ``new_parameters``, …). The first request for an estimate queues a ``diagnose`` job (≈ 10–60 s)
    and answers ``status: "pending"``; with ``wait=S`` it long-polls up to S seconds (capped at
    ``long_poll_max_seconds``). ``409 no_estimate`` when the current model version has no ok
    estimate and none is being computed."""
    deadline = time.monotonic() + min(wait, settings.long_poll_max_seconds)
    changes, study_id = request.app.state.changes, principal.study_id

    async def read() -> tuple[int, dict[str, Any]]:
        since = changes.version(study_id)
        body, enqueue = await run_in_threadpool(load_diagnostics, request, study_id)
        if enqueue is not None:
            await run_in_threadpool(_enqueue, request, study_id, enqueue)
            body, _ = await run_in_threadpool(load_diagnostics, request, study_id)
        return since, body

    since, body = await read()
    if body["status"] != "pending" or time.monotonic() >= deadline:
        return public_response(body)
    async with DisconnectWatch(request.receive) as client:  # no work until the study changes
        while True:
            await changes.wait(study_id, since, deadline - time.monotonic(), until=client.gone)
            if client.gone.is_set():
                return public_response(body)
            since, body = await read()
            if body["status"] != "pending" or time.monotonic() >= deadline:
                return public_response(body)
