"""``/design``: the next experiment for parameter precision or model discrimination.

``POST /design`` checks the request cheaply and queues a ``design`` job (202); the worker's
compute process optimises it (:func:`service.designs.compute_design`), never the request.
``GET /design/{id}?wait=S`` long-polls until it is done or failed; ``POST /design/{id}/apply``
creates the proposed experiment, or replaces only the FUTURE inputs of the redesigned one.
"""

from __future__ import annotations

import secrets
import time
from typing import Annotated, Any

from fastapi import APIRouter, Path, Query, Request, status
from fastapi.concurrency import run_in_threadpool
from sqlalchemy.orm import Session

from igbt_core.design import DesignError
from igbt_core.discovery import apply_effect
from igbt_core.errors import IgbtError
from igbt_core.models import ModelSpec

from .. import designs, jobs, store
from ..db import read_session, write_session
from ..deps import ModelsDep, ReadAuth, SessionDep, SettingsDep, WriteAuth, WriterDep
from ..design_schemas import DesignCreate, DesignPublic, DesignsPublic, parse_rivals, space_options
from ..errors import AlreadyExistsError, ConflictError, NoEstimateError, NotFoundError, error_responses, from_core_error
from ..models import DesignRow, Experiment, Study, utcnow
from ..validation import check_past_unchanged, validate_experiment
from ._common import change_version, experiment_public, spec_of, wait_for_change, wake_worker

router = APIRouter(prefix="/design", tags=["design"], responses=error_responses(422))
DesignId = Annotated[int, Path(ge=1, le=2**31 - 1, description="the design's id")]


def public(row: DesignRow) -> DesignPublic:
    return DesignPublic(id=row.pk, status=row.status, objective=str(row.request.get("objective", "precision")),
                        model_version=row.model_version, revision=row.revision, request=dict(row.request),
                        result=row.body, error=row.error, seed=row.seed, seconds=row.seconds,
                        applied_to=row.applied_to, created_at=row.created_at, finished_at=row.finished_at)


# --------------------------------------------------------------------------- cheap request checks
def _check(session: Session, study: Study, req: DesignCreate) -> int:
    """Raise a 4xx naming the field for what can be seen without the numerics; returns the
    revision of the ok estimate the design will use."""
    from ..worker import _measurements, core_experiment

    spec = ModelSpec.from_json(spec_of(session, study))
    est = store.latest_estimate(session, study.id, study.model_version, ok_only=True)
    if est is None:
        raise NoEstimateError(f"no ok estimate of model version {study.model_version} yet: a design starts from one")
    unknown = [p for p in req.parameters if p not in spec.parameter_names]
    if unknown:
        raise DesignError(f"the model has no parameter {unknown[0]!r}", field="parameters")
    if req.criterion == "Ds" and req.objective == "precision" and not req.parameters:
        raise DesignError("Ds needs the parameters of interest", field="parameters")
    for name, (lo, hi) in {**req.initial_state, **req.inputs}.items():
        where = "inputs" if name in req.inputs else "initial_state"
        if lo > hi or lo < 0:
            raise DesignError(f"expected 0 ≤ lower ≤ upper, got [{lo:g}, {hi:g}]", field=f"{where}.{name}")
    for name in req.inputs:
        if name not in spec.inputs:
            raise DesignError(f"the model has no input {name!r}", field=f"inputs.{name}")
    exps = [core_experiment(e) for e in store.list_experiments(session, study.id)]
    if req.experiment_id is not None:
        _check_redesign(session, study, req)
    elif req.id is not None and any(e.id == req.id for e in exps):
        raise AlreadyExistsError(f"experiment {req.id!r} exists", field="id")
    ref = next((e for e in exps if e.id == req.experiment_id), None) if req.experiment_id else None
    for name in req.initial_state:
        known = (ref or (exps[-1] if exps else None))
        if known is not None and name not in known.initial_state:
            raise DesignError(f"{name!r} is not in the experiment body's initial_state", field=f"initial_state.{name}")
    meas = _measurements(store.study_measurements(session, study.id))
    space, constraints, _ = designs.design_space(spec, exps, meas, space_options(req.model_dump(), 0))
    space.check(spec)
    constraints.check(spec, space)
    if req.objective == "discrimination":
        _check_rivals(session, study, spec, req, est.revision)
    return est.revision


