"""The asyncio client: :class:`AsyncClient` and its job handle :class:`AsyncJob`.

The same methods as :mod:`graspbandit.client.sync`, awaited."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import time
from collections.abc import AsyncIterator, Mapping, Sequence
from types import TracebackType
from typing import Any

import httpx
import pydantic

from graspbandit.client._base import (
    DEFAULT_BASE_URL,
    DEFAULT_TIMEOUT,
    USE_CLIENT_DEFAULT,
    BaseClient,
    Call,
    PollSchedule,
    Retry,
    SSEDecoder,
    api_error,
    build_job,
    build_shape,
    decode,
    image_params,
    quote_id,
    snapshot_from_event,
    transport_error,
)
from graspbandit.client.errors import JobTimeout, TransportError
from graspbandit.client.models import (
    API_VERSION,
    ArmsOut,
    GPSpec,
    HealthOut,
    JobCreate,
    JobList,
    JobOut,
    ReadyOut,
    ServerInfo,
    ShapeOut,
)

__all__ = ["AsyncClient", "AsyncJob"]

V = f"/{API_VERSION}"


class AsyncClient(BaseClient):
    """An asyncio graspbandit API client: :class:`~graspbandit.client.Client`'s methods, awaited.

    Use it as an async context manager (or await :meth:`aclose`) so the
    connection pool it opens is closed.

    Parameters
    ----------
    base_url, api_key, timeout, retries, headers
        See :class:`~graspbandit.client._base.BaseClient`.
    transport : httpx.AsyncBaseTransport, optional
        For tests (``httpx.MockTransport``) or custom networking.
    http_client : httpx.Client, optional
        An existing ``httpx.Client`` to send through (e.g. Starlette's
        ``TestClient``); the caller keeps ownership and closes it.

    Examples
    --------
    >>> async with AsyncClient("http://127.0.0.1:8000", api_key="k") as client:  # doctest: +SKIP
    ...     job = await client.submit(shape=shape.id, generate=50, budget={"samples": 5000})
    ...     async for snap in job.stream():
    ...         print(snap.samples, snap.best)
    """

    def __init__(
        self,
        base_url: str = DEFAULT_BASE_URL,
        api_key: str | None = None,
        *,
        timeout: httpx.Timeout | float | None = DEFAULT_TIMEOUT,
        retries: int | Retry | None = 3,
        headers: Mapping[str, str] | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
        http_client: httpx.AsyncClient | None = None,
    ) -> None:
        super().__init__(base_url, api_key, timeout=timeout, retries=retries, headers=headers)
        if http_client is not None and transport is not None:
            raise ValueError("give either transport or http_client, not both")
        self._owns_http = http_client is None
        self._http = http_client or httpx.AsyncClient(timeout=self.timeout, transport=transport)
        self._sleep = asyncio.sleep
        self._clock = time.monotonic

    # -- lifecycle
    async def aclose(self) -> None:
        """Close the connection pool (only if this client opened it)."""
        if self._owns_http:
            await self._http.aclose()

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.aclose()

    # -- I/O
    async def _send(self, call: Call, *, stream: bool = False) -> httpx.Response:
        request = self._http.build_request(
            call.method,
            call.url,
            content=call.content,
            params=call.params,
            headers=call.headers,
            timeout=call.timeout,
        )
        for attempt in itertools.count():
            try:
                response = await self._http.send(request, stream=stream)
            except httpx.TransportError as exc:
                delay = self.retry.after_error(attempt, exc, call.replayable, self._random)
                if delay is None:
                    raise transport_error(request, exc, attempt + 1) from exc
                why = f"{type(exc).__name__}"
            else:
                delay = self.retry.after_response(attempt, response, self._random)
                if delay is None:
                    return response
                await response.aclose()
                why = f"status {response.status_code}"
            self._log_retry(call, attempt, delay, why)
            await self._sleep(delay)
        raise AssertionError("unreachable")  # pragma: no cover

    async def _request(self, call: Call, model: type[Any]) -> Any:
        return decode(await self._send(call), model)

    # -- shapes
    async def create_shape(
        self,
        observations: Any,
        gp: GPSpec | Mapping[str, Any] | None = None,
        *,
        timeout: Any = USE_CLIENT_DEFAULT,
    ) -> ShapeOut:
        """Fit a GPIS to observations on the server (``POST /v1/shapes``).

        Parameters
        ----------
        observations : GridObservationsIn, PointObservationsIn, ShapeCreate, dict or
            the core's observation object (numpy arrays allowed in dicts).
        gp : GPSpec or dict, optional
            GPIS parameters to hold fixed; the others are fitted.
        timeout : httpx.Timeout, float or None, optional
            Overrides the client's timeout: fitting is O(N³) in the training
            points, so large shapes may need a longer read timeout.

        Returns
        -------
        ShapeOut
            ``id``, the full fitted ``gp``, ``center_of_mass``, ``torque_scale``, …
        """
        call = self._call(
            "POST", f"{V}/shapes", body=build_shape(observations, gp), timeout=timeout
        )
        return await self._request(call, ShapeOut)

    async def get_shape(self, shape_id: str) -> ShapeOut:
        return await self._request(self._call("GET", f"{V}/shapes/{quote_id(shape_id)}"), ShapeOut)

    async def shape_image(
        self,
        shape_id: str,
        *,
        job: str | AsyncJob | None = None,
        top: int | None = None,
        grasps: Sequence[Any] | None = None,
        samples: int | None = None,
    ) -> bytes:
        """The GPIS picture as PNG (``GET /v1/shapes/{id}/image.png``).

        Parameters
        ----------
        job : str or job handle, optional
            Draw this job's ``top`` best grasps (the first as the recommendation).
        grasps : sequence of grasp plans, optional
            Further plans to draw (models, dicts or ``(m, 2, 2)`` arrays).
        samples : int, optional
            Sampled outlines drawn to show the shape's uncertainty.
        """
        params = image_params(job, top, grasps, samples)
        call = self._call(
            "GET",
            f"{V}/shapes/{quote_id(shape_id)}/image.png",
            params=params,
            headers={"Accept": "image/png"},
        )
        response = await self._send(call)
        if response.is_error:
            raise api_error(response)
        return response.content

    # -- jobs
    async def submit(
        self,
        job: JobCreate | Mapping[str, Any] | None = None,
        *,
        idempotency_key: str | None = None,
        **fields: Any,
    ) -> AsyncJob:
        """Start a job (``POST /v1/jobs``) and return its handle at once.

        ``job`` and/or keyword fields (``shape``, ``grasps``, ``generate``,
        ``policy``, ``budget``, …) as in :func:`~graspbandit.client._base.build_job`.
        An ``Idempotency-Key`` (generated unless given) goes with the request and
        every retry of it, so a retried submit returns the same job.
        """
        call, key = self._submit_call(build_job(job, **fields), idempotency_key)
        out = await self._request(call, JobOut)
        return AsyncJob(self, out.id, last=out, idempotency_key=key)

    async def plan(
        self,
        job: JobCreate | Mapping[str, Any] | None = None,
        *,
        timeout: Any = USE_CLIENT_DEFAULT,
        idempotency_key: str | None = None,
        **fields: Any,
    ) -> JobOut:
        """Run a job to its end in one call (``POST /v1/plan``) and return the final result.

        The read timeout defaults to the job's ``budget.deadline_s`` plus a minute
        (no limit without a deadline).
        """
        body = build_job(job, **fields)
        call, _ = self._submit_call(
            body, idempotency_key, path=f"{V}/plan", timeout=self._plan_timeout(body, timeout)
        )
        return await self._request(call, JobOut)

    def job(self, job_id: str) -> AsyncJob:
        """A handle on an existing job (no request is made)."""
        return AsyncJob(self, job_id)

    async def get_job(self, job_id: str) -> JobOut:
        return await self._request(self._call("GET", f"{V}/jobs/{quote_id(job_id)}"), JobOut)

    async def get_arms(self, job_id: str, *, lines: bool = False) -> ArmsOut:
        """Every arm's statistics; ``lines=True`` adds each grasp plan's lines."""
        call = self._call(
            "GET", f"{V}/jobs/{quote_id(job_id)}/arms", params={"lines": "true"} if lines else None
        )
        return await self._request(call, ArmsOut)

    async def cancel(self, job_id: str) -> JobOut:
        return await self._request(self._call("DELETE", f"{V}/jobs/{quote_id(job_id)}"), JobOut)

    async def list_jobs(
        self, *, limit: int | None = None, cursor: str | None = None, status: str | None = None
    ) -> JobList:
        """One page of the caller's jobs (``GET /v1/jobs``)."""
        params = {"limit": limit, "cursor": cursor, "status": status}
        return await self._request(self._call("GET", f"{V}/jobs", params=params), JobList)

    async def iter_jobs(
        self, *, limit: int | None = None, status: str | None = None
    ) -> AsyncIterator[JobOut]:
        """Every job of the caller, following ``next_cursor`` page by page."""
        cursor = None
        while True:
            page = await self.list_jobs(limit=limit, cursor=cursor, status=status)
            for item in page.items:
                yield item
            if not page.next_cursor:
                return
            cursor = page.next_cursor

    async def stream_job(
        self, job_id: str, *, last_event_id: str | None = None, read_timeout: float | None = None
    ) -> AsyncIterator[tuple[JobOut, str | None]]:
        """One connection to ``GET /v1/jobs/{id}/events``: ``(snapshot, event id)`` pairs
        until the server closes it. Prefer :meth:`Job.stream`, which reconnects."""
        response = await self._send(
            self._events_call(job_id, last_event_id, read_timeout), stream=True
        )
        try:
            if response.is_error:
                await response.aread()
                raise api_error(response)
            decoder = SSEDecoder()
            try:
                async for line in response.aiter_lines():
                    event = decoder.decode(line)
                    if event is not None and (snap := snapshot_from_event(event)) is not None:
                        yield snap, event.id
            except httpx.TransportError as exc:
                raise transport_error(response.request, exc) from exc
        finally:
            await response.aclose()

    # -- service
    async def health(self) -> HealthOut:
        """``GET /healthz``: the process is up."""
        return await self._request(self._call("GET", "/healthz"), HealthOut)

    async def ready(self) -> ReadyOut:
        """``GET /readyz``: whether the server takes jobs (503 reads as ``ready=False``).

        Sent once, without retries. Raises :class:`TransportError` if the server
        cannot be reached.
        """
        call = self._call("GET", "/readyz")
        request = self._http.build_request(
            call.method, call.url, headers=call.headers, timeout=call.timeout
        )
        try:
            response = await self._http.send(request)
        except httpx.TransportError as exc:
            raise transport_error(request, exc) from exc
        if response.status_code == 503:
            with contextlib.suppress(pydantic.ValidationError):
                return ReadyOut.model_validate_json(response.content)
            return ReadyOut(ready=False, sampler="unknown", detail=response.text[:200])
        return decode(response, ReadyOut)

    async def info(self) -> ServerInfo:
        """``GET /v1/info``: policies, defaults and limits of this server."""
        return await self._request(self._call("GET", f"{V}/info"), ServerInfo)

    async def metrics(self) -> str:
        """``GET /metrics`` (Prometheus text)."""
        response = await self._send(self._call("GET", "/metrics", headers={"Accept": "text/plain"}))
        if response.is_error:
            raise api_error(response)
        return response.text


