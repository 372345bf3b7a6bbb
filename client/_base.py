"""Everything :class:`~graspbandit.client.Client` and :class:`~graspbandit.client.AsyncClient`
share: configuration, request building, the retry policy, response and error
decoding, input coercion and the server-sent-events decoder. The two clients
add only the I/O (``httpx.Client`` or ``httpx.AsyncClient``, ``time.sleep`` or
``asyncio.sleep``).
"""

from __future__ import annotations

import email.utils
import json
import logging
import math
import random
import time
import urllib.parse
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any, TypeVar

import httpx
import numpy as np
import pydantic

from graspbandit.client.errors import (
    APIError,
    ProtocolError,
    ServerError,
    TransportError,
    error_for_status,
)
from graspbandit.client.models import (
    API_VERSION,
    Budget,
    ErrorBody,
    ErrorDetail,
    GenerateSpec,
    GPSpec,
    GraspIn,
    GridObservationsIn,
    JobCreate,
    JobOut,
    PointObservationsIn,
    ShapeCreate,
    ShapeOut,
    ShapeRef,
)

__all__ = [
    "DEFAULT_BASE_URL",
    "DEFAULT_TIMEOUT",
    "USE_CLIENT_DEFAULT",
    "BaseClient",
    "Call",
    "Retry",
    "SSEDecoder",
    "ServerSentEvent",
    "api_error",
    "build_job",
    "build_shape",
    "snapshot_from_event",
    "to_jsonable",
]

log = logging.getLogger("graspbandit.client")

M = TypeVar("M", bound=pydantic.BaseModel)

DEFAULT_BASE_URL = "http://127.0.0.1:8000"
DEFAULT_TIMEOUT = httpx.Timeout(60.0, connect=5.0)
"""60 s to read, write or get a pooled connection, 5 s to connect. Creating a
shape fits the GPIS on the server, the slowest ordinary call (seconds for a few
hundred training points on a busy laptop; pass ``timeout=`` for large ones)."""

STREAM_READ_TIMEOUT = 300.0
"""Longest silence tolerated on an event stream (a queued job sends nothing)."""

PLAN_READ_SLACK = 60.0
"""``plan`` waits ``budget.deadline_s`` plus this for the answer (no limit without a deadline)."""


class _UseClientDefault:
    def __repr__(self) -> str:
        return "USE_CLIENT_DEFAULT"


USE_CLIENT_DEFAULT: Any = _UseClientDefault()
"""Sentinel for ``timeout=``: use the client's own timeout (``None`` means no limit)."""

try:
    _VERSION = metadata.version("graspbandit")
except metadata.PackageNotFoundError:  # pragma: no cover - running from a bare checkout
    _VERSION = "0"
USER_AGENT = f"graspbandit-client/{_VERSION} httpx/{httpx.__version__}"