def _check_redesign(session: Session, study: Study, req: DesignCreate) -> None:
    exp = store.get_experiment(session, study.id, str(req.experiment_id))
    if exp is None:
        raise NotFoundError(f"experiment {req.experiment_id!r} not found", field="experiment_id")
    _, t_latest, _ = store.experiment_stats(session, [exp.pk])[exp.pk]
    t_end = req.t_end if req.t_end is not None else exp.t_end
    if t_latest is not None and t_end <= t_latest:
        raise DesignError(f"the horizon {t_end:g} is not after the latest measurement at t={t_latest:g}",
                          field="t_end")


def _check_rivals(session: Session, study: Study, spec: ModelSpec, req: DesignCreate, revision: int) -> None:
    diag = store.get_diagnostics(session, study.id, study.model_version, revision)
    fitted = {(c["effect"], c["target"]) for c in (diag.body.get("candidates", []) if diag is not None
                                                    and isinstance(diag.body, dict) else [])}
    for i, (effect, target) in enumerate(parse_rivals(req.rivals)):
        if effect == "current":
            continue
        if not target:
            raise DesignError(f"expected EFFECT:TARGET or 'current', got {req.rivals[i]!r}", field=f"rivals[{i}]")
        try:
            apply_effect(spec, effect, target)
        except IgbtError as exc:
            raise DesignError(exc.message, field=f"rivals[{i}]") from None
        if (effect, target) not in fitted:
            raise DesignError(f"{effect}:{target} is not a fitted candidate of the diagnosis of revision {revision} "
                              "(GET /diagnostics first)", field=f"rivals[{i}]")
    if not req.rivals and not fitted:
        raise ConflictError("no diagnosis with candidates yet: GET /diagnostics first, or name rivals",
                            field="rivals")


# --------------------------------------------------------------------------------------- routes
@router.post("", status_code=status.HTTP_202_ACCEPTED, response_model=DesignPublic,
             responses=error_responses(400, 401, 403, 404, 409, 413, 422))
def propose(body: DesignCreate, principal: WriteAuth, writer: WriterDep, request: Request) -> DesignPublic:
    """Queue a design (202 ``{"id", "status", …}``); ``GET /design/{id}?wait=S`` for the answer."""
    with write_session(writer) as session:
        study = store.lock_study(session, principal.study_id)
        try:
            revision = _check(session, study, body)
        except IgbtError as exc:
            raise from_core_error(exc) from None
        seed = body.seed if body.seed is not None else secrets.randbelow(2**31 - 1)
        row = designs.add_design(session, study.id, study.model_version, revision, body.model_dump(), seed)
        jobs.enqueue(session, study.id, row.pk, kind=jobs.DESIGN)
        out = public(row)
    wake_worker(request, principal.study_id, kind=jobs.DESIGN)
    return out


@router.get("", response_model=DesignsPublic, responses=error_responses(401))
def list_all(principal: ReadAuth, session: SessionDep) -> DesignsPublic:
    rows = designs.list_designs(session, principal.study_id)
    return DesignsPublic(data=[public(r) for r in rows], count=len(rows))


def _load(request: Request, study_id: str, pk: int) -> DesignPublic:
    with read_session(request.app.state.read_sessions) as session:
        row = designs.get_design(session, study_id, pk)
        if row is None:
            raise NotFoundError(f"design {pk} not found", field="design_id")
        return public(row)


@router.get("/{design_id}", response_model=DesignPublic, responses=error_responses(401, 404))
async def read(design_id: DesignId, request: Request, principal: ReadAuth, settings: SettingsDep,
               wait: Annotated[float, Query(ge=0, le=3600, allow_inf_nan=False,
                                            description="seconds to long-poll (capped)")] = 0.0) -> DesignPublic:
    """The design; with ``wait=S`` long-polls up to S seconds (capped) until it is done or failed."""
    deadline = time.monotonic() + min(wait, settings.long_poll_max_seconds)
    while True:
        since = change_version(request, principal.study_id)
        out = await run_in_threadpool(_load, request, principal.study_id, design_id)
        if out.status in ("done", "failed") or time.monotonic() >= deadline or await request.is_disconnected():
            return out
        await wait_for_change(request, principal.study_id, since, deadline)


@router.post("/{design_id}/apply", response_model=DesignPublic,
             responses=error_responses(400, 401, 403, 404, 409, 422))
