"""``/experiments``: create, list, read, replace; ``/experiments/{id}/inputs``: future inputs."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response, status

from .. import jobs, store
from ..db import write_session
from ..deps import ModelsDep, ReadAuth, SessionDep, SettingsDep, WriteAuth, WriterDep
from ..errors import AlreadyExistsError, ImmutablePastError, InputValidationError, error_responses
from ..models import Experiment, utcnow
from ..schemas import (
    ExperimentCreate,
    ExperimentPublic,
    ExperimentsPublic,
    ExperimentUpdate,
    InputsHistoryPublic,
    InputsUpdate,
    InputsVersionPublic,
)
from ..validation import (
    check_past_unchanged,
    check_past_withdrawals,
    normalised_inputs,
    validate_experiment,
    validate_group,
)
from ._common import experiment_or_404, experiment_public, experiments_public, spec_of, wake_worker

router = APIRouter(prefix="/experiments", tags=["experiments"], responses=error_responses(422))


def _fields(body: ExperimentCreate | ExperimentUpdate, exp_id: str) -> dict[str, Any]:
    data = body.model_dump()
    data["id"] = exp_id
    data["t_out"] = sorted(data["t_out"])
    data["inputs"] = normalised_inputs(data["inputs"])  # feed profiles → pieces (what is stored)
    return data


def _withdrawals(exp: Any) -> list[list[float]]:
    """The core's form of a validated experiment's withdrawals (sorted, those at one time summed)."""
    return [list(w) for w in exp.withdrawals]


@router.post("", status_code=status.HTTP_201_CREATED, response_model=ExperimentPublic,
             responses=error_responses(400, 401, 403, 409, 413, 422))
def create_experiment(body: ExperimentCreate, principal: WriteAuth, writer: WriterDep, settings: SettingsDep,
                      models: ModelsDep, request: Request, response: Response) -> ExperimentPublic:
    """Create a cultivation (data revision +1)."""
    data = _fields(body, body.id)
    with write_session(writer) as session:
        study = store.lock_study(session, principal.study_id)
        if store.get_experiment(session, study.id, body.id) is not None:
            raise AlreadyExistsError(f"experiment {body.id!r} exists; use PUT /experiments/{body.id}", field="id")
        if store.count_experiments(session, study.id) >= settings.max_experiments_per_study:
            raise InputValidationError(f"a study holds at most {settings.max_experiments_per_study} experiments",
                                   field="id")
        data["withdrawals"] = _withdrawals(validate_experiment(spec_of(session, study), data, models=models))
        validate_group(study.config, data)
        revision = store.bump_revision(session, study)
        exp = Experiment(study_id=study.id, exp_id=body.id, role=body.role, initial_state=data["initial_state"],
                         inputs=data["inputs"], constants=data["constants"], t0=body.t0, t_end=body.t_end,
                         t_out=data["t_out"], description=body.description, group_label=body.group,
                         withdrawals=data["withdrawals"])
        store.add_experiment(session, exp, revision)
        jobs.enqueue(session, study.id, revision)
        out = experiment_public(session, exp)
    wake_worker(request, principal.study_id)
    response.headers["Location"] = f"/experiments/{body.id}"
    return out


@router.get("", response_model=ExperimentsPublic, responses=error_responses(401))
def list_experiments(principal: ReadAuth, session: SessionDep) -> ExperimentsPublic:
    exps = list(store.list_experiments(session, principal.study_id))
    return ExperimentsPublic(data=experiments_public(session, exps), count=len(exps))


@router.get("/{experiment_id}", response_model=ExperimentPublic, responses=error_responses(401, 404))
def read_experiment(experiment_id: str, principal: ReadAuth, session: SessionDep) -> ExperimentPublic:
    return experiment_public(session, experiment_or_404(session, principal.study_id, experiment_id))


@router.put("/{experiment_id}", response_model=ExperimentPublic,
            responses=error_responses(400, 401, 403, 404, 409, 413, 422))
def replace_experiment(experiment_id: str, body: ExperimentUpdate, principal: WriteAuth, writer: WriterDep,
                       models: ModelsDep, request: Request) -> ExperimentPublic:
    """Replace an experiment. Once it has measurements, ``initial_state``, ``constants`` and ``t0``
    are fixed and inputs before the latest measurement time cannot change (409 ``immutable_past``)."""
    if body.id is not None and body.id != experiment_id:
        raise InputValidationError("must equal the experiment id in the path", field="id")
    data = _fields(body, experiment_id)
    with write_session(writer) as session:
        study = store.lock_study(session, principal.study_id)
        exp = experiment_or_404(session, study.id, experiment_id)
        n, t_latest, _ = store.experiment_stats(session, [exp.pk])[exp.pk]
        if n:
            for name in ("initial_state", "constants", "t0"):
                if data[name] != getattr(exp, name):
                    raise ImmutablePastError(f"{name} cannot change once the experiment has measurements", field=name)
            check_past_unchanged(exp.inputs, data["inputs"], t_latest, exp.t0)
            check_past_withdrawals(exp.withdrawals or [], data["withdrawals"], t_latest)
        data["withdrawals"] = _withdrawals(validate_experiment(spec_of(session, study), data, models=models))
        validate_group(study.config, data)
        revision = store.bump_revision(session, study)
        inputs_changed = data["inputs"] != exp.inputs
        exp.group_label = data["group"]
        for name in ("role", "initial_state", "inputs", "constants", "t0", "t_end", "t_out", "description",
                     "withdrawals"):
            setattr(exp, name, data[name])
        exp.updated_at = utcnow()
        session.flush()
        if inputs_changed:
            store.add_inputs_version(session, exp, t_latest, revision)
        jobs.enqueue(session, study.id, revision)
        out = experiment_public(session, exp)
    wake_worker(request, principal.study_id)
    return out


@router.get("/{experiment_id}/inputs", response_model=InputsHistoryPublic, responses=error_responses(401, 404))
def read_inputs(experiment_id: str, principal: ReadAuth, session: SessionDep) -> InputsHistoryPublic:
    """Current inputs and every earlier version (with the measurement time that locked the past)."""
    exp = experiment_or_404(session, principal.study_id, experiment_id)
    history = [InputsVersionPublic.model_validate(v) for v in store.inputs_history(session, exp.pk)]
    return InputsHistoryPublic(experiment_id=exp.exp_id, current=exp.inputs, history=history)


@router.put("/{experiment_id}/inputs", response_model=ExperimentPublic,
            responses=error_responses(400, 401, 403, 404, 409, 413, 422))
def update_inputs(experiment_id: str, body: InputsUpdate, principal: WriteAuth, writer: WriterDep,
                  models: ModelsDep, request: Request) -> ExperimentPublic:
    """Change FUTURE inputs (adaptive design). Inputs named in the body are replaced, others kept;
    pieces before the latest measurement time must stay as they are (409 ``immutable_past``)."""
    with write_session(writer) as session:
        study = store.lock_study(session, principal.study_id)
        exp = experiment_or_404(session, study.id, experiment_id)
        _, t_latest, _ = store.experiment_stats(session, [exp.pk])[exp.pk]
        new_inputs = {**exp.inputs, **normalised_inputs(body.model_dump()["inputs"])}
        check_past_unchanged(exp.inputs, new_inputs, t_latest, exp.t0)
        old_withdrawals = exp.withdrawals or []
        withdrawals = old_withdrawals if body.withdrawals is None else body.withdrawals
        check_past_withdrawals(old_withdrawals, withdrawals, t_latest)
        t_end = body.t_end if body.t_end is not None else exp.t_end
        data = {"id": exp.exp_id, "role": exp.role, "initial_state": exp.initial_state, "inputs": new_inputs,
                "constants": exp.constants, "t0": exp.t0, "t_end": t_end, "t_out": exp.t_out,
                "withdrawals": withdrawals}
        withdrawals = _withdrawals(validate_experiment(spec_of(session, study), data, models=models))
        if new_inputs != exp.inputs or t_end != exp.t_end or withdrawals != old_withdrawals:
            revision = store.bump_revision(session, study)
            changed = new_inputs != exp.inputs
            exp.withdrawals = withdrawals
            exp.inputs, exp.t_end, exp.updated_at = new_inputs, t_end, utcnow()
            session.flush()
            if changed:
                store.add_inputs_version(session, exp, t_latest, revision)
            jobs.enqueue(session, study.id, revision)
        out = experiment_public(session, exp)
    wake_worker(request, principal.study_id)
    return out
