"""The app factory ``create_app(settings)`` and ``run_server(settings)``."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from starlette.middleware.gzip import GZipMiddleware

from . import jobs
from .admin import ensure_study
from .changes import ChangeFeed, PgListener, SingleFlight, SqliteWatcher
from .compute import default_config
from .db import is_sqlite, make_engine, make_sessionmaker, run_migrations
from .errors import install_error_handlers
from .estimates import GZIP_MIN_BYTES, EstimateCache
from .executor import ComputeExecutor
from .ingest import GroupCommitter
from .logs import configure_logging
from .metrics import Metrics
from .middleware import BodyLimitMiddleware, RequestLogMiddleware, header_timeout_protocol
from .routes import design, diagnostics, estimate, experiments, health, measurements, model, petab, study
from .settings import Settings, is_loopback
from .validation import ModelCache
from .worker import Worker

__all__ = ["create_app", "run_server", "server_options"]

log = logging.getLogger("igbt.service")

DESCRIPTION = """Online re-identification of bioprocess ODE models (identifiability-guided bound tightening).

Post cultivations and measurements as they arrive; workers re-identify the model in the background;
`GET /estimate?min_revision=R&wait=S` returns parameters, uncertainty and predicted trajectories.
Every error is `{"error": {"type", "message", "field"}}`. Authenticate with `Authorization: Bearer <key>`
or `X-API-Key: <key>`; a key sees only its own study."""

TAGS = [
    {"name": "experiments", "description": "Cultivations: initial state, inputs (feeds), constants."},
    {"name": "measurements", "description": "Durable, idempotent ingest of measured outputs."},
    {"name": "estimate", "description": "The current estimate (long-poll) and predictions."},
    {"name": "model", "description": "The study's model, its versions with their error history, adding effects."},
    {"name": "diagnostics", "description": "Where the model fails and which physical effect is missing."},
    {"name": "study", "description": "The caller's study and its API keys."},
    {"name": "health", "description": "Liveness, readiness, Prometheus metrics."},
]


def create_app(settings: Settings | None = None) -> FastAPI:
    """The FastAPI app: migrates the database, wires routers, middleware and error handlers, and
    (``settings.inprocess_worker``) runs a worker thread while the app is served."""
    settings = settings or Settings()
    if settings.no_auth and not is_loopback(settings.host):  # Settings also refuses this
        raise ValueError("no_auth is refused unless host is a loopback address")
    configure_logging(settings.log_level)
    engine = make_engine(settings.database_url)
    if settings.run_migrations:
        run_migrations(engine)
    read_sessions, write_sessions = make_sessionmaker(engine)
    metrics = Metrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        listener = PgListener(settings.database_url, app.state.changes).start() if not is_sqlite(engine) else None
        app.state.pg_listener = listener
        # SQLite: a change made by another process (a separate `igbt worker`) reaches the waiters through this
        watcher = (SqliteWatcher(engine, read_sessions, app.state.changes, settings.long_poll_interval_seconds).start()
                   if is_sqlite(engine) and engine.url.database not in (None, "", ":memory:") else None)
        if listener is not None or watcher is not None:  # other processes' changes are forwarded: no re-reads
            app.state.changes.fallback_interval = None
        if settings.inprocess_worker:
            # two lanes when diagnosis has its own: a long diagnosis (or design) never delays re-identification
            lanes: list[tuple[str, ...] | None] = (
                [(jobs.REIDENTIFY,), (jobs.DIAGNOSE, jobs.DESIGN)] if settings.inprocess_diagnosis_lane else [None])
            def on_change(study_id: str) -> None:  # a job's state changed (claimed, stored, failed)
                app.state.changes.notify(study_id)
                for w in app.state.workers:  # a diagnosis may wait for that re-identification
                    if w.kinds is not None and jobs.DIAGNOSE in w.kinds:
                        w.wake()

            app.state.workers = [Worker(settings, engine=engine, metrics=metrics, on_change=on_change, kinds=kinds)
                                 for kinds in lanes]
            app.state.worker = app.state.workers[0]
            for w in app.state.workers:
                w.start()
        try:
            yield
        finally:
            if listener is not None:
                listener.stop()
            if watcher is not None:
                watcher.stop()
            app.state.changes.fallback_interval = settings.long_poll_interval_seconds
            for w in app.state.workers:
                w.stop()
            app.state.workers, app.state.worker = [], None
            app.state.predictor.shutdown()
            app.state.committer.close()
            engine.dispose()

    # /docs: served by service.api_docs from an installed package (FastAPI's own loads a CDN); no /redoc
    app = FastAPI(title="igbt", version="0.1.0", description=DESCRIPTION, openapi_tags=TAGS, lifespan=lifespan,
                  docs_url=None, redoc_url=None)
    app.state.settings = settings
    app.state.engine = engine
    app.state.read_sessions = read_sessions
    app.state.write_sessions = write_sessions
    app.state.metrics = metrics
    app.state.worker = None
    app.state.workers = []
    # until the lifespan starts a listener (PostgreSQL) or watcher (SQLite), waiters re-read at this interval
    app.state.changes = ChangeFeed(fallback_interval=settings.long_poll_interval_seconds)
    app.state.flights = SingleFlight()  # waiters woken by one change read the store once
    app.state.estimate_cache = EstimateCache()  # serialised estimates, one per study
    # what the app owns (no module-level registries): the predictor's compute process, the group
    # committer of measurement ingest, and the cache of parsed specs
    app.state.predictor = ComputeExecutor(settings.compute_isolation)
    app.state.committer = GroupCommitter(write_sessions)
    app.state.models = ModelCache()
    app.state.default_study_id = (
        ensure_study(write_sessions, settings.default_study_name, default_config()) if settings.no_auth else None
    )
    install_error_handlers(app)
    for module in (experiments, measurements, petab, estimate, model, diagnostics, design, study, health):
        app.include_router(module.router)
    app.include_router(__import__(f"{__package__}.dashboard", fromlist=["router"]).router)  # GET / (dashboard)
    app.include_router(__import__(f"{__package__}.api_docs", fromlist=["router"]).router)  # GET /docs
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes,
                       timeout=settings.request_body_timeout_seconds)
    # large answers compressed (in a thread); event streams and already-compressed answers pass as they are
    app.add_middleware(GZipMiddleware, minimum_size=GZIP_MIN_BYTES, compresslevel=6)
    app.add_middleware(RequestLogMiddleware, metrics=metrics)
    return app


def server_options(settings: Settings) -> dict[str, Any]:
    """uvicorn's options for ``settings``: slow request headers time out (408, see
    :func:`service.middleware.header_timeout_protocol`), at most ``max_connections`` concurrent
    connections (kept below the open-file limit), a listen backlog to match."""
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    limit = settings.max_connections
    if soft != resource.RLIM_INFINITY and limit > soft - 64:  # the database, logs and compute pipes need some
        limit = max(soft - 64, 1)
        log.warning("max_connections lowered to the open-file limit", extra={"max_connections": limit, "nofile": soft})
    return {"host": settings.host, "port": settings.port, "log_config": None, "access_log": False,
            "http": header_timeout_protocol(settings.request_header_timeout_seconds),
            "limit_concurrency": limit, "backlog": min(max(limit, 128), 4096)}


def run_server(settings: Settings | None = None) -> None:
    """Serve the API with uvicorn on ``settings.host:settings.port`` (``igbt serve``)."""
    import uvicorn

    settings = settings or Settings()
    app = create_app(settings)
    log.info("serving", extra={"host": settings.host, "port": settings.port, "no_auth": settings.no_auth})
    uvicorn.run(app, **server_options(settings), timeout_graceful_shutdown=10)
