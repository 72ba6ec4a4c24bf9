"""Queries. Every function takes an open ``Session``; callers own the transaction."""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from collections.abc import Iterable, Sequence
from datetime import datetime
from typing import Any

from sqlalchemy import delete, func, or_, select, update
from sqlalchemy.orm import Session

from .models import (
    ApiKey,
    DiagnosticsRow,
    Estimate,
    Experiment,
    ExperimentInputs,
    IdempotencyRecord,
    Job,
    Measurement,
    ModelVersion,
    OnlineStateRow,
    Study,
    utcnow,
)

__all__ = [
    "ROLES", "add_experiment", "add_inputs_version", "add_measurement", "add_measurements", "add_model_version",
    "bump_revision",
    "count_rows", "create_key", "create_study", "error_history", "estimates_by_version",
    "exclude_measurement", "existing_measurement_keys", "experiment_stats", "find_key", "get_diagnostics",
    "get_experiment", "get_measurement",
    "get_idempotency", "get_model_version", "get_online_state", "get_study", "hash_secret", "inputs_history",
    "latest_estimate", "latest_ok_parameters", "list_experiments", "list_measurements", "list_model_versions",
    "lock_study", "model_version_of_revision", "put_diagnostics", "put_estimate", "put_idempotency",
    "put_online_state", "queued_jobs",
]

ROLES = {"read": 0, "write": 1, "admin": 2}
KEY_PREFIX = "igbt_"
_KEY_RE = re.compile(r"^igbt_(k_[0-9a-f]{12})_[A-Za-z0-9_\-]{20,}$")


# ------------------------------------------------------------------------------ studies and keys
def create_study(session: Session, name: str, config: dict[str, Any], spec: dict[str, Any], content_hash: str) -> Study:
    study = Study(id="st_" + secrets.token_hex(6), name=name, config=config, revision=0, model_version=1)
    session.add(study)
    session.flush()
    session.add(ModelVersion(study_id=study.id, version=1, spec=spec, content_hash=content_hash, note="initial"))
    session.flush()
    return study


def get_study(session: Session, study_id: str) -> Study | None:
    return session.get(Study, study_id)


def get_study_by_name(session: Session, name: str) -> Study | None:
    return session.scalars(select(Study).where(Study.name == name)).first()


def lock_study(session: Session, study_id: str) -> Study:
    """The study row, locked for this transaction (PostgreSQL ``FOR NO KEY UPDATE``, which does
    not block foreign-key checks of rows referencing the study; SQLite holds the database write
    lock from ``BEGIN IMMEDIATE``). Serialises all writes of one study."""
    study = session.scalars(
        select(Study).where(Study.id == study_id).with_for_update(key_share=True)
        .execution_options(populate_existing=True)
    ).one()
    return study


def bump_revision(session: Session, study: Study) -> int:
    study.revision += 1
    session.flush()
    return study.revision


