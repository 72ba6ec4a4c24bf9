"""Helpers shared by the routers."""

from __future__ import annotations

import time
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
        id=exp.exp_id, role=exp.role, group=exp.group_label, initial_state=exp.initial_state, inputs=exp.inputs,
        constants=exp.constants,
        t0=exp.t0, t_end=exp.t_end, t_out=exp.t_out, withdrawals=exp.withdrawals or [], description=exp.description,
        n_measurements=n,
        t_latest=t_latest, inputs_version=version, created_at=exp.created_at, updated_at=exp.updated_at,
    )


def experiments_public(session: Session, exps: list[Experiment]) -> list[ExperimentPublic]:
    stats = store.experiment_stats(session, [e.pk for e in exps])
    return [_public(e, *stats[e.pk]) for e in exps]


def wake_worker(request: Request, study_id: str, kind: str = "reidentify") -> None:
    """After a committed change of ``study_id``: wake the in-process worker lanes that take jobs of
    ``kind`` (one may be queued now) and the long-polls/event streams of that study (see
    :mod:`service.changes`)."""
    for worker in getattr(request.app.state, "workers", ()):
        if worker.kinds is None or kind in worker.kinds:
            worker.wake()
    changes = getattr(request.app.state, "changes", None)
    if changes is not None:
        changes.notify(study_id)


def change_version(request: Request, study_id: str) -> int:
    """The study's change counter: read it *before* reading the store, then pass it to
    :func:`wait_for_change`."""
    return int(request.app.state.changes.version(study_id))


async def wait_for_change(request: Request, study_id: str, since: int, deadline: float) -> None:
    """Sleep until the study changes (in-process notification, or PostgreSQL NOTIFY from another
    process), the poll interval passes (the fallback for changes made elsewhere on SQLite), or
    ``deadline`` (``time.monotonic()``) is reached."""
    settings = request.app.state.settings
    timeout = min(settings.long_poll_interval_seconds, max(deadline - time.monotonic(), 0.0))
    await request.app.state.changes.wait(study_id, since, timeout)
