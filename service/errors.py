"""Service errors and their one mapping to HTTP.

Every error leaves the service as ``{"error": {"type", "message", "field", "details"}}``;
``field`` is the dotted path to the fault (``measurements[3].sigma``) or null. No stack trace is
ever sent to a client.

ServiceError                        500 internal_error
├── BadRequestError                 400 bad_request
│   └── InvalidJSONError            400 invalid_json
├── UnauthorizedError               401 unauthorized
├── ForbiddenError                  403 forbidden
├── NotFoundError                   404 not_found
├── ConflictError                   409 conflict
│   ├── AlreadyExistsError          409 already_exists
│   ├── IdempotencyConflictError    409 idempotency_conflict
│   ├── ImmutablePastError          409 immutable_past
│   └── NoEstimateError             409 no_estimate
├── PayloadTooLargeError            413 payload_too_large
├── InputValidationError            422 validation_error
└── UnavailableError                503 unavailable
    └── ComputeTimeoutError         504 compute_timeout

Core errors for bad input (``igbt_core.errors.IgbtError``: ``SpecError``, ``ExpressionError``,
``ExperimentError``, ``ConfigError``, ``DatasetError``) become ``InputValidationError`` (422
``validation_error``) here and nowhere else: :func:`from_core_error` reads their ``field`` and
``message`` attributes (optionally under a prefix), and the app's handler does the same for one
that leaves a route. A 4xx names the field; no stack trace or server path is ever sent.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from igbt_core.errors import IgbtError

__all__ = [
    "AlreadyExistsError", "BadRequestError", "ComputeTimeoutError", "ConflictError", "ERROR_RESPONSES",
    "ForbiddenError", "IdempotencyConflictError", "ImmutablePastError", "InputValidationError", "InvalidJSONError",
    "NoEstimateError", "NotFoundError", "PayloadTooLargeError", "ServiceError", "UnauthorizedError",
    "UnavailableError", "error_body", "error_responses", "field_path", "from_core_error", "install_error_handlers",
]

log = logging.getLogger("igbt.service")


class ServiceError(Exception):
    status_code = 500
    type = "internal_error"

    def __init__(self, message: str = "internal error", *, field: str | None = None,
                 details: list[dict[str, Any]] | None = None, headers: dict[str, str] | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field
        self.details = details
        self.headers = headers


class BadRequestError(ServiceError):
    status_code, type = 400, "bad_request"


class InvalidJSONError(BadRequestError):
    type = "invalid_json"


class UnauthorizedError(ServiceError):
    status_code, type = 401, "unauthorized"


class ForbiddenError(ServiceError):
    status_code, type = 403, "forbidden"


class NotFoundError(ServiceError):
    status_code, type = 404, "not_found"


class ConflictError(ServiceError):
    status_code, type = 409, "conflict"


class AlreadyExistsError(ConflictError):
    type = "already_exists"


class IdempotencyConflictError(ConflictError):
    type = "idempotency_conflict"


class ImmutablePastError(ConflictError):
    type = "immutable_past"


class NoEstimateError(ConflictError):
    type = "no_estimate"


class PayloadTooLargeError(ServiceError):
    status_code, type = 413, "payload_too_large"


class InputValidationError(ServiceError):
    status_code, type = 422, "validation_error"


class UnavailableError(ServiceError):
    status_code, type = 503, "unavailable"


class ComputeTimeoutError(UnavailableError):
    status_code, type = 504, "compute_timeout"


def error_body(type_: str, message: str, field: str | None = None,
               details: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    err: dict[str, Any] = {"type": type_, "message": message, "field": field}
    if details:
        err["details"] = details
    return {"error": err}


def field_path(loc: Sequence[int | str], prefix: str = "") -> str | None:
    """``("body", "measurements", 3, "sigma")`` → ``"measurements[3].sigma"``."""
    parts = list(loc)
    if parts and parts[0] in ("body", "query", "path", "header", "cookie"):
        parts = parts[1:]
    out = prefix
    for p in parts:
        if isinstance(p, str) and p.startswith("(") and p.endswith(")"):
            continue  # the tag of a tagged union (``service.schemas.InputIn``), not a field
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += f".{p}" if out else str(p)
    return out or None


def from_core_error(exc: IgbtError, prefix: str = "") -> InputValidationError:
    """Map a core bad-input error to :class:`InputValidationError`: its ``message``, and its
    ``field`` (under ``prefix`` if given; ``None`` when the fault is the input as a whole)."""
    field = ".".join(p for p in (prefix, exc.field) if p) or None
    return InputValidationError(exc.message, field=field)


def _validation_details(exc: RequestValidationError) -> list[dict[str, Any]]:
    out = []
    for e in exc.errors():
        out.append({"field": field_path(e.get("loc", ())), "message": str(e.get("msg", "")), "type": e.get("type")})
    return out


async def _on_service_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ServiceError)
    return JSONResponse(error_body(exc.type, exc.message, exc.field, exc.details),
                        status_code=exc.status_code, headers=exc.headers)


async def _on_core_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, IgbtError)
    return await _on_service_error(request, from_core_error(exc))


async def _on_request_validation(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    details = _validation_details(exc)
    if any(d["type"] == "json_invalid" for d in details):
        first = next(d for d in details if d["type"] == "json_invalid")
        return JSONResponse(error_body("invalid_json", f"malformed JSON body: {first['message']}"), status_code=400)
    first = details[0] if details else {"field": None, "message": "invalid request"}
    message = f"{first['field']}: {first['message']}" if first["field"] else str(first["message"])
    return JSONResponse(error_body("validation_error", message, first["field"], details), status_code=422)


async def _on_http_exception(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    types = {400: "bad_request", 401: "unauthorized", 403: "forbidden", 404: "not_found",
             405: "method_not_allowed", 413: "payload_too_large", 415: "unsupported_media_type"}
    type_ = types.get(exc.status_code, "http_error")
    return JSONResponse(error_body(type_, str(exc.detail)), status_code=exc.status_code,
                        headers=getattr(exc, "headers", None))


async def _on_unhandled(request: Request, exc: Exception) -> JSONResponse:
    log.error("unhandled error", exc_info=exc, extra={"path": request.url.path, "method": request.method})
    return JSONResponse(error_body("internal_error", "internal server error"), status_code=500)


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(ServiceError, _on_service_error)
    app.add_exception_handler(IgbtError, _on_core_error)
    app.add_exception_handler(RequestValidationError, _on_request_validation)
    app.add_exception_handler(StarletteHTTPException, _on_http_exception)
    app.add_exception_handler(Exception, _on_unhandled)


def _resp(description: str, type_: str, message: str, field: str | None = None) -> dict[str, Any]:
    from .schemas import ErrorResponse

    return {
        "model": ErrorResponse,
        "description": description,
        "content": {"application/json": {"example": error_body(type_, message, field)}},
    }


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses=`` entries (with examples) for the given error status codes."""
    return {c: ERROR_RESPONSES[c] for c in codes}


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    400: _resp("Malformed JSON", "invalid_json", "malformed JSON body: Expecting value"),
    401: _resp("Missing or invalid API key", "unauthorized", "missing API key"),
    403: _resp("The key's role is not sufficient", "forbidden", "this route needs role 'write'"),
    404: _resp("Not found (or belongs to another study)", "not_found", "experiment 'AV9' not found", "experiment_id"),
    409: _resp("Conflicts with stored state", "immutable_past",
               "inputs before t=12.0 (the latest measurement) cannot change", "inputs.u_S[0]"),
    413: _resp("Body or batch too large", "payload_too_large", "request body larger than 1000000 bytes"),
    422: _resp("Invalid input; `field` names the fault", "validation_error",
               "measurements[3].sigma: Input should be greater than 0", "measurements[3].sigma"),
    503: _resp("Dependency unavailable", "unavailable", "database unreachable"),
}
