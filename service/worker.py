"""The worker: claims jobs (re-identification, diagnosis), runs them in its compute process,
heartbeats, and records failures.

The worker thread only claims a job and fixes its plan (kind, data revision, model version) in the
claiming transaction; reading the job's data, the compute and storing the result all happen in the
compute child process (:func:`execute_job`), so none of that work — ORM rows, megabytes of
screening cache, the estimate's JSON — holds the GIL of the API process serving requests.

The job's data become one typed input (``service.compute.ReidentifyInput`` / ``DiagnoseInput``):
ORM rows are turned into core ``Experiment`` and ``Measurement`` objects once, there. The compute
process's resources (its database sessions, the Dask client of ``Settings.dask_scheduler``) are
its :class:`~service.executor.ComputeContext`, handed to every job.

Each job has a budget: ``Settings.job_timeout_seconds`` of wall time and ``job_memory_limit_mb``
of the compute process's resident memory (polled while it runs). Past either the compute is
stopped and the job fails at once (:class:`BudgetExceededError`, its reason in the job's and the
estimate's ``error``). Clients read a failure as a type and one line
(:func:`service.compute.public_error`); the log has the whole exception.

Run it in the API process (``Settings.inprocess_worker``) or as its own process
(``python -m service.worker``, ``run_worker(settings)``); any number of workers may share one
database.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

import numpy as np
from sqlalchemy import Engine
from sqlalchemy.orm import Session

from igbt_core.estimation.problem import Measurement
from igbt_core.models import ModelSpec
from igbt_core.simulate import Experiment

from . import designs, jobs, models, store
from .changes import notify_in_transaction
from .compute import DesignInput, DiagnoseInput, JobInput, ReidentifyInput, public_error, run, study_config
from .db import make_engine, make_sessionmaker, read_session, run_migrations, write_session
from .executor import ComputeContext, ComputeExecutor
from .logs import configure_logging
from .metrics import Metrics
from .models import utcnow
from .runner_up import link_runner_up_design
from .settings import Settings

__all__ = ["BudgetExceededError", "Worker", "run_worker"]

log = logging.getLogger("igbt.worker")

Reidentify = Callable[[ReidentifyInput], tuple[dict[str, Any], bytes]]
Diagnose = Callable[[DiagnoseInput], dict[str, Any]]


class BudgetExceededError(Exception):
    """A job went over its time or memory budget (``Settings.job_timeout_seconds``,
    ``job_memory_limit_mb``): its compute is stopped and it fails at once (no retry), with this reason."""


@dataclass(frozen=True)
class JobPlan:
    """What a claimed job works on, fixed in the claiming transaction. ``revision``: the data
    revision (re-identification; measurements stored after it are not used) or the revision of
    the estimate diagnosed (diagnosis)."""

    study_id: str
    revision: int
    model_version: int
    kind: str = jobs.REIDENTIFY


# ------------------------------------------------------------------ the job, in the compute process
def core_experiment(row: models.Experiment) -> Experiment:
    """The stored experiment as the core's ``Experiment`` (the one conversion on the job path)."""
    return Experiment(
        id=row.exp_id, role=row.role, initial_state=dict(row.initial_state), t_end=float(row.t_end),
        t_out=tuple(float(t) for t in row.t_out), inputs={k: [list(p) for p in v] for k, v in row.inputs.items()},
        constants=dict(row.constants), t0=float(row.t0), group=row.group_label,
        withdrawals=[list(w) for w in row.withdrawals or ()],
    )


def _measurements(rows: Sequence[tuple[Any, ...]]) -> tuple[Measurement, ...]:
    """``store.study_measurements`` rows ``(exp_id, t, output, value, sigma)`` as core measurements."""
    return tuple(Measurement(experiment_id=r[0], t=float(r[1]), output=r[2], value=float(r[3]),
                             sigma=None if r[4] is None else float(r[4])) for r in rows)


