"""The web dashboard: the page at ``GET /``, its static files, Plotly from the installed ``plotly``
package, and two small helpers the page uses besides the public API.

* ``GET /`` (also ``/dashboard``): the page (plain HTML + ES modules, no build step).
* ``GET /dashboard/static/{file}``: the page's own files (a fixed list: what ``static/`` holds).
* ``GET /dashboard/vendor/plotly.min.js``: ``plotly/package_data/plotly.min.js`` of the installed
  ``plotly`` PyPI package (gzip when accepted), so the page needs no internet.
* ``GET /dashboard/events`` (read role): server-sent events, one ``state`` event
  ``{"revision", "model_version", "estimate_revision", "estimate_status", "estimate_created_at",
  "job_status", "diagnose_job", "model_versions", "design"}`` at the start and whenever it changes
  (``job_status``: the newest re-identification job; ``diagnose_job``: ``"<id>:<status>"`` of the
  newest diagnosis job, if any; ``design``: ``"<newest id>:<its status>:<count>:<finished>:<applied>"``
  of the study's designs — it changes when one is proposed, starts, finishes or is applied, so the
  page re-reads ``GET /design`` only then). A stream lasts at most
  ``IGBT_LONG_POLL_MAX_SECONDS`` (like a long-poll); the page reconnects.
* ``GET /dashboard/effects`` (read role): the effect library (``igbt_core.discovery.effects``) with the targets
  each effect applies to in the study's current model, for the page's "add an effect" form.

Everything the page shows comes from the key-scoped API with the key the user typed in (kept in
``sessionStorage``); these routes are not in the OpenAPI document.
"""

from __future__ import annotations

import functools
import gzip
import importlib.util
import json
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response, StreamingResponse
from sqlalchemy import func, select

from ..changes import DisconnectWatch
from ..db import read_session
from ..deps import ReadAuth, SettingsDep
from ..errors import NotFoundError, UnavailableError
from ..models import DesignRow, Estimate, Job, ModelVersion, Study

__all__ = ["CSP", "PAGE_HEADERS", "plotly_js_path", "router", "vendor_file"]

STATIC = Path(__file__).resolve().parent / "static"
_MEDIA = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8", ".svg": "image/svg+xml", ".png": "image/png", ".ico": "image/x-icon"}

#: The page loads only its own origin's files; Plotly needs inline styles (it injects them).
CSP = ("default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
       "connect-src 'self'; font-src 'self'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'")
PAGE_HEADERS = {"Content-Security-Policy": CSP, "Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff",
                 "Referrer-Policy": "no-referrer", "X-Frame-Options": "DENY"}
_HEARTBEAT_SECONDS = 15.0

router = APIRouter(tags=["dashboard"], include_in_schema=False)


def _static_files() -> dict[str, Path]:
    """``relative/path`` → file, for every servable file under ``static/`` (nothing else is served)."""
    return {p.relative_to(STATIC).as_posix(): p for p in sorted(STATIC.rglob("*"))
            if p.is_file() and p.suffix in _MEDIA and p.name != "index.html"}


FILES = _static_files()


def plotly_js_path() -> Path | None:
    """``plotly.min.js`` of the installed ``plotly`` package (``None`` if it is not installed). The
    package is located, not imported."""
    spec = importlib.util.find_spec("plotly")
    if spec is None or not spec.submodule_search_locations:
        return None
    path = Path(next(iter(spec.submodule_search_locations))) / "package_data" / "plotly.min.js"
    return path if path.is_file() else None


def _plotly_version() -> str:
    try:
        from importlib.metadata import version

        return version("plotly")
    except Exception:
        return "none"


@functools.lru_cache(maxsize=1)
def _index_html() -> str:
    html = (STATIC / "index.html").read_text(encoding="utf-8")
    return html.replace("{{PLOTLY_VERSION}}", _plotly_version())


@functools.lru_cache(maxsize=2)
def _gzipped(path: str, mtime: float) -> bytes:
    return gzip.compress(Path(path).read_bytes(), compresslevel=6, mtime=0)


@router.get("/", response_class=HTMLResponse)
@router.get("/dashboard", response_class=HTMLResponse)
def index() -> HTMLResponse:
    """The dashboard page."""
    return HTMLResponse(_index_html(), headers=PAGE_HEADERS)


@router.get("/dashboard/static/{name:path}")
def static_file(name: str) -> FileResponse:
    path = FILES.get(name)
    if path is None:
        raise NotFoundError(f"no dashboard file {name!r}", field="name")
    return FileResponse(path, media_type=_MEDIA[path.suffix],
                        headers={"Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff"})


def vendor_file(request: Request, path: Path, *, immutable: bool = True) -> Response:
    """A file of an installed package (gzip when accepted; cached for a year when the page asks for
    it with a version in the query)."""
    cache = "public, max-age=31536000, immutable" if immutable else "no-cache"
    headers = {"Cache-Control": cache, "Vary": "Accept-Encoding", "X-Content-Type-Options": "nosniff"}
    media = _MEDIA.get(path.suffix, "application/octet-stream")
    if path.suffix in (".js", ".css") and "gzip" in request.headers.get("accept-encoding", ""):
        body = _gzipped(str(path), path.stat().st_mtime)
        return Response(body, media_type=media, headers=headers | {"Content-Encoding": "gzip"})
    return FileResponse(path, media_type=media, headers=headers)