# ----------------------------------------------------------------------- retries
@dataclass(frozen=True)
class Retry:
    """When and how long to wait before sending a request again.

    A request is retried on a connection error (connect, connect timeout, pool
    timeout: the server never saw it) and on a status in ``statuses``. Errors
    after the request went out (read/write errors and timeouts, a dropped
    connection) are retried only for *replayable* requests: ``GET``, ``DELETE``
    and submits carrying an ``Idempotency-Key``.

    The n-th retry (n = 0, 1, …) waits ``min(backoff_max, backoff_factor·2ⁿ)``
    scaled by a uniform factor in ``[1 - jitter, 1]``, or exactly the server's
    ``Retry-After`` when it sent one. A ``Retry-After`` above ``retry_after_max``
    is not waited for: the error is raised at once, carrying ``retry_after``.

    Attributes
    ----------
    retries : int
        Retries after the first attempt (0 disables retrying).
    backoff_factor : float
        First wait, seconds.
    backoff_max : float
        Longest computed wait, seconds.
    jitter : float
        In [0, 1]: 0 waits exactly the computed backoff, 1 is "full jitter".
    statuses : frozenset of int
        Response statuses that are retried (502, 503, 504 by default; 429 is
        not: too many concurrent jobs do not end by waiting a second).
    retry_after_max : float
        Longest ``Retry-After`` honoured, seconds.
    """

    retries: int = 3
    backoff_factor: float = 0.5
    backoff_max: float = 30.0
    jitter: float = 0.5
    statuses: frozenset[int] = frozenset({502, 503, 504})
    retry_after_max: float = 120.0

    def __post_init__(self) -> None:
        if self.retries < 0:
            raise ValueError(f"retries must be >= 0, got {self.retries}")
        if self.backoff_factor < 0 or self.backoff_max < 0:
            raise ValueError("backoff_factor and backoff_max must be >= 0")
        if not 0.0 <= self.jitter <= 1.0:
            raise ValueError(f"jitter must be in [0, 1], got {self.jitter}")

    @classmethod
    def coerce(cls, value: int | Retry | None) -> Retry:
        if value is None:
            return cls(retries=0)
        if isinstance(value, Retry):
            return value
        return cls(retries=int(value))

    def backoff(self, attempt: int, rng: random.Random) -> float:
        """Seconds to wait before retry number ``attempt`` (0-based), without ``Retry-After``."""
        base = min(self.backoff_max, self.backoff_factor * 2.0**attempt)
        return base * (1.0 - self.jitter * rng.random())

    def after_response(
        self, attempt: int, response: httpx.Response, rng: random.Random
    ) -> float | None:
        """Seconds to wait before retrying after ``response``, or None to stop."""
        if attempt >= self.retries or response.status_code not in self.statuses:
            return None
        retry_after = parse_retry_after(response.headers.get("Retry-After"))
        if retry_after is None:
            return self.backoff(attempt, rng)
        return retry_after if retry_after <= self.retry_after_max else None

    def after_error(
        self, attempt: int, exc: httpx.TransportError, replayable: bool, rng: random.Random
    ) -> float | None:
        """Seconds to wait before retrying after a transport error, or None to stop."""
        if attempt >= self.retries:
            return None
        unsent = isinstance(exc, httpx.ConnectError | httpx.ConnectTimeout | httpx.PoolTimeout)
        return self.backoff(attempt, rng) if unsent or replayable else None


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


# ------------------------------------------------------------------------ inputs
def to_jsonable(value: Any) -> Any:
    """Turn numpy arrays and scalars, tuples and pydantic models into JSON types.

    Models are dumped without their ``None`` fields, so the server's defaults apply.
    """
    if isinstance(value, pydantic.BaseModel):
        return value.model_dump(mode="json", exclude_none=True)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if hasattr(value, "to_dict") and callable(value.to_dict):
        # The core's GridObservations/PointObservations (duck-typed: no import).
        return to_jsonable(value.to_dict())
    return value


def _observations(value: Any) -> GridObservationsIn | PointObservationsIn:
    if isinstance(value, GridObservationsIn | PointObservationsIn):
        return value
    return ShapeCreate.model_validate({"observations": to_jsonable(value)}).observations


def build_shape(observations: Any, gp: GPSpec | Mapping[str, Any] | None = None) -> ShapeCreate:
    """A :class:`ShapeCreate` from a wire model, a dict (numpy arrays allowed) or the
    core's observation objects; a :class:`ShapeCreate` passes through (``gp`` overrides)."""
    if isinstance(observations, ShapeCreate):
        if gp is None:
            return observations
        return ShapeCreate(
            observations=observations.observations, gp=GPSpec.model_validate(to_jsonable(gp))
        )
    if isinstance(observations, Mapping) and "observations" in observations:
        data = to_jsonable(observations)
        if gp is not None:
            data["gp"] = to_jsonable(gp)
        return ShapeCreate.model_validate(data)
    return ShapeCreate(
        observations=_observations(observations),
        gp=None if gp is None else GPSpec.model_validate(to_jsonable(gp)),
    )


