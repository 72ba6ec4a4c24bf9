"""``Annotated`` dependencies: settings, sessions, what the app owns (predictor, group committer,
cache of parsed specs), the caller's study and role."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request, Security
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session, sessionmaker

from . import store
from .db import read_session
from .errors import ForbiddenError, UnauthorizedError
from .executor import ComputeExecutor
from .ingest import GroupCommitter
from .metrics import Metrics
from .settings import Settings
from .validation import ModelCache

__all__ = [
    "AdminAuth", "CommitterDep", "MetricsDep", "ModelsDep", "Principal", "PredictorDep", "ReadAuth", "SessionDep",
    "SettingsDep", "WriteAuth", "WriterDep",
]


def get_settings(request: Request) -> Settings:
    return request.app.state.settings  # type: ignore[no-any-return]


def get_session(request: Request) -> Iterator[Session]:
    with read_session(request.app.state.read_sessions) as session:
        yield session


def get_writer(request: Request) -> sessionmaker[Session]:
    return request.app.state.write_sessions  # type: ignore[no-any-return]


def get_metrics(request: Request) -> Metrics:
    return request.app.state.metrics  # type: ignore[no-any-return]


def get_predictor(request: Request) -> ComputeExecutor:
    return request.app.state.predictor  # type: ignore[no-any-return]


def get_committer(request: Request) -> GroupCommitter:
    return request.app.state.committer  # type: ignore[no-any-return]


def get_models(request: Request) -> ModelCache:
    return request.app.state.models  # type: ignore[no-any-return]


SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
WriterDep = Annotated[sessionmaker[Session], Depends(get_writer)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]
PredictorDep = Annotated[ComputeExecutor, Depends(get_predictor)]
CommitterDep = Annotated[GroupCommitter, Depends(get_committer)]
ModelsDep = Annotated[ModelCache, Depends(get_models)]


@dataclass(frozen=True)
class Principal:
    """Who is calling: the one study their key is bound to and its role."""

    study_id: str
    role: str
    key_id: str | None


_bearer = HTTPBearer(auto_error=False, description="`Authorization: Bearer <key>`")
_api_key = APIKeyHeader(name="X-API-Key", auto_error=False, description="`X-API-Key: <key>`")


def _principal(request: Request,
               bearer: Annotated[HTTPAuthorizationCredentials | None, Security(_bearer)],
               api_key: Annotated[str | None, Security(_api_key)]) -> Principal:
    settings: Settings = request.app.state.settings
    if settings.no_auth:
        return Principal(request.app.state.default_study_id, "admin", None)
    secret = bearer.credentials if bearer else api_key
    challenge = {"WWW-Authenticate": "Bearer"}
    if not secret:
        raise UnauthorizedError("missing API key: send 'Authorization: Bearer <key>' or 'X-API-Key: <key>'",
                           headers=challenge)
    with read_session(request.app.state.read_sessions) as session:
        key = store.find_key(session, secret.strip())
        if key is None:
            raise UnauthorizedError("invalid or revoked API key", headers=challenge)
        return Principal(key.study_id, key.role, key.id)


def require(role: str):  # type: ignore[no-untyped-def]
    def _dep(principal: Annotated[Principal, Depends(_principal)]) -> Principal:
        if store.ROLES[principal.role] < store.ROLES[role]:
            raise ForbiddenError(f"this route needs role {role!r}; the key has {principal.role!r}")
        return principal

    return _dep


ReadAuth = Annotated[Principal, Depends(require("read"))]
WriteAuth = Annotated[Principal, Depends(require("write"))]
AdminAuth = Annotated[Principal, Depends(require("admin"))]
