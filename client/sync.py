"""The blocking client: :class:`Client` and its job handle :class:`Job`.

Only I/O lives here: sending, sleeping and reading event streams. The API's
methods and every decision (retry, polling, reconnection) are shared with
:mod:`graspbandit.client.aio` (see :mod:`graspbandit.client.endpoints`).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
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

__all__ = ["Client", "Job"]


class Job(JobHandle):
    """A handle on one job of a :class:`Client` (see :class:`JobHandle`)."""

    client: Client

    def wait(self, timeout: float | None = None, *, stream: bool = False) -> JobOut:
        """Block until the job stops; return its final result (whatever its status).

        Polls ``GET /v1/jobs/{id}`` at growing intervals (0.1 s up to 2 s), or
        follows the event stream with ``stream=True``.

        Raises
        ------
        JobTimeout
            ``timeout`` seconds passed first (the job keeps running).
        """
        if not stream:
            return self.client._run(self._poll(timeout))
        for snap in self.stream(timeout=timeout):  # noqa: B007 - ends on the final one
            pass
        return snap

    def stream(self, timeout: float | None = None) -> Iterator[JobOut]:
        """Yield anytime snapshots from the event stream until the job stops.

        The last snapshot yielded is the final one (``snap.done``). A dropped
        stream is reopened (with ``Last-Event-ID``) under the client's retry
        policy (:class:`~graspbandit.client.waits.Reconnect`); a stream that
        closes early is completed from ``GET /v1/jobs/{id}``.

        Raises
        ------
        JobTimeout
            ``timeout`` seconds passed before the job stopped.
        """
        plan = self._reconnect(timeout)
        while True:
            plan.check_time(self.last)
            error: TransportError | None = None
            events = self.client.stream_job(
                self.id, last_event_id=plan.last_event_id, read_timeout=plan.remaining()
            )
            try:
                with contextlib.closing(events):
                    for snap, event_id in events:
                        yield self._seen_event(plan, snap, event_id)
                        if snap.done:
                            return
                        plan.check_time(snap)
            except TransportError as exc:
                plan.check_time(self.last, cause=exc)
                error = exc
            # The stream ended or broke before the job did: has the job stopped meanwhile?
            if (snap := self.status()).done:
                yield snap
                return
            self.client._sleep(plan.backoff(snap, error))


class Client(Endpoints):
    """A blocking graspbandit API client.

    Use it as a context manager (or call :meth:`close`) so the connection pool
    it opens is closed; a closed client raises :class:`ClientClosed` if used again.

    Parameters
    ----------
    base_url, api_key, timeout, retries, headers, transport, http_client
        See :class:`~graspbandit.client._base.BaseClient` (``transport`` and
        ``http_client`` are httpx.BaseTransport / httpx.Client).

    Examples
    --------
    >>> with Client("http://127.0.0.1:8000", api_key="k") as client:  # doctest: +SKIP
    ...     job = client.submit(shape=shape.id, generate=50, budget={"samples": 5000})
    ...     result = job.wait(timeout=60)
    """

    _http_class = httpx.Client
    _job_handle = Job
    _sleep = staticmethod(time.sleep)

    # -- lifecycle
    def close(self) -> None:
        """Close the connection pool (only if this client opened it); the client is done."""
        self._state = ClientState.CLOSED
        if self._owns_http:
            self._http.close()

    def __enter__(self) -> Client:
        self._check_open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- I/O
    def _run(self, exchange: Exchange[Any]) -> Any:
        reply: httpx.Response | None = None
        while True:
            try:
                step = exchange.send(reply)
            except StopIteration as done:
                return done.value
            reply = None
            if isinstance(step, Sleep):
                self._sleep(step.seconds)
            else:
                reply = self._send(step)

    def _send(self, call: Call, *, stream: bool = False) -> httpx.Response:
        self._check_open()
        request = self._build(call)
        attempts = Attempts(self._retry_for(call), request, call.replayable, self._random)
        while True:
            try:
                response = self._http.send(request, stream=stream)
            except httpx.TransportError as exc:
                self._sleep(attempts.after_error(exc))
                continue
            if (delay := attempts.after_response(response)) is None:
                return response
            response.close()
            self._sleep(delay)

    # -- streams
    def iter_jobs(self, *, limit: int | None = None, status: str | None = None) -> Iterator[JobOut]:
        """Every job of the caller, following ``next_cursor`` page by page."""
        page = self.list_jobs(limit=limit, status=status)
        yield from page.items
        while page.next_cursor:
            page = self.list_jobs(limit=limit, cursor=page.next_cursor, status=status)
            yield from page.items

    def stream_job(
        self, job_id: str, *, last_event_id: str | None = None, read_timeout: float | None = None
    ) -> Iterator[tuple[JobOut, str | None]]:
        """One connection to ``GET /v1/jobs/{id}/events``: ``(snapshot, event id)`` pairs
        until the server closes it. Prefer :meth:`Job.stream`, which reconnects."""
        response = self._send(self._events_call(job_id, last_event_id, read_timeout), stream=True)
        with contextlib.closing(response):
            if response.is_error:
                response.read()
                raise api_error(response)
            decoder = SSEDecoder()
            try:
                for line in response.iter_lines():
                    event = decoder.decode(line)
                    if event is not None and (snap := snapshot_from_event(event)) is not None:
                        yield snap, event.id
            except httpx.TransportError as exc:
                raise transport_error(response.request, exc) from exc
