"""Response and error decoding: an ``httpx.Response`` into a wire model or a typed error."""

from __future__ import annotations

import email.utils
import math
import time
from typing import Any, TypeVar

import httpx
import pydantic

from graspbandit.api.models import ErrorBody, ErrorDetail
from graspbandit.client.errors import APIError, ProtocolError, TransportError, error_for_status

__all__ = ["api_error", "decode", "error_body", "parse_retry_after", "transport_error"]

M = TypeVar("M", bound=pydantic.BaseModel)


def error_body(payload: Any, fallback: str = "error") -> ErrorBody:
    if isinstance(payload, dict):
        if isinstance(payload.get("error"), dict):
            payload = payload["error"]
        if "code" in payload and "message" in payload:
            try:
                return ErrorBody.model_validate(payload)
            except pydantic.ValidationError:
                pass
        detail = payload.get("detail")
        if isinstance(detail, str):
            return ErrorBody(code=fallback, message=detail)
        if isinstance(detail, list):  # FastAPI's default validation error shape
            details = [
                ErrorDetail(
                    field=".".join(str(p) for p in d.get("loc", ())), reason=str(d.get("msg", ""))
                )
                for d in detail
                if isinstance(d, dict)
            ]
            return ErrorBody(code="validation_error", message="invalid request", details=details)
    return ErrorBody(code=fallback, message=str(payload)[:500] if payload is not None else "")


def api_error(response: httpx.Response) -> APIError:
    """The typed exception for an error response (its body must have been read)."""
    status = response.status_code
    try:
        payload = response.json()
    except ValueError:
        payload = response.text.strip() or None
    body = error_body(payload, fallback=f"http_{status}")
    message = body.message or response.reason_phrase
    return error_for_status(status)(
        status,
        body.code,
        message,
        body.details,
        retry_after=parse_retry_after(response.headers.get("Retry-After")),
        request_id=response.headers.get("X-Request-ID"),
    )


def decode(response: httpx.Response, model: type[M]) -> M:
    """Validate a read 2xx response as ``model``; raise the typed error otherwise."""
    if response.is_error:
        raise api_error(response)
    try:
        return model.model_validate_json(response.content)
    except pydantic.ValidationError as exc:
        raise ProtocolError(
            f"{response.request.method} {response.request.url.path} answered "
            f"{response.status_code} with a body that is not a "
            f"{model.__name__}: {exc}"
        ) from exc


def transport_error(
    request: httpx.Request, exc: httpx.TransportError, attempts: int = 1
) -> TransportError:
    tries = f" (after {attempts} attempts)" if attempts > 1 else ""
    detail = str(exc) or "no detail"
    return TransportError(f"{request.method} {request.url}: {type(exc).__name__}: {detail}{tries}")


def parse_retry_after(value: str | None, now: float | None = None) -> float | None:
    """``Retry-After`` (delta-seconds or an HTTP date) in seconds from now, or None."""
    if value is None:
        return None
    value = value.strip()
    try:
        seconds = float(value)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError):
            return None
        seconds = when.timestamp() - (time.time() if now is None else now)
    return max(0.0, seconds) if math.isfinite(seconds) else None