@router.get("/dashboard/vendor/plotly.min.js")
def plotly_js(request: Request) -> Response:
    """Plotly's bundle from the installed ``plotly`` package (cached for a year: the page asks for
    it with ``?v=<plotly version>``)."""
    path = plotly_js_path()
    if path is None:
        raise NotFoundError("the plotting library is not installed on this server (pip install plotly)")
    return vendor_file(request, path)


# ------------------------------------------------------------------------------------------ events
def study_state(request: Request, study_id: str) -> dict[str, Any]:
    """What the page follows: the data revision, the model version, the newest estimate and job and
    a summary of the designs (a few small columns, no estimate or design body)."""
    with read_session(request.app.state.read_sessions) as session:
        study = session.get(Study, study_id)
        assert study is not None
        est = session.execute(
            select(Estimate.revision, Estimate.status, Estimate.created_at)
            .where(Estimate.study_id == study_id, Estimate.model_version == study.model_version)
            .order_by(Estimate.revision.desc()).limit(1)).first()
        job = session.execute(select(Job.status).where(Job.study_id == study_id, Job.kind == "reidentify")
                              .order_by(Job.pk.desc()).limit(1)).scalar()
        diagnose = session.execute(select(Job.pk, Job.status).where(Job.study_id == study_id, Job.kind == "diagnose")
                                   .order_by(Job.pk.desc()).limit(1)).first()
        versions = session.execute(select(func.count()).select_from(ModelVersion)
                                   .where(ModelVersion.study_id == study_id)).scalar()
        return {"revision": study.revision, "model_version": study.model_version,
                "estimate_revision": est.revision if est else None, "estimate_status": est.status if est else None,
                "estimate_created_at": est.created_at.isoformat() if est and est.created_at else None,
                "job_status": job, "diagnose_job": f"{diagnose.pk}:{diagnose.status}" if diagnose else None,
                "model_versions": int(versions or 0), "design": _design_state(session, study_id)}


def _design_state(session: Any, study_id: str) -> str | None:
    """``"<newest pk>:<its status>:<count>:<finished>:<applied>"`` of the study's designs (``None``:
    none yet)."""
    count, finished, applied, newest = session.execute(
        select(func.count(), func.count(DesignRow.finished_at), func.count(DesignRow.applied_to),
               func.max(DesignRow.pk)).where(DesignRow.study_id == study_id)).one()
    if not count:
        return None
    status = session.execute(select(DesignRow.status).where(DesignRow.pk == newest)).scalar()
    return f"{newest}:{status}:{count}:{finished}:{applied}"


@router.get("/dashboard/events")
async def events(request: Request, principal: ReadAuth, settings: SettingsDep) -> StreamingResponse:
    """Server-sent events: ``state`` now and on every change, a comment line as heartbeat. Between
    changes the stream does nothing: it sleeps on the study's change feed (the streams of a study
    woken by one change read its state once between them)."""
    changes, flights, study_id = request.app.state.changes, request.app.state.flights, principal.study_id
    since = changes.version(study_id)
    first = await flights.run(("dashboard-state", study_id, since), study_state, request, study_id)
    lifetime = max(settings.long_poll_max_seconds, 1.0)

    async def stream() -> AsyncIterator[str]:
        nonlocal since
        last = first
        yield f"retry: 2000\nevent: state\ndata: {json.dumps(first)}\n\n"
        started = beat = time.monotonic()
        async with DisconnectWatch(request.receive) as client:
            while (now := time.monotonic()) < started + lifetime:
                timeout = min(started + lifetime, beat + _HEARTBEAT_SECONDS) - now
                await changes.wait(study_id, since, timeout, until=client.gone)
                if client.gone.is_set():
                    return
                version = changes.version(study_id)
                if version != since or changes.fallback_interval is not None:  # changed, or no one forwards changes
                    since = version
                    state = await flights.run(("dashboard-state", study_id, version), study_state, request, study_id)
                    if state != last:
                        last, beat = state, time.monotonic()
                        yield f"event: state\ndata: {json.dumps(state)}\n\n"
                        continue
                if time.monotonic() - beat >= _HEARTBEAT_SECONDS:
                    beat = time.monotonic()
                    yield ": heartbeat\n\n"

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


# ----------------------------------------------------------------------------------------- effects
@functools.lru_cache(maxsize=16)
def _library(spec_json: str) -> list[dict[str, Any]]:
    from igbt_core.discovery.effects import EFFECTS
    from igbt_core.models.spec import ModelSpec

    spec = ModelSpec.from_json(spec_json)
    return [{"name": e.name, "title": e.title, "description": e.description, "equation": e.equation,
             "kind": e.kind, "nested": e.nested, "targets": e.targets(spec)} for e in EFFECTS.values()]


def effect_library(request: Request, study_id: str) -> dict[str, Any]:
    with read_session(request.app.state.read_sessions) as session:
        study = session.get(Study, study_id)
        assert study is not None
        mv = session.execute(select(ModelVersion).where(ModelVersion.study_id == study_id,
                                                        ModelVersion.version == study.model_version)).scalar()
        assert mv is not None
        spec, version = dict(mv.spec), mv.version
    try:
        data = _library(json.dumps(spec))  # key order kept: rates are evaluated in order
    except ImportError:
        raise UnavailableError("the effect library (igbt_core) is not installed on this server") from None
    return {"model_version": version, "data": data, "count": len(data)}


@router.get("/dashboard/effects")
async def effects(request: Request, principal: ReadAuth) -> JSONResponse:
    """The effects of ``igbt_core.discovery.effects`` and the targets they apply to in the current model."""
    return JSONResponse(await run_in_threadpool(effect_library, request, principal.study_id))
