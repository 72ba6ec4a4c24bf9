"""``/study`` (the caller's study) and ``/keys`` (admin: issue keys for this study)."""

from __future__ import annotations

from fastapi import APIRouter, status

from .. import store
from ..compute import INITIAL_MODEL_VERSION, public_config
from ..db import write_session
from ..deps import AdminAuth, ReadAuth, SessionDep, WriterDep
from ..errors import error_responses
from ..schemas import ApiKeyCreate, ApiKeyPublic, StudyPublic

router = APIRouter(tags=["study"], responses=error_responses(422))


@router.get("/study", response_model=StudyPublic, responses=error_responses(401))
def read_study(principal: ReadAuth, session: SessionDep) -> StudyPublic:
    """The study this key belongs to: name, data revision, model version, configuration (as the
    study was created: its settings and the model of version 1; the current model is ``GET /model``)."""
    study = store.get_study(session, principal.study_id)
    assert study is not None
    initial = store.get_model_version(session, study.id, INITIAL_MODEL_VERSION)
    assert initial is not None, "every study has its first model version"
    return StudyPublic(id=study.id, name=study.name, revision=study.revision, model_version=study.model_version,
                       created_at=study.created_at, role=principal.role,
                       config=public_config(study.config, initial.spec))


@router.post("/keys", status_code=status.HTTP_201_CREATED, response_model=ApiKeyPublic,
             responses=error_responses(400, 401, 403, 422))
def create_key(body: ApiKeyCreate, principal: AdminAuth, writer: WriterDep) -> ApiKeyPublic:
    """Issue a key for this study (admin only). The secret is returned once and never stored."""
    with write_session(writer) as session:
        key, secret = store.create_key(session, principal.study_id, body.role, body.label)
        return ApiKeyPublic(id=key.id, study_id=key.study_id, role=key.role, label=key.label, secret=secret)
