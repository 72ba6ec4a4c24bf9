"""``/model``: the study's current model spec and its versions with their error history."""

from __future__ import annotations

from fastapi import APIRouter

from .. import store
from ..deps import ReadAuth, SessionDep
from ..errors import error_responses
from ..schemas import ModelPublic, ModelVersionPublic, ModelVersionsPublic, VersionError

router = APIRouter(prefix="/model", tags=["model"], responses=error_responses(422))


@router.get("", response_model=ModelPublic, responses=error_responses(401))
def read_model(principal: ReadAuth, session: SessionDep) -> ModelPublic:
    study = store.get_study(session, principal.study_id)
    assert study is not None
    mv = store.get_model_version(session, study.id, study.model_version)
    assert mv is not None
    return ModelPublic(version=mv.version, content_hash=mv.content_hash, parent_version=mv.parent_version,
                       note=mv.note, created_at=mv.created_at, spec=mv.spec)


@router.get("/versions", response_model=ModelVersionsPublic, responses=error_responses(401))
def list_versions(principal: ReadAuth, session: SessionDep) -> ModelVersionsPublic:
    """Every model version, each with its error history (objective, NRMSE per data revision)."""
    study = store.get_study(session, principal.study_id)
    assert study is not None
    history = store.estimates_by_version(session, study.id)
    data = []
    for mv in store.list_model_versions(session, study.id):
        errors = []
        for revision, status, body in history.get(mv.version, []):
            body = body if isinstance(body, dict) else {}
            errors.append(VersionError(revision=revision, status=status, objective=_num(body.get("objective")),
                                       nrmse_total=_num(body.get("nrmse_total"))))
        data.append(ModelVersionPublic(version=mv.version, content_hash=mv.content_hash,
                                       parent_version=mv.parent_version, note=mv.note, created_at=mv.created_at,
                                       current=mv.version == study.model_version, errors=errors))
    return ModelVersionsPublic(data=data, count=len(data))


def _num(x: object) -> float | None:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) else None
