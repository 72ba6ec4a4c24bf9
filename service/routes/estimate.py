"""``GET /estimate`` (long-poll, served from :mod:`service.estimates`' cache) and
``POST /experiments/{id}/predict``."""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response

from igbt_core.errors import IgbtError

from .. import store
from ..changes import DisconnectWatch
from ..compute import PredictInput, run_predict, study_config
from ..db import read_session
from ..deps import PredictorDep, ReadAuth, SettingsDep
from ..errors import ComputeTimeoutError, InputValidationError, NoEstimateError, error_responses
from ..estimates import EstimateSnapshot, estimate_snapshot, prediction_inputs
from ..schemas import EstimatePublic, PredictPublic, PredictRequest
from ..validation import check_past_unchanged, validate_experiment
from ._common import experiment_or_404, spec_of

router = APIRouter(tags=["estimate"], responses=error_responses(422))
log = logging.getLogger("igbt.service")


def _answer(request: Request, snapshot: EstimateSnapshot) -> Response:
    """The snapshot's JSON, gzip-compressed when the client accepts it and it is large."""
    headers = {"Vary": "Accept-Encoding"}
    if snapshot.gzip is not None and "gzip" in request.headers.get("accept-encoding", ""):
        return Response(snapshot.gzip, media_type="application/json", headers=headers | {"Content-Encoding": "gzip"})
    return Response(snapshot.body, media_type="application/json", headers=headers)


async def _snapshot(request: Request, study_id: str, since: int) -> EstimateSnapshot:
    """The study's estimate as served; the requests that saw change version ``since`` share one read."""
    state = request.app.state
    return await state.flights.run(("estimate", study_id, since), estimate_snapshot,
                                   state.read_sessions, state.estimate_cache, study_id)


@router.get("/estimate", response_model=EstimatePublic, responses=error_responses(401, 422))
async def get_estimate(request: Request, principal: ReadAuth, settings: SettingsDep,
                       min_revision: Annotated[int | None, Query(ge=0, le=2**62,
                                                                 description="wait until revision ≥ this")] = None,
                       wait: Annotated[float, Query(ge=0, le=3600, allow_inf_nan=False,
                                                    description="seconds to long-poll (capped)")] = 0.0,
                       ) -> Response:
    """The current estimate. With ``min_revision=R&wait=S`` waits up to S seconds (capped at
    ``long_poll_max_seconds``) until the estimate reflects data revision R; on timeout it returns
    the latest estimate as it is (check ``revision``). A waiting request does nothing until the
    study changes (see :mod:`service.changes`). Large answers are gzip-compressed when accepted."""
    deadline = time.monotonic() + min(wait, settings.long_poll_max_seconds)
    changes = request.app.state.changes
    study_id = principal.study_id

    def reached(snapshot: EstimateSnapshot) -> bool:
        return min_revision is None or (snapshot.revision is not None and snapshot.revision >= min_revision)

    since = changes.version(study_id)
    snapshot = await _snapshot(request, study_id, since)
    if reached(snapshot) or time.monotonic() >= deadline:
        return _answer(request, snapshot)
    async with DisconnectWatch(request.receive) as client:
        while True:
            await changes.wait(study_id, since, deadline - time.monotonic(), until=client.gone)
            if client.gone.is_set():
                return _answer(request, snapshot)
            since = changes.version(study_id)
            snapshot = await _snapshot(request, study_id, since)
            if reached(snapshot) or time.monotonic() >= deadline:
                return _answer(request, snapshot)


def _predict_input(request: Request, study_id: str, experiment_id: str,
                   body: PredictRequest) -> tuple[PredictInput, int, int]:
    """The prediction's input, the estimate revision and the model version, read in one snapshot."""
    with read_session(request.app.state.read_sessions) as session:
        study = store.get_study(session, study_id)
        assert study is not None
        exp = experiment_or_404(session, study_id, experiment_id)
        est = store.latest_estimate(session, study_id, study.model_version, ok_only=True)
        if est is None:
            raise NoEstimateError("no estimate yet: post measurements and wait for GET /estimate to report 'ok'")
        _, t_latest, _ = store.experiment_stats(session, [exp.pk])[exp.pk]
        inputs = {**exp.inputs, **body.inputs}
        check_past_unchanged(exp.inputs, inputs, t_latest, exp.t0)
        t_end = body.t_end if body.t_end is not None else exp.t_end
        if t_latest is not None and t_end < t_latest:
            raise InputValidationError(f"must not be before the latest measurement (t={t_latest:g})", field="t_end")
        spec = spec_of(session, study)
        data = {"id": exp.exp_id, "role": exp.role, "initial_state": exp.initial_state, "inputs": inputs,
                "constants": exp.constants, "t0": exp.t0, "t_end": t_end, "t_out": exp.t_out,
                "withdrawals": exp.withdrawals or []}
        models = request.app.state.models
        data["group"] = exp.group_label  # per-group parameters: predicted with the experiment's own group
        experiment = validate_experiment(spec, data, models=models)
        if body.t_grid is not None and any(t < exp.t0 for t in body.t_grid):
            raise InputValidationError(f"times must be ≥ t0={exp.t0:g}", field="t_grid")
        config = study_config(study.config, models.get(spec)[0], model_version=study.model_version)
        parameters, cov = prediction_inputs(est.body if isinstance(est.body, dict) else {},
                                            config.model.parameter_names)
        job = PredictInput(config, parameters, cov, experiment, None if body.t_grid is None else tuple(body.t_grid))
        return job, est.revision, study.model_version


@router.post("/experiments/{experiment_id}/predict", response_model=PredictPublic,
             responses=error_responses(400, 401, 404, 409, 413, 422, 503), tags=["estimate"])
async def predict(experiment_id: str, body: PredictRequest, request: Request, principal: ReadAuth,
                  settings: SettingsDep, predictor: PredictorDep) -> PredictPublic:
    """Predicted trajectories with bands for hypothetical future inputs (the past stays as measured),
    from the latest ``ok`` estimate."""
    job, revision, model_version = await run_in_threadpool(
        _predict_input, request, principal.study_id, experiment_id, body)
    future = predictor.submit(run_predict, job)
    try:
        traj = await asyncio.wait_for(asyncio.wrap_future(future), settings.predict_timeout_seconds)
    except TimeoutError:
        predictor.reset()
        raise ComputeTimeoutError(f"prediction took longer than {settings.predict_timeout_seconds:g} s") from None
    except IgbtError:
        raise  # the app's handler maps it (422, its field)
    except ValueError as exc:  # the estimate cannot be used for a prediction (e.g. no parameter values)
        raise InputValidationError(str(exc), field=getattr(exc, "field", None)) from None
    return PredictPublic(experiment_id=experiment_id, estimate_revision=revision, model_version=model_version,
                         t_end=job.experiment.t_end, trajectories={experiment_id: traj})
