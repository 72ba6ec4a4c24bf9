"""``/healthz`` (process up), ``/readyz`` (database reachable), ``/metrics`` (Prometheus)."""

from __future__ import annotations

import contextlib

from fastapi import APIRouter, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from sqlalchemy import text

from .. import store
from ..db import read_session
from ..metrics import CONTENT_TYPE
from ..schemas import HealthPublic, ReadyPublic

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=HealthPublic)
def healthz() -> HealthPublic:
    return HealthPublic(status="ok")


def _check_db(request: Request) -> int:
    with read_session(request.app.state.read_sessions) as session:
        session.execute(text("SELECT 1"))
        return store.queued_jobs(session)


@router.get("/readyz", response_model=ReadyPublic,
            responses={503: {"model": ReadyPublic, "description": "database unreachable"}})
async def readyz(request: Request) -> JSONResponse:
    compute = "available"  # igbt_core.estimation.online is a plain dependency: the app does not start without it
    try:
        await run_in_threadpool(_check_db, request)
    except Exception:
        return JSONResponse({"status": "unavailable", "database": "unreachable", "compute": compute}, 503)
    return JSONResponse({"status": "ready", "database": "ok", "compute": compute})


@router.get("/metrics", response_class=Response,
            responses={200: {"content": {"text/plain": {"example": "igbt_queue_depth 0.0\n"}},
                             "description": "Prometheus text format"}})
async def metrics(request: Request) -> Response:
    m = request.app.state.metrics
    with contextlib.suppress(Exception):  # the scrape still reports the other metrics
        m.queue_depth.set(await run_in_threadpool(_check_db, request))
    return Response(m.render(), media_type=CONTENT_TYPE)
