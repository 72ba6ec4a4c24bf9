"""``/study`` (the caller's study) and ``/keys`` (admin: issue keys for this study)."""

from __future__ import annotations

from fastapi import APIRouter, status

from .. import store
from ..db import write_session
from ..deps import AdminAuth, ReadAuth, SessionDep, WriterDep
from ..errors import error_responses
from ..schemas import ApiKeyCreate, ApiKeyPublic, StudyPublic

router = APIRouter(tags=["study"], responses=error_responses(422))


@router.get("/study", response_model=StudyPublic, responses=error_responses(401))
def read_study(principal: ReadAuth, session: SessionDep) -> StudyPublic:
    """The study this key belongs to: name, data revision, model version, configuration."""
    study = store.get_study(session, principal.study_id)
    assert study is not None
    return StudyPublic(id=study.id, name=study.name, revision=study.revision, model_version=study.model_version,
                       created_at=study.created_at, role=principal.role, config=study.config)


@router.post("/keys", status_code=status.HTTP_201_CREATED, response_model=ApiKeyPublic,
             responses=error_responses(400, 401, 403, 422))
def create_key(body: ApiKeyCreate, principal: AdminAuth, writer: WriterDep) -> ApiKeyPublic:
    """Issue a key for this study (admin only). The secret is returned once and never stored."""
    with write_session(writer) as session:
        key, secret = store.create_key(session, principal.study_id, body.role, body.label)
        return ApiKeyPublic(id=key.id, study_id=key.study_id, role=key.role, label=key.label, secret=secret)
