"""What :class:`~graspbandit.client.Client` and :class:`~graspbandit.client.AsyncClient`
share: configuration, the client's state, and the building of calls.

A :class:`Call` is one API request before it becomes an ``httpx.Request``. An
*exchange* is a generator that yields the steps of one operation (a
:class:`Call` to send, a :class:`Sleep` to wait), is sent each call's response,
and returns the operation's result; it does no I/O itself. Each client runs
exchanges with its own loop (``_run``), blocking or awaited, so every decision
is written once (``graspbandit.client.endpoints``), as httpx keeps everything
but the I/O in its ``BaseClient``.
"""

from __future__ import annotations

import enum
import random
import time
import urllib.parse
import uuid
from collections.abc import Generator, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any, TypeVar

import httpx
import pydantic

from graspbandit.api.models import API_VERSION, JobCreate
from graspbandit.client.decoding import decode
from graspbandit.client.errors import ClientClosed
from graspbandit.client.retry import Retry

__all__ = [
    "DEFAULT_BASE_URL",
    "DEFAULT_TIMEOUT",
    "USE_CLIENT_DEFAULT",
    "BaseClient",
    "Call",
    "ClientState",
    "Exchange",
    "Sleep",
    "fetch",
    "quote_id",
]

T = TypeVar("T")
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


try:
    _VERSION = metadata.version("graspbandit")
except metadata.PackageNotFoundError:  # pragma: no cover - running from a bare checkout
    _VERSION = "0"
USER_AGENT = f"graspbandit-client/{_VERSION} httpx/{httpx.__version__}"


class ClientState(enum.Enum):
    """A client's life: usable until closed, never after (httpx's ``ClientState``)."""

    OPEN = "open"
    CLOSED = "closed"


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
    retried: bool = True  # False: sent once, whatever the retry policy


@dataclass(frozen=True)
class Sleep:
    """An exchange's step: wait this long before the next one."""

    seconds: float


Exchange = Generator[Call | Sleep, Any, T]
"""Yields steps, is sent each :class:`Call`'s read response, returns the result."""


def fetch(call: Call, model: type[M]) -> Exchange[M]:
    """The exchange of one call whose 2xx answer is a ``model``."""
    response = yield call
    return decode(response, model)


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
    transport : httpx.BaseTransport or httpx.AsyncBaseTransport, optional
        For tests (``httpx.MockTransport``) or custom networking.
    http_client : httpx.Client or httpx.AsyncClient, optional
        An existing pool to send through (e.g. Starlette's ``TestClient``); the
        caller keeps ownership and closes it.
    """

    _http_class: type[httpx.Client] | type[httpx.AsyncClient]  # the pool a client opens

    def __init__(
        self,
        base_url: str = DEFAULT_BASE_URL,
        api_key: str | None = None,
        *,
        timeout: httpx.Timeout | float | None = DEFAULT_TIMEOUT,
        retries: int | Retry | None = 3,
        headers: Mapping[str, str] | None = None,
        transport: Any = None,
        http_client: Any = None,
    ) -> None:
        if http_client is not None and transport is not None:
            raise ValueError("give either transport or http_client, not both")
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
        self._state = ClientState.OPEN
        self._owns_http = http_client is None
        self._http = http_client or self._http_class(timeout=self.timeout, transport=transport)
        self._clock = time.monotonic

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

    def _build(self, call: Call) -> httpx.Request:
        return self._http.build_request(
            call.method,
            call.url,
            content=call.content,
            params=call.params,
            headers=call.headers,
            timeout=call.timeout,
        )

    # -- state
    def _check_open(self) -> None:
        if self._state is ClientState.CLOSED:
            raise ClientClosed(
                f"this {type(self).__name__} is closed (close() or the end of its `with` "
                "block) and cannot send requests; create a new client"
            )

    def _retry_for(self, call: Call) -> Retry:
        return self.retry if call.retried else Retry(retries=0)


def quote_id(value: str) -> str:
    """An id as one URL path segment (ids are opaque strings)."""
    if not isinstance(value, str) or not value:
        raise ValueError(f"not a valid id: {value!r}")
    return urllib.parse.quote(value, safe="")
