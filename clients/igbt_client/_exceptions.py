"""The client's error tree; one class per HTTP status family, mapped from the service's error body
``{"error": {"type", "message", "field", "details"}}``.

IgbtError
├── APIConnectionError            the request did not complete (refused, reset, dropped)
│   └── APITimeoutError           it timed out
├── APIStatusError                the server answered ≥ 400: .status_code .type .message .field .request_id
│   ├── BadRequestError           400  invalid_json, bad_request
│   ├── AuthenticationError       401  unauthorized
│   ├── PermissionDeniedError     403  forbidden
│   ├── NotFoundError             404  not_found
│   ├── ConflictError             409  already_exists, immutable_past, idempotency_conflict, no_estimate
│   ├── PayloadTooLargeError      413  payload_too_large
│   ├── UnprocessableEntityError  422  validation_error   (alias: ValidationError)
│   ├── RateLimitError            429
│   └── InternalServerError       ≥ 500  internal_error, unavailable, compute_timeout
├── APIResponseValidationError    a 2xx body that does not have the documented shape
└── WaitTimeoutError              ``estimate.wait`` ran out of time (.estimate: the last one seen)

Connection errors, timeouts, 429 and ≥ 500 are retried (see ``_retry``) before they are raised.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import httpx

if TYPE_CHECKING:
    from ._models import Diagnostics, Estimate

__all__ = [
    "APIConnectionError", "APIResponseValidationError", "APIStatusError", "APITimeoutError", "AuthenticationError",
    "BadRequestError", "ConflictError", "IgbtError", "InternalServerError", "NotFoundError", "PayloadTooLargeError",
    "PermissionDeniedError", "RateLimitError", "UnprocessableEntityError", "ValidationError", "WaitTimeoutError",
    "status_error",
]


class IgbtError(Exception):
    """Base of every error this client raises."""


class APIConnectionError(IgbtError):
    """The request did not complete; ``attempts`` were made (1 + retries)."""

    def __init__(self, message: str, *, request: httpx.Request | None = None, attempts: int = 1) -> None:
        super().__init__(message)
        self.request = request
        self.attempts = attempts


class APITimeoutError(APIConnectionError):
    """The request timed out (connect, read, write or pool)."""


class APIStatusError(IgbtError):
    """The server answered with status ≥ 400. ``type``, ``message`` and ``field`` come from the error
    body (``field`` is the dotted path to the fault, e.g. ``measurements[3].sigma``, or ``None``)."""

    def __init__(self, response: httpx.Response, *, type: str | None, message: str, field: str | None,
                 details: list[dict[str, Any]] | None = None, attempts: int = 1) -> None:
        self.response = response
        self.status_code = response.status_code
        self.type = type
        self.message = message
        self.field = field
        self.details = details
        self.request_id = response.headers.get("x-request-id")
        self.attempts = attempts
        where = f" (field: {field})" if field else ""
        super().__init__(f"{self.status_code} {type or 'error'}: {message}{where}")


class BadRequestError(APIStatusError):
    """400: the body is not JSON or the request is malformed."""


class AuthenticationError(APIStatusError):
    """401: missing, unknown or revoked API key."""


class PermissionDeniedError(APIStatusError):
    """403: the key's role (read < write < admin) is too low for this route."""


class NotFoundError(APIStatusError):
    """404: unknown route or experiment (or one of another study)."""


class ConflictError(APIStatusError):
    """409: conflicts with stored state; ``type`` says which (``already_exists``, ``immutable_past``, …)."""


class PayloadTooLargeError(APIStatusError):
    """413: body or batch too large (split the measurements into smaller requests)."""


class UnprocessableEntityError(APIStatusError):
    """422: a value is wrong; ``field`` names it."""


ValidationError = UnprocessableEntityError


class RateLimitError(APIStatusError):
    """429: too many requests (``Retry-After`` is respected by the retries)."""


class InternalServerError(APIStatusError):
    """≥ 500: a server bug, the database or compute engine unavailable, a prediction timed out."""


class APIResponseValidationError(IgbtError):
    """A successful response whose body does not have the documented shape."""

    def __init__(self, message: str, *, response: httpx.Response) -> None:
        super().__init__(message)
        self.response = response
        self.status_code = response.status_code


class WaitTimeoutError(IgbtError, TimeoutError):
    """Nothing ready within the timeout: no estimate reflecting ``min_revision`` (``estimate``: the
    last one seen), or a diagnosis still pending (``diagnostics``: the last answer)."""

    def __init__(self, message: str, *, min_revision: int | None, estimate: Estimate | None,
                 diagnostics: Diagnostics | None = None) -> None:
        super().__init__(message)
        self.min_revision = min_revision
        self.estimate = estimate
        self.diagnostics = diagnostics


_BY_STATUS: dict[int, type[APIStatusError]] = {
    400: BadRequestError, 401: AuthenticationError, 403: PermissionDeniedError, 404: NotFoundError,
    409: ConflictError, 413: PayloadTooLargeError, 422: UnprocessableEntityError, 429: RateLimitError,
}


def status_error(response: httpx.Response, *, attempts: int = 1) -> APIStatusError:
    """The exception for an error response (any body: a proxy's HTML page gives ``type=None``)."""
    type_: str | None = None
    field: str | None = None
    details: list[dict[str, Any]] | None = None
    message = response.reason_phrase or "error"
    try:
        body = response.json()
    except ValueError:
        body = None
        text = response.text.strip()
        if text:
            message = text[:200]
    if isinstance(body, dict) and isinstance(body.get("error"), dict):
        err = body["error"]
        type_ = err.get("type") if isinstance(err.get("type"), str) else None
        message = str(err.get("message") or message)
        field = err.get("field") if isinstance(err.get("field"), str) else None
        details = err.get("details") if isinstance(err.get("details"), list) else None
    cls = _BY_STATUS.get(response.status_code)
    if cls is None:
        cls = InternalServerError if response.status_code >= 500 else APIStatusError
    return cls(response, type=type_, message=message, field=field, details=details, attempts=attempts)
