"""``/study`` (the caller's study) and ``/keys`` (admin: issue and revoke keys of this study)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, status
from pydantic import BaseModel, ConfigDict, Field

from .. import store
from ..admin import revoke_key_in
from ..compute import INITIAL_MODEL_VERSION, public_config
from ..db import write_session
from ..deps import AdminAuth, ReadAuth, SessionDep, WriterDep
from ..errors import error_responses
from ..schemas import ApiKeyCreate, ApiKeyPublic, StudyPublic, UtcDatetime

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


class ApiKeyRevoked(BaseModel):
    """A revoked key as the key table keeps it (nothing is deleted)."""

    model_config = ConfigDict(from_attributes=True, json_schema_extra={"examples": [{
        "id": "k_3f2a9c1b7d4e", "study_id": "st_8c1d2e3f4a5b", "role": "write", "label": "lab PC",
        "created_at": "2024-06-01T08:00:00Z", "revoked_at": "2024-06-02T09:30:00Z", "revoked_by": "k_0a1b2c3d4e5f"}]})

    id: str
    study_id: str
    role: str
    label: str
    created_at: UtcDatetime
    revoked_at: UtcDatetime
    revoked_by: str | None = Field(description="the admin key that revoked it ('cli': igbt admin revoke-key)")


@router.delete("/keys/{key_id}", response_model=ApiKeyRevoked, responses=error_responses(401, 403, 404, 422))
def revoke_key(key_id: Annotated[str, Path(max_length=64)], principal: AdminAuth,
               writer: WriterDep) -> ApiKeyRevoked:
    """Revoke a key of this study (admin only): from the next request on it answers 401. The key
    is not deleted: it stays with when and by which key it was revoked; revoking it again answers
    the same. An admin may revoke its own key."""
    with write_session(writer) as session:
        key = revoke_key_in(session, key_id, principal.key_id or "no-auth", principal.study_id)
        return ApiKeyRevoked.model_validate(key)