def job_input(session: Session, plan: JobPlan) -> JobInput | None:
    """The typed input of ``plan``, read in one snapshot; ``None``: nothing to do."""
    study = store.get_study(session, plan.study_id)
    mv = store.get_model_version(session, plan.study_id, plan.model_version)
    if study is None or mv is None:
        return None
    config = study_config(study.config, ModelSpec.from_json(dict(mv.spec)), model_version=plan.model_version)
    exps = tuple(core_experiment(e) for e in store.list_experiments(session, plan.study_id))
    if plan.kind == jobs.DESIGN:  # plan.revision is the design's pk; its row has the data revision
        return design_input(session, plan, config, exps)
    meas = _measurements(store.study_measurements(session, plan.study_id, max_revision=plan.revision))
    if plan.kind == jobs.DIAGNOSE:
        est = store.get_estimate(session, plan.study_id, plan.model_version, plan.revision)
        if est is None:
            return None
        body = est.body if isinstance(est.body, dict) else {}
        params = {n: (p.get("value") if isinstance(p, dict) else None)
                  for n, p in (body.get("parameters") or {}).items()}
        return DiagnoseInput(config, exps, meas, params, seed=(config.seed, int(plan.revision)))
    state = store.get_online_state(session, plan.study_id, plan.model_version)
    return ReidentifyInput(config, exps, meas, state.data if state else None)


def design_input(session: Session, plan: JobPlan, config: Any, exps: tuple[Experiment, ...]) -> DesignInput | None:
    """The ``designs`` row ``plan.revision`` as a typed input: every measurement stored so far,
    at the latest ok estimate of the row's model version (and that estimate's diagnosis)."""
    from .design_schemas import design_input_from_request

    row = designs.get_design(session, plan.study_id, plan.revision)
    if row is None or row.status != "running":
        return None
    meas = _measurements(store.study_measurements(session, plan.study_id))
    est = store.latest_estimate(session, plan.study_id, row.model_version, ok_only=True)
    body = est.body if est is not None and isinstance(est.body, dict) else {}
    params = {n: (p.get("value") if isinstance(p, dict) else None) for n, p in (body.get("parameters") or {}).items()}
    diag = store.get_diagnostics(session, plan.study_id, row.model_version, est.revision) if est else None
    if diag is None:  # the diagnosis the design was requested on (the estimate has moved on since)
        diag = store.get_diagnostics(session, plan.study_id, row.model_version, row.revision)
    body_d = diag.body if diag is not None and isinstance(diag.body, dict) else {}
    ranked = designs.ranked_candidates(body_d)
    candidates = tuple((e, t, dict(c.get("parameters") or {}), d)
                       for (e, t, d), c in zip(ranked, body_d.get("candidates", []), strict=True))
    return design_input_from_request(row.request, config, exps, meas, params, row.pk, row.seed, candidates)


def _compute(context: ComputeContext, job_input: JobInput, compute: Reidentify | None,
             diagnose: Diagnose | None) -> Any:
    """The injected compute for the input's kind if there is one, else :func:`service.compute.run`
    (re-identification on the context's Dask client, if any)."""
    seam: Callable[[Any], Any] | None = diagnose if isinstance(job_input, DiagnoseInput) else compute
    if seam is not None:
        return seam(job_input)
    distributed = context.distributed if isinstance(job_input, ReidentifyInput) else None
    return run(job_input, distributed=distributed)


def execute_job(context: ComputeContext, job: jobs.ClaimedJob, plan: JobPlan, compute: Reidentify | None = None,
                diagnose: Diagnose | None = None) -> str:
    """Run one claimed job where the compute runs: read its data, compute, store the result
    (fenced by the claim: a lost claim stores nothing). Returns the outcome (``ok``,
    ``insufficient_data``, ``failed``, ``lost``, ``nothing to do``); exceptions of the compute
    propagate (the worker records the failure and retries)."""
    read, write = context.sessions
    with read_session(read) as session:
        job_in = job_input(session, plan)
    if job_in is None:
        with write_session(write) as session:
            jobs.complete(session, job, plan.revision)
            notify_in_transaction(session, plan.study_id)
        return "nothing to do"
    result = _compute(context, job_in, compute, diagnose)
    if isinstance(job_in, DesignInput):
        return _store_design(write, job, plan, job_in, result)
    if isinstance(job_in, DiagnoseInput):
        status, body, state = "ok", result, None
    else:
        body, state = result
        status = body.get("status", "ok")
        if status not in ("ok", "insufficient_data"):
            status = "failed"
    with write_session(write) as session:
        store.lock_study(session, plan.study_id)
        if not jobs.complete(session, job, plan.revision):
            session.rollback()
            return "lost"
        if plan.kind == jobs.DIAGNOSE:
            assert isinstance(job_in, DiagnoseInput)
            body = link_runner_up_design(session, plan.study_id, plan.model_version, plan.revision, body,
                                                 _design_seed(job_in.seed))
            store.put_diagnostics(session, plan.study_id, plan.model_version, plan.revision, "ok", body, None,
                                  job.pk)
        else:
            store.put_estimate(session, plan.study_id, plan.model_version, plan.revision, status, body, None,
                               job.pk)
            assert state is not None
            store.put_online_state(session, plan.study_id, plan.model_version, plan.revision, state)
        notify_in_transaction(session, plan.study_id)
    return status