class AsyncJob:
    """A handle on one job of an :class:`AsyncClient`.

    Attributes
    ----------
    id : str
    last : JobOut or None
        The latest anytime result this handle has seen.
    idempotency_key : str or None
        The key its submit was sent with.
    """

    def __init__(
        self,
        client: AsyncClient,
        job_id: str,
        *,
        last: JobOut | None = None,
        idempotency_key: str | None = None,
    ) -> None:
        self.client = client
        self.id = job_id
        self.last = last
        self.idempotency_key = idempotency_key

    def __repr__(self) -> str:
        status = f" status={self.last.status!r}" if self.last else ""
        return f"<Job {self.id}{status}>"

    async def status(self) -> JobOut:
        """The anytime result now (``GET /v1/jobs/{id}``)."""
        self.last = await self.client.get_job(self.id)
        return self.last

    async def arms(self, *, lines: bool = False) -> ArmsOut:
        """Every arm's statistics (``GET /v1/jobs/{id}/arms``), optionally with the lines."""
        return await self.client.get_arms(self.id, lines=lines)

    async def cancel(self) -> JobOut:
        """Cancel the job (``DELETE /v1/jobs/{id}``); the result so far is kept."""
        self.last = await self.client.cancel(self.id)
        return self.last

    async def wait(self, timeout: float | None = None, *, stream: bool = False) -> JobOut:
        """Block until the job stops; return its final result (whatever its status).

        Polls ``GET /v1/jobs/{id}`` at growing intervals (0.1 s up to 2 s), or
        follows the event stream with ``stream=True``.

        Raises
        ------
        JobTimeout
            ``timeout`` seconds passed first (the job keeps running).
        """
        if stream:
            async for snap in self.stream(timeout=timeout):  # noqa: B007 - ends on the final one
                pass
            return snap
        start = self.client._clock()
        schedule = PollSchedule()
        while True:
            snap = await self.status()
            if snap.done:
                return snap
            remaining = None if timeout is None else timeout - (self.client._clock() - start)
            if remaining is not None and remaining <= 0:
                raise JobTimeout(self.id, timeout, self.last)
            await self.client._sleep(schedule.next(remaining))

    async def stream(self, timeout: float | None = None) -> AsyncIterator[JobOut]:
        """Yield anytime snapshots from the event stream until the job stops.

        The last snapshot yielded is the final one (``snap.done``). A dropped
        stream is reopened (with ``Last-Event-ID``) under the client's retry
        policy; a stream that closes early is completed from ``GET /v1/jobs/{id}``.

        Raises
        ------
        JobTimeout
            ``timeout`` seconds passed before the job stopped.
        """
        start = self.client._clock()
        last_id: str | None = None
        failures = 0

        def out_of_time() -> bool:
            return timeout is not None and self.client._clock() - start >= timeout

        while True:
            if out_of_time():
                raise JobTimeout(self.id, timeout, self.last)
            remaining = None if timeout is None else timeout - (self.client._clock() - start)
            error: TransportError | None = None
            try:
                events = self.client.stream_job(
                    self.id, last_event_id=last_id, read_timeout=remaining
                )
                async with contextlib.aclosing(events):
                    async for snap, event_id in events:
                        failures = 0
                        last_id = event_id or last_id
                        self.last = snap
                        yield snap
                        if snap.done:
                            return
                        if out_of_time():
                            raise JobTimeout(self.id, timeout, self.last)
            except TransportError as exc:
                if out_of_time():
                    raise JobTimeout(self.id, timeout, self.last) from exc
                error = exc
            # The stream ended or broke before the job did: has the job stopped meanwhile?
            snap = await self.status()
            if snap.done:
                yield snap
                return
            if failures >= self.client.retry.retries:
                raise error or TransportError(
                    f"the event stream of job {self.id} closed before the job stopped "
                    f"(status {snap.status!r})"
                )
            await self.client._sleep(self.client.retry.backoff(failures, self.client._random))
            failures += 1
