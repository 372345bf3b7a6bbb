"""JSON errors: every 4xx/5xx body is an :class:`~graspbandit.api.ErrorBody`.

One handler set maps

* request validation (pydantic)        → 422 ``invalid_request``, one detail per field;
* the core's :class:`ValidationError`  → 422 ``invalid_input``, naming the field;
* the service's domain errors (:mod:`graspbandit.service.faults`) → 413/422 limits,
  401, 404, 409, 429 and 503 with ``Retry-After`` (:func:`status_of`);
* :class:`HTTPProblem` (raised at the edge: routes, middleware) → its own status;
* Starlette's ``HTTPException``         → its status (404 unknown route, 405, ...);
* a store failure (``sqlite3.Error``, ``StoreError``) → 507 ``store_unavailable`` when
  the disk is full, else 503, with ``Retry-After``;
* anything else                        → 500 ``internal_error`` (logged, never bad input).

Field names are dotted request paths with list indices in brackets, e.g.
``body.shape.observations.sdf`` or ``body.grasps[3].lines``.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from graspbandit.api import ErrorBody, ErrorDetail
from graspbandit.service.faults import (
    InvalidRequest,
    JobConflict,
    LimitExceeded,
    NotFound,
    NotReady,
    RetryLater,
    Saturated,
    ServiceFault,
    TooManyJobs,
    Unauthorized,
)
from graspbandit.service.store import STORE_ERRORS, ActiveJobLimit, StoreError
from graspbandit.workers.errors import ValidationError

__all__ = [
    "ERROR_RESPONSES",
    "HTTPProblem",
    "field_prefix",
    "format_loc",
    "install_handlers",
    "status_of",
]

log = logging.getLogger(__name__)

# Union tags pydantic puts into locations; they are not request fields.
_TAGS_AFTER = {
    "shape": {"inline", "ref"},
    "observations": {"grid", "points"},
    "friction": {"value", "uniform", "normal"},
}

_CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    406: "not_acceptable",
    409: "conflict",
    413: "too_large",
    415: "unsupported_media_type",
    422: "invalid_request",
    429: "too_many_requests",
    503: "unavailable",
}


class HTTPProblem(StarletteHTTPException):
    """An error with an HTTP status, a stable ``code``, a message and field details.

    A Starlette ``HTTPException``, so it passes through FastAPI's body reading
    (the body-size limit raises it mid-stream) to its own handler.

    Parameters
    ----------
    status : int
    code : str
        Machine-readable, e.g. ``"limit_exceeded"``.
    message : str
    details : sequence of (field, reason)
    headers : dict, optional
        E.g. ``Retry-After`` for 429 and 503.
    """

    def __init__(
        self,
        status: int,
        code: str,
        message: str,
        details: Sequence[tuple[str, str]] = (),
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(status_code=status, detail=message, headers=headers)
        self.status = status
        self.code = code
        self.message = message
        self.details = list(details)
        self.headers = headers or {}

    def body(self) -> ErrorBody:
        return ErrorBody(
            code=self.code,
            message=self.message,
            details=[ErrorDetail(field=f, reason=r) for f, r in self.details],
        )

    @classmethod
    def limit(cls, status: int, field: str, reason: str) -> HTTPProblem:
        return cls(status, "limit_exceeded", f"{field}: {reason}", [(field, reason)])

    @classmethod
    def of(cls, fault: ServiceFault) -> HTTPProblem:
        """The HTTP form of a domain error: status, body and headers."""
        headers: dict[str, str] | None = None
        if isinstance(fault, RetryLater):
            headers = {"Retry-After": str(fault.retry_after)}
        elif isinstance(fault, Unauthorized):
            headers = {"WWW-Authenticate": "Bearer"}
        return cls(status_of(fault), fault.code, fault.message, fault.details, headers)


_STATUS_OF_FAULT: tuple[tuple[type[ServiceFault], int], ...] = (
    (InvalidRequest, 422),
    (NotFound, 404),
    (Unauthorized, 401),
    (JobConflict, 409),
    (TooManyJobs, 429),
    (NotReady, 503),
    (Saturated, 503),
)


def status_of(fault: ServiceFault) -> int:
    """The HTTP status of a domain error (413 for a size limit, 422 for a value limit)."""
    if isinstance(fault, LimitExceeded):
        return 413 if fault.size else 422
    for cls, status in _STATUS_OF_FAULT:
        if isinstance(fault, cls):
            return status
    return 500


def format_loc(loc: Sequence[Any]) -> str:
    """A pydantic error location as a dotted field name (tags dropped, indices bracketed)."""
    out = ""
    prev: Any = None
    for part in loc:
        if isinstance(prev, str) and part in _TAGS_AFTER.get(prev, ()):
            prev = None  # a tag is skipped once; "points.points" keeps the field
            continue
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
        prev = part
    return out


@contextlib.contextmanager
def field_prefix(prefix: str) -> Iterator[None]:
    """Re-raise core :class:`ValidationError` with ``prefix.`` before its field."""
    try:
        yield
    except ValidationError as exc:
        raise ValidationError(
            f"{prefix}.{exc.field}" if prefix else exc.field, exc.reason
        ) from None


def _response(status: int, body: ErrorBody, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse(body.model_dump(mode="json"), status_code=status, headers=headers)


async def _request_validation(_: Request, exc: RequestValidationError) -> JSONResponse:
    details = []
    for err in exc.errors():
        reason = str(err.get("msg", "invalid"))
        reason = reason.removeprefix("Value error, ").removeprefix("Assertion failed, ")
        details.append(ErrorDetail(field=format_loc(err.get("loc", ())), reason=reason))
    first = details[0] if details else None
    message = f"{first.field}: {first.reason}" if first else "invalid request"
    if len(details) > 1:
        message += f" (and {len(details) - 1} more)"
    return _response(422, ErrorBody(code="invalid_request", message=message, details=details))


async def _core_validation(_: Request, exc: ValidationError) -> JSONResponse:
    return _response(
        422,
        ErrorBody(
            code="invalid_input",
            message=str(exc),
            details=[ErrorDetail(field=exc.field, reason=exc.reason)],
        ),
    )


async def _problem(_: Request, exc: HTTPProblem) -> JSONResponse:
    return _response(exc.status, exc.body(), exc.headers)


async def _fault(_: Request, exc: ServiceFault) -> JSONResponse:
    problem = HTTPProblem.of(exc)
    return _response(problem.status, problem.body(), problem.headers)


async def _http_exception(_: Request, exc: StarletteHTTPException) -> JSONResponse:
    message = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    return _response(
        exc.status_code,
        ErrorBody(code=_CODES.get(exc.status_code, "error"), message=message),
        dict(exc.headers or {}),
    )


def store_unavailable(exc: Exception) -> tuple[int, str]:
    """HTTP status and message for a store failure: 507 when full, else 503."""
    if isinstance(exc, StoreError):
        return (507 if exc.full else 503), exc.message
    text = str(exc)
    if "full" in text.lower():
        return 507, f"the job store is full ({text}); free disk space"
    return 503, f"the job store is unavailable ({type(exc).__name__}: {text})"


async def _store_error(request: Request, exc: Exception) -> JSONResponse:
    status, message = store_unavailable(exc)
    log.error("store error on %s %s: %s", request.method, request.url.path, exc)
    return _response(
        status, ErrorBody(code="store_unavailable", message=message), {"Retry-After": "5"}
    )


async def _active_limit(request: Request, exc: ActiveJobLimit) -> JSONResponse:
    # The per-key limit as the store counts it: every replica's jobs of the key.
    retry = str(request.app.state.settings.retry_after_s)
    message = (
        f"this key already has {exc.active} queued or running jobs (the limit is "
        f"{exc.limit}); wait for one to finish"
    )
    return _response(429, ErrorBody(code="too_many_jobs", message=message), {"Retry-After": retry})


async def _unhandled(request: Request, exc: Exception) -> JSONResponse:
    log.exception("unhandled error on %s %s", request.method, request.url.path)
    return _response(
        500, ErrorBody(code="internal_error", message=f"internal error ({type(exc).__name__})")
    )


def install_handlers(app: FastAPI) -> None:
    """Register the handler set on ``app``."""
    app.add_exception_handler(RequestValidationError, _request_validation)
    app.add_exception_handler(ValidationError, _core_validation)
    app.add_exception_handler(HTTPProblem, _problem)
    app.add_exception_handler(ServiceFault, _fault)
    app.add_exception_handler(StarletteHTTPException, _http_exception)
    app.add_exception_handler(ActiveJobLimit, _active_limit)
    for store_error in STORE_ERRORS:
        app.add_exception_handler(store_error, _store_error)
    app.add_exception_handler(Exception, _unhandled)


def _described(description: str) -> dict[str, Any]:
    return {"model": ErrorBody, "description": description}


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    401: _described("missing or unknown API key"),
    404: _described("no such resource (or it belongs to another key)"),
    413: _described("a size limit was exceeded"),
    422: _described("invalid input: the fields and reasons are in 'details'"),
}
"""OpenAPI ``responses`` shared by every authenticated route."""
