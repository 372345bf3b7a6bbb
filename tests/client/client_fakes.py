"""Test doubles for the client: a scripted server behind ``httpx.MockTransport``, a fake sleep."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from typing import Any

import httpx

from graspbandit.client import Retry

BASE = "http://graspbandit.test"

Handler = Callable[[httpx.Request], httpx.Response]


def job_json(
    job_id: str = "job-1", status: str = "running", samples: int = 0, **extra: Any
) -> dict[str, Any]:
    best = {"index": 3, "mean": 0.2 + samples * 1e-4, "ci": [0.1, 0.3], "pulls": samples}
    return {
        "id": job_id,
        "status": status,
        "samples": samples,
        "elapsed_s": samples / 100,
        "best": best,
        "active": 5,
        "top": [best],
        **extra,
    }


def sse(*events: dict[str, Any] | str, event: str | None = None) -> bytes:
    """A ``text/event-stream`` body: dicts become ``data:`` JSON, strings go verbatim."""
    out = []
    for i, e in enumerate(events):
        if isinstance(e, str):
            out.append(e)
            continue
        head = f"event: {event}\n" if event else ""
        out.append(f"{head}id: {i}\ndata: {json.dumps(e)}\n\n")
    return "".join(out).encode()


class Script:
    """Answers requests from a queue of responses (or handlers) and records them."""

    def __init__(self, responses: Iterable[httpx.Response | Handler | Exception] = ()) -> None:
        self.queue = list(responses)
        self.requests: list[httpx.Request] = []

    def add(self, *responses: httpx.Response | Handler | Exception) -> Script:
        self.queue.extend(responses)
        return self

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.requests.append(request)
        if not self.queue:
            raise AssertionError(f"unexpected request {request.method} {request.url}")
        item = self.queue.pop(0)
        if isinstance(item, Exception):
            raise item
        if callable(item) and not isinstance(item, httpx.Response):
            return item(request)
        return item


class FakeSleep:
    """Records the waits instead of sleeping and advances a fake monotonic clock by them."""

    def __init__(self) -> None:
        self.calls: list[float] = []
        self.now = 1000.0

    def clock(self) -> float:
        return self.now

    def __call__(self, seconds: float) -> None:
        self.calls.append(seconds)
        self.now += seconds


class AsyncFakeSleep(FakeSleep):
    async def __call__(self, seconds: float) -> None:  # type: ignore[override]
        self.calls.append(seconds)
        self.now += seconds


NO_JITTER = Retry(retries=3, backoff_factor=0.5, backoff_max=30.0, jitter=0.0)


class SyncASGITransport(httpx.BaseTransport):
    """A blocking transport onto an ASGI app that runs in an anyio blocking portal.

    ``httpx.ASGITransport`` is async only; this lets the blocking :class:`Client`
    talk to the real app in-process (the body is buffered, as ASGITransport does).
    """

    def __init__(self, app: Any, portal: Any) -> None:
        self._inner = httpx.ASGITransport(app=app)
        self._portal = portal

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        content = request.read()

        async def send() -> tuple[int, list[tuple[bytes, bytes]], bytes]:
            inner = httpx.Request(
                request.method,
                request.url,
                headers=request.headers,
                content=content,
                extensions=request.extensions,
            )
            response = await self._inner.handle_async_request(inner)
            body = await response.aread()
            return response.status_code, response.headers.raw, body

        status, headers, body = self._portal.call(send)
        return httpx.Response(status, headers=headers, content=body, request=request)
