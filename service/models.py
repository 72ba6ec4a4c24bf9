"""ORM tables (SQLAlchemy 2, typed ``Mapped[...]``). The schema itself is made by Alembic."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
    text,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

__all__ = [
    "ApiKey", "Base", "DesignRow", "DiagnosticsRow", "Estimate", "Experiment", "ExperimentInputs", "IdempotencyRecord",
    "Job",
    "Measurement", "ModelVersion", "OnlineStateRow", "Study", "utcnow",
]

JSONType = JSON().with_variant(JSONB(), "postgresql")
Timestamp = DateTime(timezone=True)

NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)


class Study(Base):
    __tablename__ = "studies"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    # StudyConfig.to_json(include_model=False): the settings; the model is in model_versions
    config: Mapped[dict[str, Any]] = mapped_column(JSONType)
    revision: Mapped[int] = mapped_column(Integer, default=0)  # data revision
    model_version: Mapped[int] = mapped_column(Integer, default=1)  # current model version
    created_at: Mapped[datetime] = mapped_column(Timestamp, default=utcnow)


class ApiKey(Base):
    __tablename__ = "api_keys"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)  # public prefix id
    study_id: Mapped[str] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"), index=True)
    role: Mapped[str] = mapped_column(String(8))
    secret_sha256: Mapped[str] = mapped_column(String(64))
    label: Mapped[str] = mapped_column(String(200), default="")
    created_at: Mapped[datetime] = mapped_column(Timestamp, default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(Timestamp, nullable=True)
    revoked_by: Mapped[str | None] = mapped_column(String(32), nullable=True)  # key id, "cli" or "no-auth"


class ModelVersion(Base):
    __tablename__ = "model_versions"
    __table_args__ = (UniqueConstraint("study_id", "version", name="uq_model_versions_study_version"),)

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    study_id: Mapped[str] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    version: Mapped[int] = mapped_column(Integer)
    spec: Mapped[dict[str, Any]] = mapped_column(JSONType)  # ModelSpec.to_json()
    content_hash: Mapped[str] = mapped_column(String(64))
    parent_version: Mapped[int | None] = mapped_column(Integer, nullable=True)
    note: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(Timestamp, default=utcnow)


class Experiment(Base):
    __tablename__ = "experiments"
    __table_args__ = (UniqueConstraint("study_id", "exp_id", name="uq_experiments_study_exp"),)

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    study_id: Mapped[str] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    exp_id: Mapped[str] = mapped_column(String(64))
    role: Mapped[str] = mapped_column(String(16))
    initial_state: Mapped[dict[str, float]] = mapped_column(JSONType)
    inputs: Mapped[dict[str, list[list[float]]]] = mapped_column(JSONType)
    constants: Mapped[dict[str, float]] = mapped_column(JSONType)
    t0: Mapped[float] = mapped_column(Float, default=0.0)
    t_end: Mapped[float] = mapped_column(Float)
    t_out: Mapped[list[float]] = mapped_column(JSONType, default=list)  # planned sampling times
    description: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(Timestamp, default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(Timestamp, default=utcnow)
    group_label: Mapped[str | None] = mapped_column(String(32), nullable=True)  # per-group parameters' group
    #: sample withdrawals [[t, volume], …] (sorted; NULL in rows from before migration 0008: none)
    withdrawals: Mapped[list[list[float]] | None] = mapped_column(JSONType, nullable=True, default=list)


class ExperimentInputs(Base):
    """Every version of an experiment's inputs (the first is the one it was created with)."""

    __tablename__ = "experiment_inputs"
    __table_args__ = (UniqueConstraint("experiment_pk", "seq", name="uq_experiment_inputs_exp_seq"),)

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    experiment_pk: Mapped[int] = mapped_column(ForeignKey("experiments.pk", ondelete="CASCADE"))
    seq: Mapped[int] = mapped_column(Integer)
    inputs: Mapped[dict[str, list[list[float]]]] = mapped_column(JSONType)
    t_locked: Mapped[float | None] = mapped_column(Float, nullable=True)  # latest measurement time then
    revision: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(Timestamp, default=utcnow)


class Measurement(Base):
    """A measured value. An excluded row stays (the audit trail): ``excluded_*`` say who (key id and
    label), when, why and at which data revision; a correction is a new row that ``supersedes``
    the old one (``superseded_by`` on the old row)."""

    __tablename__ = "measurements"
    __table_args__ = (
        # dedup over rows in use; ingest also counts an excluded row's (t, output, value) as a duplicate
        Index("uq_measurements_dedup", "experiment_pk", "t", "output", "value", unique=True,
              sqlite_where=text("excluded_at IS NULL"), postgresql_where=text("excluded_at IS NULL")),
        Index("ix_measurements_exp_t", "experiment_pk", "t"),
    )

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    experiment_pk: Mapped[int] = mapped_column(ForeignKey("experiments.pk", ondelete="CASCADE"))
    t: Mapped[float] = mapped_column(Float)
    output: Mapped[str] = mapped_column(String(64))
    value: Mapped[float] = mapped_column(Float)
    sigma: Mapped[float | None] = mapped_column(Float, nullable=True)
    revision: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(Timestamp, default=utcnow)
    excluded_at: Mapped[datetime | None] = mapped_column(Timestamp, nullable=True)
    excluded_by: Mapped[str | None] = mapped_column(String(32), nullable=True)  # key id
    excluded_by_label: Mapped[str | None] = mapped_column(String(200), nullable=True)
    exclusion_reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    excluded_revision: Mapped[int | None] = mapped_column(Integer, nullable=True)
    superseded_by: Mapped[int | None] = mapped_column(Integer, nullable=True)  # the correcting measurement's pk
    supersedes: Mapped[int | None] = mapped_column(Integer, nullable=True)  # the corrected measurement's pk


