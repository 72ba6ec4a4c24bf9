"""Estimates at the service edge: the one place a core ``Estimate`` becomes JSON, and back.

:func:`estimate_body` is the body the worker stores and ``GET /estimate`` serves (validated there
against ``schemas.EstimatePublic``); non-finite numbers become ``null``. :func:`prediction_inputs`
reads what ``predict`` needs from a stored body — any body shape ever stored.

:func:`estimate_snapshot` is the served answer of ``GET /estimate`` as bytes (and gzip): the
stored estimate is validated and serialised once per ``(study, model version, revision, stored
at)`` and kept in an :class:`EstimateCache` (a bounded LRU, one estimate per study: a new revision
replaces it); per request only the small bookkeeping (data revision, stale, job) is read and
spliced in front.
"""

from __future__ import annotations

import math
import threading
import zlib
from collections import OrderedDict
from collections.abc import Hashable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from igbt_core.estimation.estimate import Estimate, ParameterEstimate, Trajectory

from . import store
from .db import read_session
from .models import Estimate as EstimateRow
from .schemas import EstimatePublic, JobPublic

__all__ = ["EstimateCache", "EstimateSnapshot", "GZIP_MIN_BYTES", "estimate_body", "estimate_snapshot",
           "prediction_inputs", "trajectory_json"]

#: answers at least this large are served gzip-compressed to clients that accept it
GZIP_MIN_BYTES = 4096
_HEAD_FIELDS = {"data_revision", "stale", "job"}


def _num(v: float | None) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def _nums(values: Iterable[float]) -> list[float | None]:
    return [_num(float(v)) for v in values]


def _pair(p: tuple[float, float] | None) -> list[float | None] | None:
    return None if p is None else _nums(p)


def trajectory_json(traj: Trajectory) -> dict[str, list[float | None]]:
    """``{"t": […], output: […], output_lo: […], output_hi: […], …}``."""
    out: dict[str, list[float | None]] = {"t": _nums(traj.t)}
    for name, band in traj.outputs.items():
        out[name] = _nums(band.y)
        out[name + "_lo"] = _nums(band.lo)
        out[name + "_hi"] = _nums(band.hi)
    return out


def _parameter_json(p: ParameterEstimate) -> dict[str, Any]:
    return {
        "value": _num(p.value),
        "ci95": _pair(p.ci95),
        "ci95_clipped_to_prior": p.ci95_clipped_to_prior,
        "practically_identifiable": p.practically_identifiable,
        "log10_sd": _num(p.log10_sd),
        "prior_bounds": _pair(p.prior_bounds),
        "tightened_bounds": _pair(p.tightened_bounds),
        "identifiable_from": list(p.identifiable_from),
    }


def estimate_body(est: Estimate) -> dict[str, Any]:
    """The JSON body of an estimate (``schemas.EstimatePublic`` without the bookkeeping fields)."""
    cov = est.covariance_log10
    return {
        "status": est.status.value,
        "message": est.message,
        "parameters": {name: _parameter_json(p) for name, p in est.parameters.items()},
        "objective": _num(est.objective),
        "n_measurements": est.n_measurements,
        "degrees_of_freedom": est.degrees_of_freedom,
        "nrmse_total": _num(est.nrmse_total),
        "nrmse_mean": _num(est.nrmse_mean),
        "nrmse": {e: {o: _num(v) for o, v in row.items()} for e, row in est.nrmse.items()},
        "trajectories": {e: trajectory_json(t) for e, t in est.trajectories.items()},
        "covariance_log10": None if cov is None else [_nums(row) for row in cov],
        "m_id": None
        if est.m_id is None
        else {
            "matrix": np.asarray(est.m_id.matrix).astype(int).tolist(),
            "outputs": list(est.m_id.outputs),
            "parameters": list(est.m_id.parameters),
            "assumption": est.m_id.assumption,
        },
        "n_eval": {k: int(v) for k, v in asdict(est.n_eval).items()},
        "starts": est.starts,
        "exploration": None if est.exploration is None else asdict(est.exploration),
        "timings": {k: _num(v) for k, v in est.timings.items()},
        "seed": est.seed,
        "screening_interpolated": est.screening_interpolated,
        "state_rebuilt": None if est.state_rebuilt is None else asdict(est.state_rebuilt),
    }


def prediction_inputs(
    body: Mapping[str, Any], parameter_names: Sequence[str]
) -> tuple[dict[str, float | None], np.ndarray | None]:
    """``({name: value}, covariance (p, p) or None)`` of a stored estimate body (``null`` → NaN)."""
    params = body.get("parameters") or {}
    values = {n: (params.get(n) or {}).get("value") for n in parameter_names}
    raw = body.get("covariance_log10")
    return values, None if raw is None else np.array(raw, dtype=float)


# ------------------------------------------------------------------------------- served estimates
@dataclass(frozen=True)
class EstimateSnapshot:
    """``GET /estimate``'s answer: the estimate revision it reflects, the JSON, and its gzip
    (``None`` below :data:`GZIP_MIN_BYTES`)."""

    revision: int | None
    body: bytes
    gzip: bytes | None