def hash_secret(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


def create_key(session: Session, study_id: str, role: str, label: str = "") -> tuple[ApiKey, str]:
    """A new key; returns the row and the secret ``igbt_<id>_<random>`` (only its hash is stored)."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {sorted(ROLES)}")
    key_id = "k_" + secrets.token_hex(6)
    secret = f"{KEY_PREFIX}{key_id}_{secrets.token_urlsafe(32)}"
    key = ApiKey(id=key_id, study_id=study_id, role=role, secret_sha256=hash_secret(secret), label=label)
    session.add(key)
    session.flush()
    return key, secret


def find_key(session: Session, secret: str) -> ApiKey | None:
    """The active key for ``secret`` (constant-time hash comparison), else ``None``."""
    match = _KEY_RE.match(secret)
    if match is None:
        return None
    key = session.get(ApiKey, match.group(1))
    if key is None or key.revoked_at is not None:
        return None
    return key if hmac.compare_digest(key.secret_sha256, hash_secret(secret)) else None


# ----------------------------------------------------------------------------------- experiments
def get_experiment(session: Session, study_id: str, exp_id: str) -> Experiment | None:
    return session.scalars(
        select(Experiment).where(Experiment.study_id == study_id, Experiment.exp_id == exp_id)
    ).first()


def list_experiments(session: Session, study_id: str) -> Sequence[Experiment]:
    return session.scalars(select(Experiment).where(Experiment.study_id == study_id).order_by(Experiment.pk)).all()


def count_experiments(session: Session, study_id: str) -> int:
    return int(session.scalar(select(func.count()).select_from(Experiment).where(Experiment.study_id == study_id))
               or 0)


def add_experiment(session: Session, exp: Experiment, revision: int) -> Experiment:
    session.add(exp)
    session.flush()
    add_inputs_version(session, exp, None, revision)
    return exp


def add_inputs_version(session: Session, exp: Experiment, t_locked: float | None, revision: int) -> None:
    seq = session.scalar(select(func.coalesce(func.max(ExperimentInputs.seq), 0)).where(
        ExperimentInputs.experiment_pk == exp.pk)) or 0
    session.add(ExperimentInputs(experiment_pk=exp.pk, seq=int(seq) + 1, inputs=exp.inputs, t_locked=t_locked,
                                 revision=revision))
    session.flush()


def inputs_history(session: Session, exp_pk: int) -> Sequence[ExperimentInputs]:
    return session.scalars(
        select(ExperimentInputs).where(ExperimentInputs.experiment_pk == exp_pk).order_by(ExperimentInputs.seq)
    ).all()


def experiment_stats(session: Session, exp_pks: Iterable[int]) -> dict[int, tuple[int, float | None, int]]:
    """``{pk: (n_measurements, latest t, inputs_version)}``."""
    pks = list(exp_pks)
    if not pks:
        return {}
    out: dict[int, tuple[int, float | None, int]] = {pk: (0, None, 0) for pk in pks}
    rows = session.execute(
        select(Measurement.experiment_pk, func.count(), func.max(Measurement.t))
        .where(Measurement.experiment_pk.in_(pks)).group_by(Measurement.experiment_pk)
    ).all()
    for pk, n, t_max in rows:
        out[pk] = (int(n), None if t_max is None else float(t_max), 0)
    for pk, seq in session.execute(
        select(ExperimentInputs.experiment_pk, func.max(ExperimentInputs.seq))
        .where(ExperimentInputs.experiment_pk.in_(pks)).group_by(ExperimentInputs.experiment_pk)
    ).all():
        count, latest, _ = out[pk]
        out[pk] = (count, latest, int(seq))
    return out


# ---------------------------------------------------------------------------------- measurements
def existing_measurement_keys(session: Session, exp_pk: int, times: Iterable[float]) -> set[tuple[float, str, float]]:
    ts = sorted(set(times))
    found: set[tuple[float, str, float]] = set()
    for i in range(0, len(ts), 500):
        chunk = ts[i:i + 500]
        for t, out, v in session.execute(
            select(Measurement.t, Measurement.output, Measurement.value)
            .where(Measurement.experiment_pk == exp_pk, Measurement.t.in_(chunk))
        ).all():
            found.add((float(t), out, float(v)))
    return found


def add_measurements(session: Session, exp_pk: int, rows: Sequence[tuple[float, str, float, float | None]],
                     revision: int) -> None:
    now = utcnow()
    session.add_all([Measurement(experiment_pk=exp_pk, t=t, output=o, value=v, sigma=s, revision=revision,
                                 created_at=now) for t, o, v, s in rows])
    session.flush()


def add_measurement(session: Session, exp_pk: int, t: float, output: str, value: float, sigma: float | None,
                    revision: int, supersedes: int | None = None) -> Measurement:
    """One new measurement (a correction: ``supersedes`` the pk of the row it replaces)."""
    row = Measurement(experiment_pk=exp_pk, t=t, output=output, value=value, sigma=sigma, revision=revision,
                      created_at=utcnow(), supersedes=supersedes)
    session.add(row)
    session.flush()
    return row


def get_measurement(session: Session, exp_pk: int, pk: int) -> Measurement | None:
    return session.scalars(select(Measurement).where(Measurement.experiment_pk == exp_pk, Measurement.pk == pk)).first()


def exclude_measurement(session: Session, row: Measurement, *, key_id: str | None, key_label: str | None,
                        reason: str, revision: int, superseded_by: int | None = None) -> None:
    """Mark ``row`` excluded (kept, with who, when, why and the data revision of the exclusion)."""
    row.excluded_at, row.excluded_by, row.excluded_by_label = utcnow(), key_id, key_label
    row.exclusion_reason, row.excluded_revision, row.superseded_by = reason, revision, superseded_by
    session.flush()


def list_measurements(session: Session, exp_pk: int, since_revision: int = 0) -> Sequence[Measurement]:
    """Every stored row, excluded ones too; ``since_revision``: rows stored or excluded after it."""
    return session.scalars(
        select(Measurement).where(Measurement.experiment_pk == exp_pk,
                                  or_(Measurement.revision > since_revision,
                                      Measurement.excluded_revision > since_revision))
        .order_by(Measurement.t, Measurement.output, Measurement.pk)
    ).all()


def study_measurements(session: Session, study_id: str, max_revision: int | None = None) -> list[tuple[Any, ...]]:
    """``(exp_id, t, output, value, sigma)`` for every measurement of the study in use (stored at
    data revision ≤ ``max_revision`` if given, and not excluded by then), time-sorted."""
    q = (select(Experiment.exp_id, Measurement.t, Measurement.output, Measurement.value, Measurement.sigma)
         .join(Experiment, Experiment.pk == Measurement.experiment_pk).where(Experiment.study_id == study_id))
    if max_revision is not None:
        q = q.where(Measurement.revision <= max_revision,
                    or_(Measurement.excluded_revision.is_(None), Measurement.excluded_revision > max_revision))
    else:
        q = q.where(Measurement.excluded_at.is_(None))
    rows = session.execute(q.order_by(Experiment.pk, Measurement.t, Measurement.output, Measurement.pk)).all()
    return [tuple(r) for r in rows]


# ---------------------------------------------------------------------------------- idempotency
def get_idempotency(session: Session, study_id: str, key: str) -> IdempotencyRecord | None:
    return session.scalars(
        select(IdempotencyRecord).where(IdempotencyRecord.study_id == study_id, IdempotencyRecord.key == key)
    ).first()


def purge_idempotency(session: Session, older_than: datetime) -> int:
    """Delete idempotency records created before ``older_than``; returns how many. A retry with an
    expired key is then a new request — harmless: identical measurements are stored once."""
    res = session.execute(delete(IdempotencyRecord).where(IdempotencyRecord.created_at < older_than))
    return int(res.rowcount or 0)  # type: ignore[attr-defined]


def put_idempotency(session: Session, study_id: str, key: str, request_sha256: str, status_code: int,
                    response: dict[str, Any]) -> None:
    session.add(IdempotencyRecord(study_id=study_id, key=key, request_sha256=request_sha256,
                                  status_code=status_code, response=response))
    session.flush()


# ------------------------------------------------------------------------------ model, estimates
def get_model_version(session: Session, study_id: str, version: int) -> ModelVersion | None:
    return session.scalars(
        select(ModelVersion).where(ModelVersion.study_id == study_id, ModelVersion.version == version)
    ).first()


def list_model_versions(session: Session, study_id: str) -> Sequence[ModelVersion]:
    return session.scalars(
        select(ModelVersion).where(ModelVersion.study_id == study_id).order_by(ModelVersion.version)
    ).all()


def add_model_version(session: Session, study: Study, spec: dict[str, Any], content_hash: str,
                      note: str) -> ModelVersion:
    """A new model version (parent: the current one), not yet made current."""
    latest = session.scalar(select(func.max(ModelVersion.version)).where(ModelVersion.study_id == study.id)) or 0
    mv = ModelVersion(study_id=study.id, version=int(latest) + 1, spec=spec, content_hash=content_hash,
                      parent_version=study.model_version, note=note)
    session.add(mv)
    session.flush()
    return mv


_HISTORY_FIELDS = ("objective", "nrmse_total", "nrmse_mean", "nrmse", "n_measurements")


def error_history(session: Session, study_id: str) -> dict[int, list[tuple[int, str, dict[str, Any]]]]:
    """``{model_version: [(revision, status, {objective, nrmse_total, nrmse_mean, nrmse, n_measurements}), …]}``
    ordered by revision. Reads only these fields of the estimate bodies (not the trajectories)."""
    cols = [Estimate.body[f] for f in _HISTORY_FIELDS]
    out: dict[int, list[tuple[int, str, dict[str, Any]]]] = {}
    for row in session.execute(
        select(Estimate.model_version, Estimate.revision, Estimate.status, *cols)
        .where(Estimate.study_id == study_id).order_by(Estimate.model_version, Estimate.revision)
    ).all():
        out.setdefault(int(row[0]), []).append((int(row[1]), str(row[2]), dict(zip(_HISTORY_FIELDS, row[3:],
                                                                                   strict=True))))
    return out


def latest_ok_parameters(session: Session, study_id: str, model_version: int) -> tuple[int, Any] | None:
    """``(revision, parameters)`` of the latest ``ok`` estimate of a model version."""
    row = session.execute(
        select(Estimate.revision, Estimate.body["parameters"])
        .where(Estimate.study_id == study_id, Estimate.model_version == model_version, Estimate.status == "ok")
        .order_by(Estimate.revision.desc()).limit(1)
    ).first()
    return None if row is None else (int(row[0]), row[1])


def model_version_of_revision(session: Session, study_id: str, revision: int) -> int | None:
    """The model version whose estimate reflects data ``revision`` (each revision has one version)."""
    v = session.scalar(select(Estimate.model_version).where(Estimate.study_id == study_id,
                                                            Estimate.revision == revision).limit(1))
    return None if v is None else int(v)


def estimates_by_version(session: Session, study_id: str) -> dict[int, list[tuple[int, str, Any]]]:
    """``{model_version: [(revision, status, body), …]}`` ordered by revision (the error history)."""
    out: dict[int, list[tuple[int, str, Any]]] = {}
    for row in session.execute(
        select(Estimate.model_version, Estimate.revision, Estimate.status, Estimate.body)
        .where(Estimate.study_id == study_id).order_by(Estimate.model_version, Estimate.revision)
    ).all():
        out.setdefault(int(row[0]), []).append((int(row[1]), str(row[2]), row[3]))
    return out


def latest_estimate(session: Session, study_id: str, model_version: int, *, ok_only: bool = False) -> Estimate | None:
    q = select(Estimate).where(Estimate.study_id == study_id, Estimate.model_version == model_version)
    if ok_only:
        q = q.where(Estimate.status == "ok")
    return session.scalars(q.order_by(Estimate.revision.desc()).limit(1)).first()


def get_estimate(session: Session, study_id: str, model_version: int, revision: int) -> Estimate | None:
    return session.scalars(select(Estimate).where(
        Estimate.study_id == study_id, Estimate.model_version == model_version, Estimate.revision == revision)).first()


def put_estimate(session: Session, study_id: str, model_version: int, revision: int, status: str,
                 body: dict[str, Any], error: str | None, job_pk: int | None) -> None:
    """Insert (or replace) the estimate of ``(study, model_version, revision)``."""
    row = session.scalars(select(Estimate).where(
        Estimate.study_id == study_id, Estimate.model_version == model_version, Estimate.revision == revision)).first()
    if row is None:
        session.add(Estimate(study_id=study_id, model_version=model_version, revision=revision, status=status,
                             body=body, error=error, job_pk=job_pk))
    else:
        row.status, row.body, row.error, row.job_pk, row.created_at = status, body, error, job_pk, utcnow()
    session.flush()


def get_online_state(session: Session, study_id: str, model_version: int) -> OnlineStateRow | None:
    return session.get(OnlineStateRow, (study_id, model_version))


def put_online_state(session: Session, study_id: str, model_version: int, revision: int, data: bytes) -> None:
    row = session.get(OnlineStateRow, (study_id, model_version))
    if row is None:
        session.add(OnlineStateRow(study_id=study_id, model_version=model_version, revision=revision, data=data))
    else:
        row.revision, row.data, row.updated_at = revision, data, utcnow()
    session.flush()


def queued_jobs(session: Session) -> int:
    return int(session.scalar(select(func.count()).select_from(Job).where(Job.status == "queued")) or 0)


def latest_job(session: Session, study_id: str, kind: str = "reidentify") -> Job | None:
    return session.scalars(
        select(Job).where(Job.study_id == study_id, Job.kind == kind).order_by(Job.pk.desc()).limit(1)).first()


# ----------------------------------------------------------------------------------- diagnostics
def get_diagnostics(session: Session, study_id: str, model_version: int, revision: int) -> DiagnosticsRow | None:
    return session.scalars(select(DiagnosticsRow).where(
        DiagnosticsRow.study_id == study_id, DiagnosticsRow.model_version == model_version,
        DiagnosticsRow.revision == revision)).first()


def put_diagnostics(session: Session, study_id: str, model_version: int, revision: int, status: str,
                    body: dict[str, Any], error: str | None, job_pk: int | None) -> None:
    """Insert (or replace) the diagnosis of the estimate ``(study, model_version, revision)``."""
    row = get_diagnostics(session, study_id, model_version, revision)
    if row is None:
        session.add(DiagnosticsRow(study_id=study_id, model_version=model_version, revision=revision, status=status,
                                   body=body, error=error, job_pk=job_pk))
    else:
        row.status, row.body, row.error, row.job_pk, row.created_at = status, body, error, job_pk, utcnow()
    session.flush()


def count_rows(session: Session) -> dict[str, int]:
    """Row count of every table (tests compare these before and after a rejected request)."""
    from .models import Base

    return {t.name: int(session.scalar(select(func.count()).select_from(t)) or 0)
            for t in Base.metadata.sorted_tables}


def touch_experiment(session: Session, exp: Experiment) -> None:
    session.execute(update(Experiment).where(Experiment.pk == exp.pk).values(updated_at=utcnow()))
