"""``/model``: the study's current model spec, its versions with their error history, adding an
effect (a new version) and going back to an earlier version; the model format (``/model/schema``)."""

from __future__ import annotations

import json
import math
from typing import Annotated, Any

from fastapi import APIRouter, Path, Request, Response, status
from sqlalchemy.orm import Session

from igbt_core.discovery import EFFECTS, apply_request
from igbt_core.estimation.metrics import nrmse_mean
from igbt_core.models import ModelSpec, SpecError
from igbt_core.models.schema import model_json_schema

from .. import jobs, store
from ..db import read_session, write_session
from ..deps import ReadAuth, SessionDep, SettingsDep, WriteAuth, WriterDep
from ..errors import ConflictError, InputValidationError, NotFoundError, error_responses, from_core_error
from ..models import ModelVersion, Study
from ..schemas import (
    EffectRequest,
    ModelChangePublic,
    ModelPublic,
    ModelVersionPublic,
    ModelVersionsPublic,
    VersionError,
    VersionParameter,
)
from ..validation import validate_experiment
from ._common import wake_worker

router = APIRouter(prefix="/model", tags=["model"], responses=error_responses(422))

VersionPath = Annotated[int, Path(ge=1, le=2**31 - 1, description="model version number")]


def _public(mv: ModelVersion) -> ModelPublic:
    return ModelPublic(version=mv.version, content_hash=mv.content_hash, parent_version=mv.parent_version,
                       note=mv.note, created_at=mv.created_at, spec=mv.spec)


def _change(mv: ModelVersion, revision: int) -> ModelChangePublic:
    return ModelChangePublic(**_public(mv).model_dump(), data_revision=revision)


@router.get("", response_model=ModelPublic, responses=error_responses(401))
def read_model(principal: ReadAuth, session: SessionDep) -> ModelPublic:
    """The current model version with its spec (ModelSpec JSON)."""
    study = store.get_study(session, principal.study_id)
    assert study is not None
    mv = store.get_model_version(session, study.id, study.model_version)
    assert mv is not None
    return _public(mv)


_SCHEMA = model_json_schema()


@router.get("/schema", response_model=None, responses={200: {
    "description": "The JSON Schema (draft 2020-12) of the model format (ModelSpec), the one in this example",
    "content": {"application/json": {"schema": {"type": "object", "title": "JSON Schema of ModelSpec"},
                                     "example": _SCHEMA}}}})
def read_model_schema() -> dict[str, Any]:
    """The JSON Schema of a model (the ``spec`` of ``GET /model``, ``config.model`` of a study):
    every field with its meaning, units and allowed values (``scale``: ``log10``), the name rules
    and the comment convention (keys beginning with ``_`` are ignored). Public like this OpenAPI
    document (the same for every study, no study data); docs/models.md explains it with examples."""
    return model_json_schema()


@router.get("/versions", response_model=ModelVersionsPublic, responses=error_responses(401))
def list_versions(principal: ReadAuth, session: SessionDep) -> ModelVersionsPublic:
    """Every model version with its error history (per estimated data revision: Φ, AIC, BIC, NRMSE
    per experiment and output) and the latest ok estimate's parameter values — so the fall of the
    error after adding an effect is visible."""
    study = store.get_study(session, principal.study_id)
    assert study is not None
    history = store.error_history(session, study.id)
    data = []
    for mv in store.list_model_versions(session, study.id):
        spec = mv.spec if isinstance(mv.spec, dict) else {}
        p = len(spec.get("parameters") or []) or None
        errors = [_error(revision, st, fields, p) for revision, st, fields in history.get(mv.version, [])]
        latest = store.latest_ok_parameters(session, study.id, mv.version)
        params: dict[str, VersionParameter] = {}
        if latest is not None and isinstance(latest[1], dict):
            for name, est in latest[1].items():
                if isinstance(est, dict):
                    ci = est.get("ci95")
                    params[str(name)] = VersionParameter(
                        value=_num(est.get("value")),
                        ci95=[_num(v) for v in ci] if isinstance(ci, list) else None)
        data.append(ModelVersionPublic(
            version=mv.version, content_hash=mv.content_hash, parent_version=mv.parent_version, note=mv.note,
            created_at=mv.created_at, current=mv.version == study.model_version,
            effects=[str(e) for e in spec.get("effects") or []], n_parameters=p, errors=errors,
            estimate_revision=latest[0] if latest else None, parameters=params))
    return ModelVersionsPublic(data=data, count=len(data))


@router.get("/versions/{version}", response_model=ModelPublic, responses=error_responses(401, 404))
def read_version(version: VersionPath, principal: ReadAuth, session: SessionDep) -> ModelPublic:
    """One model version with its spec."""
    mv = store.get_model_version(session, principal.study_id, version)
    if mv is None:
        raise NotFoundError(f"model version {version} not found", field="version")
    return _public(mv)