def _shape_field(value: Any) -> ShapeRef | ShapeCreate:
    if isinstance(value, ShapeRef | ShapeCreate):
        return value
    if isinstance(value, str):
        return ShapeRef(id=value)
    if isinstance(value, ShapeOut):
        return ShapeRef(id=value.id)
    if isinstance(value, Mapping) and set(value) == {"id"}:
        return ShapeRef(id=value["id"])
    return build_shape(value)


def _grasps_field(value: Any) -> list[GraspIn]:
    if isinstance(value, np.ndarray):
        value = list(value)
    out = []
    for g in value:
        if isinstance(g, GraspIn):
            out.append(g)
        elif isinstance(g, Mapping):
            out.append(GraspIn.model_validate(to_jsonable(g)))
        else:
            out.append(GraspIn(lines=to_jsonable(g)))
    return out


def build_job(job: JobCreate | Mapping[str, Any] | None = None, **fields: Any) -> JobCreate:
    """A :class:`JobCreate` from a model or a dict, with keyword fields overriding.

    ``shape`` may be a shape id, a :class:`ShapeOut`/:class:`ShapeRef`, a
    :class:`ShapeCreate`, observations (model, dict or the core's object);
    ``grasps`` a list of :class:`GraspIn`, of ``(m, 2, 2)`` arrays or one
    ``(n, m, 2, 2)`` array; ``generate`` a :class:`GenerateSpec`, a dict or a
    count. Giving ``grasps`` drops the base job's ``generate`` and vice versa.
    Keyword fields that are ``None`` are ignored.

    Raises
    ------
    pydantic.ValidationError
        The job is invalid (the error names the field).
    """
    fields = {k: v for k, v in fields.items() if v is not None}
    if isinstance(job, JobCreate) and not fields:
        return job
    if job is None:
        data: dict[str, Any] = {}
    elif isinstance(job, JobCreate):
        data = dict(job)
        data = {k: v for k, v in data.items() if k in job.model_fields_set}
    else:
        data = dict(job)
    if "grasps" in fields:
        data.pop("generate", None)
    if "generate" in fields:
        data.pop("grasps", None)
    data.update(fields)
    if data.get("shape") is not None:
        data["shape"] = _shape_field(data["shape"])
    if data.get("grasps") is not None:
        data["grasps"] = _grasps_field(data["grasps"])
    generate = data.get("generate")
    if isinstance(generate, int) and not isinstance(generate, bool):
        data["generate"] = GenerateSpec(count=generate)
    if isinstance(data.get("budget"), Mapping):
        data["budget"] = Budget.model_validate(to_jsonable(data["budget"]))
    return JobCreate.model_validate(
        {k: v if isinstance(v, pydantic.BaseModel) else to_jsonable(v) for k, v in data.items()}
    )


def image_params(
    job: Any, top: int | None, grasps: Sequence[Any] | None, samples: int | None
) -> dict[str, Any]:
    """Query parameters of ``GET /v1/shapes/{id}/image.png``."""
    params: dict[str, Any] = {"top": top, "samples": samples}
    if job is not None:
        params["job"] = job if isinstance(job, str) else job.id
    if grasps is not None:
        plans = [g.model_dump(mode="json") for g in _grasps_field(grasps)]
        params["grasps"] = json.dumps(plans, separators=(",", ":"))
    return params


# ------------------------------------------------------------------------ events
@dataclass(frozen=True)
class ServerSentEvent:
    """One dispatched server-sent event (WHATWG HTML §9.2)."""

    event: str = "message"
    data: str = ""
    id: str | None = None
    retry: int | None = None

    def json(self) -> Any:
        return json.loads(self.data)


