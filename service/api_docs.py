"""The interactive API documentation (``GET /docs``, Swagger UI) served from an installed package,
so that it works without internet.

FastAPI's own ``/docs`` loads its script and styles from a CDN: offline it is a blank page. This
route serves the same UI with the files of the installed ``fastapi-offline`` package (its
``static/`` folder: Swagger UI 5, which reads OpenAPI 3.1; the package is located, not imported),
under the dashboard's Content-Security-Policy: scripts, styles and connections of this origin only.
The page's start-up script is a file too (the CSP allows no inline script) and switches Swagger
UI's online validator off (it would call another host). ReDoc (FastAPI's ``/redoc``) is not
served: it loads its logo from another host and runs its search in a ``blob:`` worker, which the
CSP refuses.

* ``GET /docs``: Swagger UI on ``/openapi.json`` ("Try it out" sends requests to this service).
* ``GET /docs/static/{file}``: the UI's files (a fixed list) and the start-up script.
"""

from __future__ import annotations

import functools
import html
import importlib.util
from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, Response

from .dashboard import PAGE_HEADERS, vendor_file
from .errors import NotFoundError, UnavailableError

__all__ = ["ASSETS", "assets_dir", "router"]

#: the files of fastapi-offline's ``static/`` the pages load
ASSETS = ("swagger-ui-bundle.js", "swagger-ui.css", "favicon.png")

router = APIRouter(include_in_schema=False)

_SWAGGER_INIT = """// Swagger UI on this service's OpenAPI document (no inline script: the page's CSP forbids it)
window.addEventListener('load', () => {
  const node = document.getElementById('swagger-ui');
  window.ui = window.SwaggerUIBundle({
    url: node.dataset.openapiUrl,
    dom_id: '#swagger-ui',
    layout: 'BaseLayout',
    deepLinking: true,
    showExtensions: true,
    showCommonExtensions: true,
    validatorUrl: null,  // the online validator is another host
    presets: [window.SwaggerUIBundle.presets.apis, window.SwaggerUIBundle.SwaggerUIStandalonePreset],
  });
});
"""

_SCRIPTS = {"swagger-init.js": _SWAGGER_INIT}


def assets_dir() -> Path | None:
    """``static/`` of the installed ``fastapi-offline`` package (``None`` if it is not installed
    or lacks a file the pages load)."""
    spec = importlib.util.find_spec("fastapi_offline")
    if spec is None or not spec.submodule_search_locations:
        return None
    folder = Path(next(iter(spec.submodule_search_locations))) / "static"
    return folder if all((folder / name).is_file() for name in ASSETS) else None


@functools.lru_cache(maxsize=1)
def _package_version() -> str:
    try:
        from importlib.metadata import version

        return version("fastapi-offline")
    except Exception:
        return "0"


@router.get("/docs", response_class=HTMLResponse)
def swagger_ui(request: Request) -> HTMLResponse:
    """Swagger UI on ``/openapi.json``, from the installed package, under the dashboard's CSP."""
    if assets_dir() is None:
        raise UnavailableError("the API documentation UI is not installed on this server (pip install fastapi-offline)")
    root = html.escape(request.scope.get("root_path", "") or "")
    static, v = f"{root}/docs/static", _package_version()
    page = f"""<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{html.escape(request.app.title)} — API (Swagger UI)</title>
<link rel="icon" href="{static}/favicon.png?v={v}" type="image/png">
<link rel="stylesheet" href="{static}/swagger-ui.css?v={v}">
<script src="{static}/swagger-ui-bundle.js?v={v}" defer></script>
<script src="{static}/swagger-init.js?v={v}" defer></script>
</head>
<body>
<div id="swagger-ui" data-openapi-url="{root}/openapi.json"></div>
</body>
</html>
"""
    return HTMLResponse(page, headers=PAGE_HEADERS)


@router.get("/docs/static/{name}")
def asset(name: str, request: Request) -> Response:
    """The UI's files from the installed package, and the start-up script."""
    if name in _SCRIPTS:
        return Response(_SCRIPTS[name], media_type="text/javascript; charset=utf-8",
                        headers={"Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff"})
    folder = assets_dir()
    if name not in ASSETS:
        raise NotFoundError(f"no documentation file {name!r}", field="name")
    if folder is None:
        raise NotFoundError("the API documentation UI is not installed on this server (pip install fastapi-offline)")
    return vendor_file(request, folder / name)
