"""The asyncio client: :class:`AsyncClient` and its job handle :class:`AsyncJob`.

:class:`~graspbandit.client.Client`'s methods, awaited. Only I/O lives here;
the methods and decisions are shared (see :mod:`graspbandit.client.endpoints`).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from types import TracebackType
from typing import Any

import httpx

from graspbandit.api.models import JobOut
from graspbandit.client._base import (
    Call,
    ClientState,
    Exchange,
    Sleep,
)
from graspbandit.client.decoding import api_error, transport_error
from graspbandit.client.endpoints import Endpoints, JobHandle
from graspbandit.client.errors import TransportError
from graspbandit.client.retry import Attempts
from graspbandit.client.sse import SSEDecoder, snapshot_from_event

__all__ = ["AsyncClient", "AsyncJob"]


class AsyncJob(JobHandle):
    """A handle on one job of an :class:`AsyncClient` (see :class:`JobHandle`); awaited."""

    client: AsyncClient

    async def wait(self, timeout: float | None = None, *, stream: bool = False) -> JobOut:
        """Wait until the job stops; return its final result (see :meth:`Job.wait`)."""
        if not stream:
            return await self.client._run(self._poll(timeout))
        async for snap in self.stream(timeout=timeout):  # noqa: B007 - ends on the final one
            pass
        return snap

    async def stream(self, timeout: float | None = None) -> AsyncIterator[JobOut]:
        """Yield anytime snapshots until the job stops (see :meth:`Job.stream`)."""
        plan = self._reconnect(timeout)
        while True:
            plan.check_time(self.last)
            error: TransportError | None = None
            try:
                async with contextlib.aclosing(
                    self.client.stream_job(
                        self.id, last_event_id=plan.last_event_id, read_timeout=plan.remaining()
                    )
                ) as events:
                    async for snap, event_id in events:
                        yield self._seen_event(plan, snap, event_id)
                        if snap.done:
                            return
                        plan.check_time(snap)
            except TransportError as exc:
                plan.check_time(self.last, cause=exc)
                error = exc
            # Ended or broke before the job did: completed from the status, or reopened.
            if (snap := await self.status()).done:
                yield snap
                return
            await self.client._sleep(plan.backoff(snap, error))


class AsyncClient(Endpoints):
    """An asyncio graspbandit API client: :class:`~graspbandit.client.Client`'s methods, awaited.

    Use it as an async context manager (or await :meth:`aclose`) so the
    connection pool it opens is closed; a closed client raises
    :class:`ClientClosed` if used again.

    Parameters
    ----------
    base_url, api_key, timeout, retries, headers, transport, http_client
        See :class:`~graspbandit.client._base.BaseClient` (``transport`` and
        ``http_client`` are httpx.AsyncBaseTransport / httpx.AsyncClient).

    Examples
    --------
    >>> async with AsyncClient("http://127.0.0.1:8000", api_key="k") as client:  # doctest: +SKIP
    ...     job = await client.submit(shape=shape.id, generate=50, budget={"samples": 5000})
    ...     async for snap in job.stream():
    ...         print(snap.samples, snap.best)
    """

    _http_class = httpx.AsyncClient
    _job_handle = AsyncJob
    _sleep = staticmethod(asyncio.sleep)

    # -- lifecycle
    async def aclose(self) -> None:
        """Close the connection pool (only if this client opened it); the client is done."""
        self._state = ClientState.CLOSED
        if self._owns_http:
            await self._http.aclose()

    async def __aenter__(self) -> AsyncClient:
        self._check_open()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.aclose()

    # -- I/O
    async def _run(self, exchange: Exchange[Any]) -> Any:
        reply: httpx.Response | None = None
        while True:
            try:
                step = exchange.send(reply)
            except StopIteration as done:
                return done.value
            reply = None
            if isinstance(step, Sleep):
                await self._sleep(step.seconds)
            else:
                reply = await self._send(step)

    async def _send(self, call: Call, *, stream: bool = False) -> httpx.Response:
        self._check_open()
        request = self._build(call)
        attempts = Attempts(self._retry_for(call), request, call.replayable, self._random)
        while True:
            try:
                response = await self._http.send(request, stream=stream)
            except httpx.TransportError as exc:
                await self._sleep(attempts.after_error(exc))
                continue
            if (delay := attempts.after_response(response)) is None:
                return response
            await response.aclose()
            await self._sleep(delay)

    # -- streams
    async def iter_jobs(
        self, *, limit: int | None = None, status: str | None = None
    ) -> AsyncIterator[JobOut]:
        """Every job of the caller, following ``next_cursor`` page by page."""
        cursor = None
        while True:
            page = await self.list_jobs(limit=limit, cursor=cursor, status=status)
            for item in page.items:
                yield item
            if not (cursor := page.next_cursor):
                return

    async def stream_job(
        self, job_id: str, *, last_event_id: str | None = None, read_timeout: float | None = None
    ) -> AsyncIterator[tuple[JobOut, str | None]]:
        """One connection to ``GET /v1/jobs/{id}/events``: ``(snapshot, event id)`` pairs
        until the server closes it. Prefer :meth:`AsyncJob.stream`, which reconnects."""
        call = self._events_call(job_id, last_event_id, read_timeout)
        response = await self._send(call, stream=True)
        try:
            if response.is_error:
                await response.aread()
                raise api_error(response)
            decoder = SSEDecoder()
            try:
                async for line in response.aiter_lines():
                    if (event := decoder.decode(line)) and (snap := snapshot_from_event(event)):
                        yield snap, event.id
            except httpx.TransportError as exc:
                raise transport_error(response.request, exc) from exc
        finally:
            await response.aclose()