def _design_seed(seed: tuple[int, ...]) -> int:
    """The seed of the design a diagnosis queues: from the diagnosis's (study seed, revision)."""
    return int(np.random.SeedSequence(list(seed)).generate_state(1)[0] % (2**31 - 1))


def _store_design(write: Any, job: jobs.ClaimedJob, plan: JobPlan, job_in: DesignInput, result: Any) -> str:
    """Store a design's outcome; queue the next waiting design of the study, if any."""
    status, body, error, seconds = result
    with write_session(write) as session:
        store.lock_study(session, plan.study_id)
        if not jobs.complete(session, job, plan.revision):
            session.rollback()
            return "lost"
        designs.store_result(session, job_in.design_pk, status, body, error, seconds, job.pk)
        _requeue_designs(session, plan.study_id)
        notify_in_transaction(session, plan.study_id)
    return status


def _requeue_designs(session: Session, study_id: str) -> None:
    waiting = designs.next_queued(session, study_id)
    if waiting is not None:
        jobs.enqueue(session, study_id, waiting.pk, kind=jobs.DESIGN)


class Worker:
    """Claims and runs jobs. The compute is :func:`service.compute.run` unless ``compute`` (for a
    ``ReidentifyInput``) or ``diagnose`` (for a ``DiagnoseInput``) is given (injection seams: tests
    pass callables to exercise the queue mechanics). The worker owns its compute executor and, in
    it, the compute context (sessions, the Dask client of ``settings.dask_scheduler``)."""

    def __init__(self, settings: Settings, *, engine: Engine | None = None, compute: Reidentify | None = None,
                 metrics: Metrics | None = None, worker_id: str | None = None,
                 executor: ComputeExecutor | None = None, diagnose: Diagnose | None = None,
                 on_change: Callable[[str], None] | None = None, kinds: tuple[str, ...] | None = None) -> None:
        self.settings = settings
        self.engine = engine or make_engine(settings.database_url)
        self._read, self._write = make_sessionmaker(self.engine)
        self.compute = compute
        self.diagnose = diagnose
        self.metrics = metrics
        self.worker_id = worker_id or f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"
        self.executor = executor or ComputeExecutor(
            settings.compute_isolation, nice=settings.compute_nice, database_url=settings.database_url,
            dask_scheduler=settings.dask_scheduler, sessions=(self._read, self._write))
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._lost: set[int] = set()
        self._last_beat: dict[int, float] = {}
        self._on_change = on_change  # the app's ChangeFeed.notify for an in-process worker
        self.kinds = kinds  # job kinds this worker claims (None: all)
        self._last_maintenance = -float("inf")

    def _changed(self, session: Any, study_id: str) -> None:
        """Inside the transaction that changes ``study_id``'s job or results: NOTIFY (PostgreSQL,
        sent on commit) for other processes' long-polls; :meth:`_announce` after the commit."""
        notify_in_transaction(session, study_id)

    def _announce(self, study_id: str) -> None:
        if self._on_change is not None:
            self._on_change(study_id)

    # ------------------------------------------------------------------------------ lifecycle
    def start(self) -> threading.Thread:
        self._thread = threading.Thread(target=self.run_forever, name="igbt-worker", daemon=True)
        self._thread.start()
        return self._thread

    def stop(self, timeout: float = 10.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self.executor.shutdown()

    def wake(self) -> None:
        """New work may be available (called after an ingest commit in the same process)."""
        self._wake.set()

    def run_forever(self) -> None:
        log.info("worker started", extra={"worker_id": self.worker_id})
        while not self._stop.is_set():
            try:
                self._maybe_maintain()
                ran = self.run_once()
            except Exception:
                log.exception("worker loop error")
                ran = False
            if not ran:
                self._wake.wait(self.settings.worker_poll_seconds)
                self._wake.clear()
        log.info("worker stopped", extra={"worker_id": self.worker_id})

    def _maybe_maintain(self) -> None:
        now = time.monotonic()
        if now - self._last_maintenance >= self.settings.maintenance_interval_seconds:
            self._last_maintenance = now
            self.maintain()

    def maintain(self) -> int:
        """Housekeeping any worker may do: delete Idempotency-Key records older than
        ``idempotency_ttl_hours``. Returns how many were deleted."""
        cutoff = utcnow() - timedelta(hours=self.settings.idempotency_ttl_hours)
        with write_session(self._write) as session:
            n = store.purge_idempotency(session, cutoff)
        if n:
            log.info("expired idempotency records purged", extra={"count": n})
        return n

    # ---------------------------------------------------------------------------------- a job
    def run_once(self) -> bool:
        """Recover stale claims, then claim and run one job. ``True`` if a job was run."""
        with read_session(self._read) as session:  # no write transaction (and lock) when idle
            queued, stale = jobs.work_available(session, stale_seconds=self.settings.job_stale_seconds,
                                                kinds=self.kinds)
        if stale:
            self.recover_stale()
        elif not queued:
            return False
        with write_session(self._write) as session:
            job = jobs.claim(session, self.worker_id, kinds=self.kinds)
            if job is None:
                return False
            self._changed(session, job.study_id)
            plan = self._plan(session, job)
            if plan is None:  # nothing to do (a diagnosis without an ok estimate, or already made)
                jobs.complete(session, job, job.requested_revision)
                log.info("job had nothing to do", extra={"job_id": job.pk, "study_id": job.study_id})
        self._announce(job.study_id)
        if plan is None:
            return True
        self._run(job, plan)
        return True

    def recover_stale(self) -> int:
        with write_session(self._write) as session:
            recovered = jobs.requeue_stale(session, stale_seconds=self.settings.job_stale_seconds,
                                           max_attempts=self.settings.job_max_attempts)
            for pk, study_id, status, revision, kind in recovered:
                log.warning("stale job recovered", extra={"job_id": pk, "study_id": study_id, "status": status})
                self._changed(session, study_id)
                if status == "failed" and revision is not None:
                    self._store_failure(session, study_id, revision, "worker lost (no heartbeat)", pk, kind=kind)
        for study_id in {r[1] for r in recovered}:
            self._announce(study_id)
        return len(recovered)

    def _plan(self, session: Session, job: jobs.ClaimedJob) -> JobPlan | None:
        """Fix what the job works on, in the claiming transaction: the newest data revision
        (coalescing: a job reads the newest revision when it starts), or for a diagnosis the
        latest ok estimate of the current model version (``None`` if none, or already diagnosed)."""
        study = store.get_study(session, job.study_id)
        assert study is not None
        if job.kind == jobs.DESIGN:
            row = designs.next_queued(session, study.id)
            if row is None:
                return None
            row.status = "running"
            session.flush()
            jobs.set_started_revision(session, job, row.pk)
            return JobPlan(study.id, row.pk, row.model_version, kind=jobs.DESIGN)
        if job.kind == jobs.DIAGNOSE:
            est = store.latest_estimate(session, study.id, study.model_version, ok_only=True)
            if est is None:
                return None
            done = store.get_diagnostics(session, study.id, study.model_version, est.revision)
            if done is not None and done.status == "ok":
                return None
            jobs.set_started_revision(session, job, est.revision)
            return JobPlan(study.id, est.revision, study.model_version, kind=jobs.DIAGNOSE)
        jobs.set_started_revision(session, job, study.revision)
        return JobPlan(study.id, study.revision, study.model_version)

    def _run(self, job: jobs.ClaimedJob, snap: JobPlan) -> None:
        started = time.monotonic()
        extra = {"job_id": job.pk, "study_id": job.study_id, "revision": snap.revision, "attempt": job.attempts,
                 "kind": snap.kind}
        log.info("job started", extra=extra)
        outcome = "ok"
        try:
            result = self._supervise(job, snap)
            outcome = "lost" if result is None else str(result)
            self._announce(job.study_id)
        except Exception as exc:
            over_budget = isinstance(exc, BudgetExceededError)
            outcome = "over_budget" if over_budget else "error"
            if isinstance(exc, BrokenProcessPool | FutureTimeout | BudgetExceededError):
                self.executor.reset()
            message = public_error(exc)
            # clients read ``message``; the log has the whole exception (the child's traceback as its cause)
            log.warning("job failed", extra=extra | {"error": message}, exc_info=exc)
            attempts = job.attempts if over_budget else self.settings.job_max_attempts  # a budget: no retry
            with write_session(self._write) as session:
                status = jobs.fail(session, job, message, max_attempts=attempts,
                                   backoff_seconds=self.settings.job_retry_backoff_seconds)
                self._changed(session, job.study_id)
                if status == "failed":
                    self._store_failure(session, job.study_id, snap.revision, message, job.pk,
                                        model_version=snap.model_version, kind=snap.kind)
                elif snap.kind == jobs.DESIGN:  # retried: the design waits again
                    designs.store_result(session, snap.revision, "queued", None, None, None, job.pk)
            self._announce(job.study_id)
        finally:
            if self.metrics:
                self.metrics.job_seconds.labels(outcome=outcome).observe(time.monotonic() - started)
            log.info("job finished", extra=extra | {"outcome": outcome,
                                                    "duration_ms": round(1000 * (time.monotonic() - started), 1)})

    def _supervise(self, job: jobs.ClaimedJob, plan: JobPlan) -> Any:
        """Run the job in the compute process; heartbeat while it runs. ``None`` if the claim was
        lost or we stop."""
        future = self.executor.submit_with_context(execute_job, job, plan, self.compute, self.diagnose)
        deadline = time.monotonic() + self.settings.job_timeout_seconds
        try:
            while True:
                try:
                    return future.result(timeout=min(self.settings.job_heartbeat_seconds, 1.0))
                except FutureTimeout:
                    pass
                self._check_budget(deadline)
                if self._stop.is_set():
                    self.executor.reset()
                    with write_session(self._write) as session:
                        jobs.release(session, job)
                    return None
                self._maybe_heartbeat(job)
                if job.pk in self._lost:
                    if future.done():  # the answer arrived meanwhile: it is the outcome
                        return future.result()
                    self.executor.reset()
                    return None
        finally:
            self._lost.discard(job.pk)
            self._last_beat.pop(job.pk, None)

    def _check_budget(self, deadline: float) -> None:
        """Raise :class:`BudgetExceededError` past the job's time budget or memory budget."""
        if time.monotonic() > deadline:
            raise BudgetExceededError(f"time budget exceeded: over {self.settings.job_timeout_seconds:g} s "
                                      "(job_timeout_seconds)")
        limit = self.settings.job_memory_limit_mb
        rss = self.executor.child_rss_mb() if limit else None
        if rss is not None and rss > limit:
            raise BudgetExceededError(f"memory budget exceeded: {rss:.0f} MB > {limit} MB (job_memory_limit_mb)")

    def _maybe_heartbeat(self, job: jobs.ClaimedJob) -> None:
        now = time.monotonic()
        if now - self._last_beat.get(job.pk, 0.0) < self.settings.job_heartbeat_seconds:
            return
        self._last_beat[job.pk] = now
        with write_session(self._write) as session:
            if not jobs.heartbeat(session, job):
                log.warning("job claim lost", extra={"job_id": job.pk})
                self._lost.add(job.pk)

    def _store_failure(self, session: Any, study_id: str, revision: int, message: str, job_pk: int,
                       model_version: int | None = None, kind: str = jobs.REIDENTIFY) -> None:
        if kind == jobs.DESIGN:
            designs.store_result(session, revision, "failed", None, {"field": "", "message": message}, None, job_pk)
            _requeue_designs(session, study_id)
            return
        if kind == jobs.DIAGNOSE:
            if model_version is None:
                model_version = store.model_version_of_revision(session, study_id, revision)
            if model_version is not None:
                store.put_diagnostics(session, study_id, model_version, revision, "failed", {"error": message},
                                      message, job_pk)
            return
        if model_version is None:
            study = store.get_study(session, study_id)
            model_version = study.model_version if study else 1
        existing = store.latest_estimate(session, study_id, model_version)
        if existing is not None and existing.revision >= revision and existing.status != "failed":
            return
        store.put_estimate(session, study_id, model_version, revision, "failed", {"error": message}, message, job_pk)


def run_worker(settings: Settings | None = None) -> None:
    """Run a worker process until SIGTERM/SIGINT (``igbt worker``)."""
    settings = settings or Settings()
    configure_logging(settings.log_level)
    engine = make_engine(settings.database_url)
    if settings.run_migrations:
        run_migrations(engine)
    worker = Worker(settings, engine=engine)

    def _stop(signum: int, _frame: Any) -> None:
        log.info("signal received, stopping", extra={"signal": signum})
        worker._stop.set()
        worker._wake.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        worker.run_forever()
    finally:
        worker.executor.shutdown()
        engine.dispose()


if __name__ == "__main__":
    run_worker()