@dataclass
class SSEDecoder:
    """Incremental ``text/event-stream`` decoder: feed it lines (without their ends).

    ``decode(line)`` returns an event when ``line`` is the blank line that ends
    one, else None. Comment lines (``:``) are ignored; ``id`` persists across
    events as the last event id.
    """

    _event: str = ""
    _data: list[str] = field(default_factory=list)
    _retry: int | None = None
    last_event_id: str | None = None

    def decode(self, line: str) -> ServerSentEvent | None:
        if not line:
            if not self._data:
                self._event, self._retry = "", None
                return None
            event = ServerSentEvent(
                event=self._event or "message",
                data="\n".join(self._data),
                id=self.last_event_id,
                retry=self._retry,
            )
            self._event, self._data, self._retry = "", [], None
            return event
        if line.startswith(":"):
            return None
        name, _, value = line.partition(":")
        value = value.removeprefix(" ")
        if name == "data":
            self._data.append(value)
        elif name == "event":
            self._event = value
        elif name == "id":
            if "\0" not in value:
                self.last_event_id = value
        elif name == "retry" and value.isdigit():
            self._retry = int(value)
        return None


def snapshot_from_event(event: ServerSentEvent) -> JobOut | None:
    """The anytime result carried by an event, or None for events without one (pings).

    ``data`` is a :class:`JobOut` as JSON (or ``{"job": JobOut}``). An ``error``
    event carries an :class:`ErrorBody` and is raised as :class:`ServerError`.

    Raises
    ------
    ProtocolError
        ``data`` is not JSON, or looks like a job but does not validate.
    ServerError
        The server reported an error on the stream.
    """
    if not event.data.strip():
        return None
    try:
        payload = event.json()
    except ValueError as exc:
        raise ProtocolError(
            f"event {event.event!r} does not carry JSON: {event.data[:200]!r}"
        ) from exc
    if event.event == "error":
        body = _error_body(payload)
        raise ServerError(500, body.code, body.message, body.details)
    if isinstance(payload, dict) and isinstance(payload.get("job"), dict):
        payload = payload["job"]
    if not (isinstance(payload, dict) and "status" in payload and "id" in payload):
        return None
    try:
        return JobOut.model_validate(payload)
    except pydantic.ValidationError as exc:
        raise ProtocolError(f"event {event.event!r} is not a valid job snapshot: {exc}") from exc


# ---------------------------------------------------------------------- decoding
def _error_body(payload: Any, fallback: str = "error") -> ErrorBody:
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
    body = _error_body(payload, fallback=f"http_{status}")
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


# ---------------------------------------------------------------------- requests
@dataclass(frozen=True)
class Call:
    """One logical API call, before it becomes an ``httpx.Request`` (resent as is on retry)."""

    method: str
    url: str
    content: bytes | None = None
    params: dict[str, Any] | None = None
    headers: dict[str, str] = field(default_factory=dict)
    timeout: Any = USE_CLIENT_DEFAULT
    replayable: bool = False


