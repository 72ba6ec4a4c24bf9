"""``GET /estimate`` (long-poll) and ``POST /experiments/{id}/predict``."""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool

from igbt_core.errors import IgbtError

from .. import store
from ..compute import PredictInput, run_predict, study_config
from ..db import read_session
from ..deps import PredictorDep, ReadAuth, SettingsDep
from ..errors import ComputeTimeoutError, InputValidationError, NoEstimateError, error_responses
from ..estimates import prediction_inputs
from ..schemas import EstimatePublic, JobPublic, PredictPublic, PredictRequest
from ..validation import check_past_unchanged, validate_experiment
from ._common import change_version, experiment_or_404, spec_of, wait_for_change

router = APIRouter(tags=["estimate"], responses=error_responses(422))
log = logging.getLogger("igbt.service")


def load_estimate(request: Request, study_id: str) -> EstimatePublic:
    """The estimate for the study's current model version (``pending`` if none yet): the stored body
    (any shape ever stored) plus bookkeeping, validated against the response model."""
    with read_session(request.app.state.read_sessions) as session:
        study = store.get_study(session, study_id)
        assert study is not None
        est = store.latest_estimate(session, study_id, study.model_version)
        row = store.latest_job(session, study_id)
        job = JobPublic.model_validate(row) if row else None
        if est is None:
            return EstimatePublic(revision=None, data_revision=study.revision, status="pending",
                                  model_version=study.model_version, stale=study.revision > 0, job=job)
        body = dict(est.body) if isinstance(est.body, dict) else {}
        body.update(revision=est.revision, data_revision=study.revision, status=est.status,
                    model_version=est.model_version, stale=est.revision < study.revision, error=est.error,
                    job=job, created_at=est.created_at)
        return EstimatePublic.model_validate(body)


@router.get("/estimate", response_model=EstimatePublic, responses=error_responses(401, 422))
async def get_estimate(request: Request, principal: ReadAuth, settings: SettingsDep,
                       min_revision: Annotated[int | None, Query(ge=0, le=2**62,
                                                                 description="wait until revision ≥ this")] = None,
                       wait: Annotated[float, Query(ge=0, le=3600, allow_inf_nan=False,
                                                    description="seconds to long-poll (capped)")] = 0.0,
                       ) -> EstimatePublic:
    """The current estimate. With ``min_revision=R&wait=S`` waits up to S seconds (capped at
    ``long_poll_max_seconds``) until the estimate reflects data revision R; on timeout it returns
    the latest estimate as it is (check ``revision``)."""
    deadline = time.monotonic() + min(wait, settings.long_poll_max_seconds)
    while True:
        since = change_version(request, principal.study_id)
        estimate = await run_in_threadpool(load_estimate, request, principal.study_id)
        reached = min_revision is None or (estimate.revision is not None and estimate.revision >= min_revision)
        if reached or time.monotonic() >= deadline or await request.is_disconnected():
            return estimate
        await wait_for_change(request, principal.study_id, since, deadline)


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
                "constants": exp.constants, "t0": exp.t0, "t_end": t_end, "t_out": exp.t_out}
        models = request.app.state.models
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