def _error(revision: int, st: str, fields: dict[str, Any], p: int | None) -> VersionError:
    phi, m = _num(fields.get("objective")), fields.get("n_measurements")
    m = int(m) if isinstance(m, int | float) and not isinstance(m, bool) and m > 0 else None
    nrmse_raw = fields.get("nrmse")
    nrmse = ({str(e): {str(o): _num(v) for o, v in row.items()} for e, row in nrmse_raw.items()
              if isinstance(row, dict)} if isinstance(nrmse_raw, dict) else {})
    mean = _num(fields.get("nrmse_mean"))  # an estimate stored before it was served: the core's mean of its table
    return VersionError(
        revision=revision, status=st, objective=phi, nrmse_total=_num(fields.get("nrmse_total")),
        nrmse_mean=mean if mean is not None or fields.get("nrmse_total") is None else nrmse_mean(nrmse), nrmse=nrmse,
        aic=phi + 2 * p if phi is not None and p is not None else None,
        bic=phi + p * math.log(m) if phi is not None and p is not None and m is not None else None,
        n_parameters=p, n_measurements=m)


def _num(x: object) -> float | None:
    if isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x):
        return float(x)
    return None


# ------------------------------------------------------------------------------------- changes
def _note(spec: ModelSpec, body: dict[str, Any]) -> str:
    label = spec.effects[-1] if spec.effects else "changed"
    effect = EFFECTS.get(str(body.get("effect"))) if "custom" not in body else None
    return f"{label}: {effect.title}" if effect is not None else label


def _make_current(session: Session, study: Study, version: int) -> int:
    """Make ``version`` current: data revision +1 and a refit queued (a new model version is
    screened afresh: its online state starts empty)."""
    study.model_version = version
    revision = store.bump_revision(session, study)
    jobs.enqueue(session, study.id, revision)
    return revision


@router.post("/effects", status_code=status.HTTP_201_CREATED, response_model=ModelChangePublic,
             responses=error_responses(400, 401, 403, 409, 413, 422))
def add_effect(body: EffectRequest, principal: WriteAuth, writer: WriterDep, settings: SettingsDep,
               request: Request, response: Response) -> ModelChangePublic:
    """Add a physical effect of the library (``{"effect": "haldane", "target": "r_X", "options"?}``)
    or a custom term (``{"custom": {"target", "expression", "parameters"?, "mode"?}}``) to the
    current model: a new model version (parent: the current one) that becomes current; the data
    revision is incremented and a re-identification (re-screening, refit) is queued. Errors name
    the field (``effect``, ``target``, ``options.substrate``, ``custom.expression``, …) and change
    nothing."""
    req = body.model_dump(exclude_unset=True)
    if body.custom is not None:
        req["custom"] = body.custom.model_dump(exclude_unset=True, exclude_none=True)
    for _ in range(3):  # the spec is transformed outside the study lock; retried if the model changed meanwhile
        with read_session(request.app.state.read_sessions) as session:
            study = store.get_study(session, principal.study_id)
            assert study is not None
            base_version = study.model_version
            mv = store.get_model_version(session, study.id, base_version)
            assert mv is not None
            base_json = dict(mv.spec)
        try:
            new_spec = apply_request(ModelSpec.from_json(base_json), req)
        except SpecError as exc:
            raise from_core_error(exc) from None
        new_json = new_spec.to_json()
        if len(json.dumps(new_json).encode()) > settings.max_spec_bytes:
            raise InputValidationError(f"the new spec is larger than {settings.max_spec_bytes} bytes", field="body")
        request.app.state.models.get(new_json)  # parse and build the symbolic system outside the lock (cached)
        with write_session(writer) as session:
            study = store.lock_study(session, principal.study_id)
            if study.model_version != base_version:
                continue
            for exp in store.list_experiments(session, study.id):
                data = {"id": exp.exp_id, "role": exp.role, "initial_state": exp.initial_state, "inputs": exp.inputs,
                        "constants": exp.constants, "t0": exp.t0, "t_end": exp.t_end, "t_out": exp.t_out,
                        "withdrawals": exp.withdrawals or []}
                try:
                    validate_experiment(new_json, data, models=request.app.state.models)
                except InputValidationError as exc:
                    raise InputValidationError(f"experiment {exp.exp_id!r} does not fit the new model: {exc.message}",
                                               field=f"experiments.{exp.exp_id}.{exc.field}") from None
            new = store.add_model_version(session, study, new_json, new_spec.content_hash(), _note(new_spec, req))
            revision = _make_current(session, study, new.version)
            out = _change(new, revision)
        wake_worker(request, principal.study_id)
        response.headers["Location"] = f"/model/versions/{out.version}"
        return out
    raise ConflictError("the model changed while the effect was being applied; retry", field="model")


@router.post("/versions/{version}/activate", response_model=ModelChangePublic,
             responses=error_responses(401, 403, 404))
def activate_version(version: VersionPath, principal: WriteAuth, writer: WriterDep,
                     request: Request) -> ModelChangePublic:
    """Make an earlier (or later) version current again: the data revision is incremented and a
    refit is queued. Activating the current version changes nothing."""
    with write_session(writer) as session:
        study = store.lock_study(session, principal.study_id)
        mv = store.get_model_version(session, study.id, version)
        if mv is None:
            raise NotFoundError(f"model version {version} not found", field="version")
        if study.model_version == version:
            return _change(mv, study.revision)
        out = _change(mv, _make_current(session, study, version))
    wake_worker(request, principal.study_id)
    return out