def apply(design_id: DesignId, principal: WriteAuth, writer: WriterDep, models: ModelsDep,
          request: Request) -> DesignPublic:
    """Create the proposed experiment, or for a redesign replace only the FUTURE inputs of the
    running experiment (the past stays as measured: 409 ``immutable_past`` otherwise). Applying
    twice is a 409."""
    with write_session(writer) as session:
        study = store.lock_study(session, principal.study_id)
        row = designs.get_design(session, study.id, design_id)
        if row is None:
            raise NotFoundError(f"design {design_id} not found", field="design_id")
        if row.applied_to is not None:
            raise AlreadyExistsError(f"design {design_id} was applied to experiment {row.applied_to!r}",
                                     field="design_id")
        if row.status != "done" or not row.body:
            raise ConflictError(f"design {design_id} is {row.status}, not done", field="status")
        design = dict(row.body["design"])
        if row.request.get("experiment_id"):
            exp = _apply_future(session, study, str(row.request["experiment_id"]), design, models)
        else:
            exp = _apply_new(session, study, design, models)
        row.applied_to = exp.exp_id
        session.flush()
        jobs.enqueue(session, study.id, study.revision)
        out = public(row)
        experiment_public(session, exp)
    wake_worker(request, principal.study_id)
    return out


def _t_out(design: dict[str, Any]) -> list[float]:
    return sorted({float(t) for ts in (design.get("t_samples") or {}).values() for t in ts})


def _apply_new(session: Session, study: Study, design: dict[str, Any], models: Any) -> Experiment:
    if store.get_experiment(session, study.id, design["id"]) is not None:
        raise AlreadyExistsError(f"experiment {design['id']!r} exists", field="id")
    data = {"id": design["id"], "role": design.get("role", "fit"), "initial_state": design["initial_state"],
            "inputs": design["inputs"], "constants": design.get("constants", {}), "t0": design.get("t0", 0.0),
            "t_end": design["t_end"], "t_out": _t_out(design)}
    try:
        validate_experiment(spec_of(session, study), data, models=models)
    except IgbtError as exc:
        raise from_core_error(exc, "design") from None
    revision = store.bump_revision(session, study)
    exp = Experiment(study_id=study.id, exp_id=data["id"], role=data["role"], initial_state=data["initial_state"],
                     inputs=data["inputs"], constants=data["constants"], t0=data["t0"], t_end=data["t_end"],
                     t_out=data["t_out"], description="proposed by POST /design")
    store.add_experiment(session, exp, revision)
    return exp


def future_inputs(old: dict[str, list[list[float]]], new: dict[str, list[list[float]]],
                  t_lock: float | None) -> dict[str, list[list[float]]]:
    """``old`` up to ``t_lock`` (the latest measurement), ``new`` after it (pieces clipped)."""
    if t_lock is None:
        return {k: [list(p) for p in v] for k, v in new.items()}
    out: dict[str, list[list[float]]] = {}
    for name in sorted(set(old) | set(new)):
        past = [[a, min(b, t_lock), v] for a, b, v in old.get(name, []) if a < t_lock]
        future = [[max(a, t_lock), b, v] for a, b, v in new.get(name, []) if b > t_lock]
        out[name] = [p for p in past + future if p[1] > p[0]]
    return out


def _apply_future(session: Session, study: Study, exp_id: str, design: dict[str, Any], models: Any) -> Experiment:
    """The logic of ``PUT /experiments/{id}/inputs``: the design's inputs after the latest measurement."""
    exp = store.get_experiment(session, study.id, exp_id)
    if exp is None:
        raise NotFoundError(f"experiment {exp_id!r} not found", field="experiment_id")
    _, t_latest, _ = store.experiment_stats(session, [exp.pk])[exp.pk]
    t_end = float(design["t_end"])
    if t_latest is not None and t_end <= t_latest:
        raise ConflictError(f"the design's horizon {t_end:g} is no longer after the latest measurement "
                            f"t={t_latest:g}", field="t_end")
    new_inputs = future_inputs(exp.inputs, design["inputs"], t_latest)
    check_past_unchanged(exp.inputs, new_inputs, t_latest, exp.t0)
    data = {"id": exp.exp_id, "role": exp.role, "initial_state": exp.initial_state, "inputs": new_inputs,
            "constants": exp.constants, "t0": exp.t0, "t_end": t_end, "t_out": exp.t_out,
            "withdrawals": exp.withdrawals or []}
    validate_experiment(spec_of(session, study), data, models=models)
    revision = store.bump_revision(session, study)
    exp.inputs, exp.t_end, exp.updated_at = new_inputs, t_end, utcnow()
    session.flush()
    store.add_inputs_version(session, exp, t_latest, revision)
    return exp