class IdempotencyRecord(Base):
    __tablename__ = "idempotency_records"
    __table_args__ = (UniqueConstraint("study_id", "key", name="uq_idempotency_records_study_key"),)

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    study_id: Mapped[str] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    key: Mapped[str] = mapped_column(String(200))
    request_sha256: Mapped[str] = mapped_column(String(64))
    status_code: Mapped[int] = mapped_column(Integer)
    response: Mapped[dict[str, Any]] = mapped_column(JSONType)
    created_at: Mapped[datetime] = mapped_column(Timestamp, default=utcnow)


class Estimate(Base):
    __tablename__ = "estimates"
    __table_args__ = (
        UniqueConstraint("study_id", "model_version", "revision", name="uq_estimates_study_version_revision"),
    )

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    study_id: Mapped[str] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    model_version: Mapped[int] = mapped_column(Integer)
    revision: Mapped[int] = mapped_column(Integer)
    status: Mapped[str] = mapped_column(String(32))
    body: Mapped[dict[str, Any]] = mapped_column(JSONType)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    job_pk: Mapped[int | None] = mapped_column(Integer, nullable=True)
    created_at: Mapped[datetime] = mapped_column(Timestamp, default=utcnow)


class Job(Base):
    __tablename__ = "jobs"
    __table_args__ = (
        # coalescing: at most one queued job per study and kind
        Index("uq_jobs_one_queued_per_study_kind", "study_id", "kind", unique=True,
              sqlite_where=text("status = 'queued'"), postgresql_where=text("status = 'queued'")),
        Index("ix_jobs_status_available", "status", "available_at"),
    )

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    study_id: Mapped[str] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(32), default="reidentify")  # reidentify | diagnose
    status: Mapped[str] = mapped_column(String(16))  # queued | running | done | failed | superseded
    requested_revision: Mapped[int] = mapped_column(Integer)
    started_revision: Mapped[int | None] = mapped_column(Integer, nullable=True)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    claimed_by: Mapped[str | None] = mapped_column(String(128), nullable=True)
    claim_token: Mapped[str | None] = mapped_column(String(64), nullable=True)
    heartbeat_at: Mapped[datetime | None] = mapped_column(Timestamp, nullable=True)
    available_at: Mapped[datetime] = mapped_column(Timestamp, default=utcnow)
    created_at: Mapped[datetime] = mapped_column(Timestamp, default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(Timestamp, nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(Timestamp, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)


class OnlineStateRow(Base):
    """The persisted ``OnlineState`` (screening cache, elites, previous estimate) per model version."""

    __tablename__ = "online_state"

    study_id: Mapped[str] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"), primary_key=True)
    model_version: Mapped[int] = mapped_column(Integer, primary_key=True)
    revision: Mapped[int] = mapped_column(Integer)
    data: Mapped[bytes] = mapped_column(LargeBinary)
    updated_at: Mapped[datetime] = mapped_column(Timestamp, default=utcnow)


class DiagnosticsRow(Base):
    """A finished diagnosis (``igbt_core.discovery.improve.improvement_report``) of one estimate: the study's
    model version and the data revision of its ``ok`` estimate. ``status``: ok | failed."""

    __tablename__ = "diagnostics"
    __table_args__ = (
        UniqueConstraint("study_id", "model_version", "revision", name="uq_diagnostics_study_version_revision"),
    )

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    study_id: Mapped[str] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    model_version: Mapped[int] = mapped_column(Integer)
    revision: Mapped[int] = mapped_column(Integer)  # the data revision of the diagnosed estimate
    status: Mapped[str] = mapped_column(String(16))
    body: Mapped[dict[str, Any]] = mapped_column(JSONType)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    job_pk: Mapped[int | None] = mapped_column(Integer, nullable=True)
    created_at: Mapped[datetime] = mapped_column(Timestamp, default=utcnow)


class DesignRow(Base):
    """A requested experiment design (``POST /design``): the request, its status (queued | running |
    done | failed), the result body (``service.designs.result_json``) or the error ``{field,
    message}``, the seed and seconds, and the experiment it was applied to (``None``: not yet)."""

    __tablename__ = "designs"
    __table_args__ = (Index("ix_designs_study_status", "study_id", "status"),)

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    study_id: Mapped[str] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    model_version: Mapped[int] = mapped_column(Integer)
    revision: Mapped[int] = mapped_column(Integer)  # the data revision of the estimate designed on
    status: Mapped[str] = mapped_column(String(16))
    request: Mapped[dict[str, Any]] = mapped_column(JSONType)
    body: Mapped[dict[str, Any] | None] = mapped_column(JSONType, nullable=True)
    error: Mapped[dict[str, Any] | None] = mapped_column(JSONType, nullable=True)
    seed: Mapped[int] = mapped_column(Integer)
    seconds: Mapped[float | None] = mapped_column(Float, nullable=True)
    applied_to: Mapped[str | None] = mapped_column(String(64), nullable=True)
    job_pk: Mapped[int | None] = mapped_column(Integer, nullable=True)
    created_at: Mapped[datetime] = mapped_column(Timestamp, default=utcnow)
    finished_at: Mapped[datetime | None] = mapped_column(Timestamp, nullable=True)