@dataclass
class _Entry:
    key: Hashable
    part: bytes  # the estimate's JSON object without the bookkeeping fields
    gzips: dict[bytes, bytes] = field(default_factory=dict)  # bookkeeping head → gzip of the whole answer

    @property
    def size(self) -> int:
        return len(self.part) + sum(len(g) for g in self.gzips.values())


class EstimateCache:
    """Serialised estimates, one per study (keyed by model version, revision and when stored: a
    new or replaced estimate is a new key and replaces the old), least recently used dropped
    beyond ``max_bytes``. Thread-safe. ``loads`` counts estimate bodies read from the store."""

    def __init__(self, max_bytes: int = 64_000_000) -> None:
        self.max_bytes = max_bytes
        self._lock = threading.Lock()
        self._entries: OrderedDict[str, _Entry] = OrderedDict()
        self.loads = 0

    def count_load(self) -> None:
        with self._lock:
            self.loads += 1

    def get(self, study_id: str, key: Hashable) -> _Entry | None:
        with self._lock:
            entry = self._entries.get(study_id)
            if entry is None or entry.key != key:
                return None
            self._entries.move_to_end(study_id)
            return entry

    def put(self, study_id: str, entry: _Entry) -> None:
        with self._lock:
            self._entries[study_id] = entry
            self._entries.move_to_end(study_id)
            self._trim()

    def add_gzip(self, study_id: str, entry: _Entry, head: bytes, gz: bytes) -> None:
        with self._lock:
            if len(entry.gzips) >= 4:  # the bookkeeping moves on (jobs, data revisions): keep the newest few
                entry.gzips.pop(next(iter(entry.gzips)))
            entry.gzips[head] = gz
            self._trim()

    def _trim(self) -> None:
        total = sum(e.size for e in self._entries.values())
        while total > self.max_bytes and len(self._entries) > 1:
            _, dropped = self._entries.popitem(last=False)
            total -= dropped.size


def _gzip(data: bytes) -> bytes | None:
    if len(data) < GZIP_MIN_BYTES:
        return None
    c = zlib.compressobj(6, zlib.DEFLATED, 16 + zlib.MAX_WBITS)
    return c.compress(data) + c.flush()


def _head(data_revision: int, stale: bool, job: JobPublic | None) -> bytes:
    job_json = job.model_dump_json().encode() if job is not None else b"null"
    return b'"data_revision":%d,"stale":%s,"job":%s' % (data_revision, b"true" if stale else b"false", job_json)


def _part(session: Session, pk: int, bookkeeping: dict[str, Any]) -> bytes:
    """The stored estimate ``pk`` validated (any body shape ever stored) and serialised without
    the per-request bookkeeping fields."""
    body = session.scalar(select(EstimateRow.body).where(EstimateRow.pk == pk))
    merged = dict(body) if isinstance(body, dict) else {}
    merged.update(bookkeeping, data_revision=0, stale=False, job=None)
    return EstimatePublic.model_validate(merged).model_dump_json(exclude=_HEAD_FIELDS).encode()


def estimate_snapshot(sessions: sessionmaker[Session], cache: EstimateCache, study_id: str) -> EstimateSnapshot:
    """The estimate for the study's current model version (``pending`` if none yet) with its
    bookkeeping, as served; the estimate itself from ``cache`` when it holds this one."""
    with read_session(sessions) as session:
        study = store.get_study(session, study_id)
        assert study is not None
        meta = session.execute(
            select(EstimateRow.pk, EstimateRow.revision, EstimateRow.status, EstimateRow.model_version,
                   EstimateRow.error, EstimateRow.created_at)
            .where(EstimateRow.study_id == study_id, EstimateRow.model_version == study.model_version)
            .order_by(EstimateRow.revision.desc()).limit(1)).first()
        row = store.latest_job(session, study_id)
        job = JobPublic.model_validate(row) if row else None
        if meta is None:
            pending = EstimatePublic(revision=None, data_revision=study.revision, status="pending",
                                     model_version=study.model_version, stale=study.revision > 0, job=job)
            raw = pending.model_dump_json().encode()
            return EstimateSnapshot(None, raw, _gzip(raw))
        key = (meta.model_version, meta.revision, meta.pk, meta.created_at)
        entry = cache.get(study_id, key)
        if entry is None:
            cache.count_load()
            part = _part(session, meta.pk, {"revision": meta.revision, "status": meta.status,
                                            "model_version": meta.model_version, "error": meta.error,
                                            "created_at": meta.created_at})
            entry = _Entry(key, part)
            cache.put(study_id, entry)
        revision, data_revision = int(meta.revision), int(study.revision)
    head = _head(data_revision, revision < data_revision, job)
    raw = b"{" + head + b"," + entry.part[1:]
    gz = entry.gzips.get(head)
    if gz is None:
        gz = _gzip(raw)
        if gz is not None:
            cache.add_gzip(study_id, entry, head, gz)
    return EstimateSnapshot(revision, raw, gz)
