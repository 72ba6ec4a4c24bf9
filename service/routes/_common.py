"""Helpers shared by the routers."""

from __future__ import annotations

from typing import Any

from fastapi import Request
from sqlalchemy.orm import Session

from .. import store
from ..errors import NotFoundError
from ..models import Experiment, Study
from ..schemas import ExperimentPublic


def spec_of(session: Session, study: Study) -> dict[str, Any]:
    mv = store.get_model_version(session, study.id, study.model_version)
    assert mv is not None, "every study has its current model version"
    return dict(mv.spec)


def experiment_or_404(session: Session, study_id: str, exp_id: str) -> Experiment:
    exp = store.get_experiment(session, study_id, exp_id)
    if exp is None:
        raise NotFoundError(f"experiment {exp_id!r} not found", field="experiment_id")
    return exp


def experiment_public(session: Session, exp: Experiment) -> ExperimentPublic:
    n, t_latest, version = store.experiment_stats(session, [exp.pk])[exp.pk]
    return _public(exp, n, t_latest, version)


def _public(exp: Experiment, n: int, t_latest: float | None, version: int) -> ExperimentPublic:
    return ExperimentPublic(
        id=exp.exp_id, role=exp.role, initial_state=exp.initial_state, inputs=exp.inputs, constants=exp.constants,
        t0=exp.t0, t_end=exp.t_end, t_out=exp.t_out, description=exp.description, n_measurements=n,
        t_latest=t_latest, inputs_version=version, created_at=exp.created_at, updated_at=exp.updated_at,
    )


def experiments_public(session: Session, exps: list[Experiment]) -> list[ExperimentPublic]:
    stats = store.experiment_stats(session, [e.pk for e in exps])
    return [_public(e, *stats[e.pk]) for e in exps]


def wake_worker(request: Request) -> None:
    worker = getattr(request.app.state, "worker", None)
    if worker is not None:
        worker.wake()
