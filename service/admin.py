"""Administration used by the CLI (``igbt admin create-study / create-key / revoke-key``), the
``DELETE /keys/{id}`` route and no-auth mode."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from igbt_core.errors import IgbtError

from . import store
from .db import make_engine, make_sessionmaker, run_migrations, write_session
from .errors import AlreadyExistsError, InputValidationError, NotFoundError, field_path, from_core_error
from .models import ApiKey, utcnow
from .settings import Settings

if TYPE_CHECKING:  # the model code (sympy) loads only where a study is made: create-key stays light
    from igbt_core.estimation.config import StudyConfig

__all__ = ["create_key", "create_study", "ensure_study", "resolve_config", "revoke_key", "revoke_key_in"]

log = logging.getLogger("igbt.service")


def resolve_config(settings: Settings, config: StudyConfig | Mapping[str, Any] | None) -> StudyConfig:
    """A ``StudyConfig`` from ``None`` (the default), a ``StudyConfig``, or a mapping in the
    service's study-config format (``schemas.StudyConfigIn``). Raises ``InputValidationError``."""
    from igbt_core.estimation.config import StudyConfig

    from .compute import build_config, default_config
    if config is None:
        return default_config()
    if isinstance(config, StudyConfig):
        return config
    try:
        return build_config(config, max_spec_bytes=settings.max_spec_bytes,
                            max_screening_budget=settings.max_screening_budget)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise InputValidationError(str(first["msg"]), field=field_path(first["loc"])) from None
    except IgbtError as exc:
        raise from_core_error(exc) from None


def _insert_study(session: Session, name: str, config: StudyConfig) -> str:
    """The study row (its config without the model) and model version 1 (the model)."""
    from .compute import stored_config

    if store.get_study_by_name(session, name) is not None:
        raise AlreadyExistsError(f"a study named {name!r} exists", field="name")
    spec = config.model
    study = store.create_study(session, name, stored_config(config), spec.to_json(), spec.content_hash())
    return study.id


def ensure_study(writer: sessionmaker[Session], name: str, config: StudyConfig) -> str:
    """The id of the study ``name``, creating it with ``config`` if it does not exist."""
    with write_session(writer) as session:
        existing = store.get_study_by_name(session, name)
        if existing is not None:
            return existing.id
        return _insert_study(session, name, config)


def _engine(settings: Settings) -> Engine:
    engine = make_engine(settings.database_url)
    if settings.run_migrations:
        run_migrations(engine)
    return engine


def create_study(settings: Settings, name: str, config: StudyConfig | Mapping[str, Any] | None = None) -> str:
    """Create a study; returns its id. ``config``: see :func:`resolve_config`."""
    if not name or len(name) > 200:
        raise InputValidationError("must be 1 to 200 characters", field="name")
    cfg = resolve_config(settings, config)
    engine = _engine(settings)
    try:
        with write_session(make_sessionmaker(engine)[1]) as session:
            return _insert_study(session, name, cfg)
    finally:
        engine.dispose()


def create_key(settings: Settings, study_id: str, role: str, label: str = "") -> str:
    """A new API key for ``study_id`` with ``role`` (read | write | admin); returns the secret,
    which is shown only here (the database keeps its SHA-256)."""
    if role not in store.ROLES:
        raise InputValidationError(f"must be one of {', '.join(store.ROLES)}", field="role")
    engine = _engine(settings)
    try:
        with write_session(make_sessionmaker(engine)[1]) as session:
            if store.get_study(session, study_id) is None:
                raise NotFoundError(f"study {study_id!r} not found", field="study_id")
            _, secret = store.create_key(session, study_id, role, label)
            return secret
    finally:
        engine.dispose()


def revoke_key_in(session: Session, key_id: str, by: str, study_id: str | None = None) -> ApiKey:
    """Revoke the key ``key_id`` (of ``study_id`` when given: a key of another study is not found):
    it answers 401 from the next request on. The row stays, with ``revoked_at`` and ``revoked_by``;
    revoking a revoked key changes nothing. Raises ``NotFoundError`` (field ``key_id``)."""
    key = session.get(ApiKey, key_id, with_for_update=True)
    if key is None or (study_id is not None and key.study_id != study_id):
        raise NotFoundError(f"key {key_id!r} not found", field="key_id")
    if key.revoked_at is None:
        key.revoked_at, key.revoked_by = utcnow(), by[:32]
        session.flush()
        log.info("api key revoked", extra={"key_id": key.id, "study_id": key.study_id, "revoked_by": key.revoked_by})
    return key


def revoke_key(settings: Settings, key_id: str, study_id: str | None = None) -> dict[str, Any]:
    """``igbt admin revoke-key``: revoke ``key_id`` (recorded as revoked by ``cli``); what the key
    table now holds for it."""
    engine = _engine(settings)
    try:
        with write_session(make_sessionmaker(engine)[1]) as session:
            key = revoke_key_in(session, key_id, "cli", study_id)
            return {"id": key.id, "study_id": key.study_id, "role": key.role, "label": key.label,
                    "revoked_at": key.revoked_at.isoformat() if key.revoked_at else None, "revoked_by": key.revoked_by}
    finally:
        engine.dispose()