class BaseClient:
    """Configuration and request building shared by both clients.

    Parameters
    ----------
    base_url : str
        Server root, e.g. ``"https://grasp.example.com"`` (API paths are
        ``/v1/...`` under it).
    api_key : str, optional
        Sent as ``Authorization: Bearer <api_key>``.
    timeout : httpx.Timeout, float or None
        Per-request limits (default :data:`DEFAULT_TIMEOUT`); None: no limit.
    retries : int, Retry or None
        Retry policy (default ``Retry(retries=3)``); an int sets the count;
        None or 0 never retries.
    headers : mapping, optional
        Extra headers on every request.
    """

    def __init__(
        self,
        base_url: str = DEFAULT_BASE_URL,
        api_key: str | None = None,
        *,
        timeout: httpx.Timeout | float | None = DEFAULT_TIMEOUT,
        retries: int | Retry | None = 3,
        headers: Mapping[str, str] | None = None,
    ) -> None:
        url = httpx.URL(base_url)
        if url.scheme not in ("http", "https") or not url.host:
            raise ValueError(f"base_url must be an absolute http(s) URL, got {base_url!r}")
        self.base_url = str(url).rstrip("/")
        self.api_key = api_key
        self.timeout = httpx.Timeout(timeout)
        self.retry = Retry.coerce(retries)
        self._headers = {
            "User-Agent": USER_AGENT,
            "Accept": "application/json",
            **dict(headers or {}),
        }
        if api_key:
            self._headers["Authorization"] = f"Bearer {api_key}"
        self._random = random.Random()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(base_url={self.base_url!r})"

    # -- building calls
    def _url(self, path: str) -> str:
        return self.base_url + path

    def _call(
        self,
        method: str,
        path: str,
        *,
        body: pydantic.BaseModel | None = None,
        params: Mapping[str, Any] | None = None,
        headers: Mapping[str, str] | None = None,
        timeout: Any = USE_CLIENT_DEFAULT,
        idempotency_key: str | None = None,
    ) -> Call:
        hdrs = dict(self._headers)
        content = None
        if body is not None:
            content = body.model_dump_json(exclude_none=True).encode()
            hdrs["Content-Type"] = "application/json"
        if idempotency_key is not None:
            hdrs["Idempotency-Key"] = idempotency_key
        hdrs.update(headers or {})
        query = {k: v for k, v in (params or {}).items() if v is not None} or None
        return Call(
            method=method,
            url=self._url(path),
            content=content,
            params=query,
            headers=hdrs,
            timeout=self.timeout if timeout is USE_CLIENT_DEFAULT else timeout,
            replayable=method in ("GET", "HEAD", "DELETE") or idempotency_key is not None,
        )

    def _submit_call(
        self,
        job: JobCreate,
        idempotency_key: str | None,
        path: str = f"/{API_VERSION}/jobs",
        timeout: Any = USE_CLIENT_DEFAULT,
    ) -> tuple[Call, str]:
        key = idempotency_key or uuid.uuid4().hex
        return self._call("POST", path, body=job, idempotency_key=key, timeout=timeout), key

    def _plan_timeout(self, job: JobCreate, timeout: Any) -> Any:
        if timeout is not USE_CLIENT_DEFAULT:
            return timeout
        deadline = job.budget.deadline_s
        read = (
            None if deadline is None else max(self.timeout.read or 0.0, deadline + PLAN_READ_SLACK)
        )
        return httpx.Timeout(
            self.timeout.connect, read=read, write=self.timeout.write, pool=self.timeout.pool
        )

    def _events_call(
        self, job_id: str, last_event_id: str | None, read_timeout: float | None
    ) -> Call:
        headers = {"Accept": "text/event-stream", "Cache-Control": "no-cache"}
        if last_event_id is not None:
            headers["Last-Event-ID"] = last_event_id
        read = STREAM_READ_TIMEOUT if read_timeout is None else read_timeout
        timeout = httpx.Timeout(
            self.timeout.connect, read=read, write=self.timeout.write, pool=self.timeout.pool
        )
        return self._call(
            "GET",
            f"/{API_VERSION}/jobs/{quote_id(job_id)}/events",
            headers=headers,
            timeout=timeout,
        )

    def _log_retry(self, call: Call, attempt: int, delay: float, why: str) -> None:
        log.warning(
            "%s %s: %s; retry %d/%d in %.2f s",
            call.method,
            call.url,
            why,
            attempt + 1,
            self.retry.retries,
            delay,
        )


def quote_id(value: str) -> str:
    """An id as one URL path segment (ids are opaque strings)."""
    if not isinstance(value, str) or not value:
        raise ValueError(f"not a valid id: {value!r}")
    return urllib.parse.quote(value, safe="")


class PollSchedule:
    """Waits between status polls: ``first``, growing by ``factor`` up to ``longest`` seconds."""

    def __init__(self, first: float = 0.1, factor: float = 1.5, longest: float = 2.0) -> None:
        self._next, self._factor, self._longest = first, factor, longest

    def next(self, remaining: float | None) -> float:
        wait = self._next
        self._next = min(self._longest, self._next * self._factor)
        return wait if remaining is None else max(0.0, min(wait, remaining))
