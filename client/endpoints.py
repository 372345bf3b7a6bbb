"""The API's operations, written once for both clients.

Every method here builds an exchange (see :mod:`graspbandit.client._base`) and
hands it to the client's ``_run``: :class:`~graspbandit.client.Client` runs it
and returns the result, :class:`~graspbandit.client.AsyncClient` returns an
awaitable of it (its ``_run`` is a coroutine function). The annotations name
the result. Only the streaming methods, which hand events to the caller as they
come, are written in each client.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import httpx
import pydantic

from graspbandit.api.models import (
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
from graspbandit.client._base import (
    USE_CLIENT_DEFAULT,
    BaseClient,
    Call,
    Exchange,
    Sleep,
    fetch,
    quote_id,
)
from graspbandit.client.decoding import api_error, decode
from graspbandit.client.errors import JobTimeout
from graspbandit.client.inputs import build_job, build_shape, image_params
from graspbandit.client.waits import PollSchedule, Reconnect

__all__ = ["Endpoints", "JobHandle"]

V = f"/{API_VERSION}"


def _body(call: Call) -> Exchange[httpx.Response]:
    """The exchange of one call whose 2xx answer is not JSON (an image, metrics text)."""
    response = yield call
    if response.is_error:
        raise api_error(response)
    return response


def _ready(call: Call) -> Exchange[ReadyOut]:
    """``GET /readyz``: a 503 is an answer (not ready), not an error."""
    response = yield call
    if response.status_code == 503:
        with contextlib.suppress(pydantic.ValidationError):
            return ReadyOut.model_validate_json(response.content)
        return ReadyOut(ready=False, sampler="unknown", detail=response.text[:200])
    return decode(response, ReadyOut)


def _then(exchange: Exchange[Any], step: Any) -> Exchange[Any]:
    """``exchange`` with its result passed through ``step``."""
    return step((yield from exchange))


class Endpoints(BaseClient):
    """The API methods of both clients (see the module's docstring for what they return)."""

    _job_handle: type[JobHandle]  # the client's job handle class

    def _run(self, exchange: Exchange[Any]) -> Any:
        raise NotImplementedError  # pragma: no cover - each client runs exchanges its way

    # -- shapes
    def create_shape(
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
        body = build_shape(observations, gp)
        return self._run(
            fetch(self._call("POST", f"{V}/shapes", body=body, timeout=timeout), ShapeOut)
        )

    def get_shape(self, shape_id: str) -> ShapeOut:
        return self._run(fetch(self._call("GET", f"{V}/shapes/{quote_id(shape_id)}"), ShapeOut))

    def shape_image(
        self,
        shape_id: str,
        *,
        job: Any = None,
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
        call = self._call(
            "GET",
            f"{V}/shapes/{quote_id(shape_id)}/image.png",
            params=image_params(job, top, grasps, samples),
            headers={"Accept": "image/png"},
        )
        return self._run(_then(_body(call), lambda r: r.content))

    # -- jobs
    def submit(
        self,
        job: JobCreate | Mapping[str, Any] | None = None,
        *,
        idempotency_key: str | None = None,
        **fields: Any,
    ) -> JobHandle:
        """Start a job (``POST /v1/jobs``) and return its handle at once.

        ``job`` and/or keyword fields (``shape``, ``grasps``, ``generate``,
        ``policy``, ``budget``, …) as in :func:`~graspbandit.client.inputs.build_job`.
        An ``Idempotency-Key`` (generated unless given) goes with the request and
        every retry of it, so a retried submit returns the same job.
        """
        call, key = self._submit_call(build_job(job, **fields), idempotency_key)
        handle = self._job_handle
        return self._run(
            _then(
                fetch(call, JobOut), lambda out: handle(self, out.id, last=out, idempotency_key=key)
            )
        )

    def plan(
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
        return self._run(fetch(call, JobOut))

    def job(self, job_id: str) -> JobHandle:
        """A handle on an existing job (no request is made)."""
        return self._job_handle(self, job_id)

    def _get_job(self, job_id: str) -> Exchange[JobOut]:
        return fetch(self._call("GET", f"{V}/jobs/{quote_id(job_id)}"), JobOut)

    def _get_arms(self, job_id: str, lines: bool) -> Exchange[ArmsOut]:
        params = {"lines": "true"} if lines else None
        return fetch(self._call("GET", f"{V}/jobs/{quote_id(job_id)}/arms", params=params), ArmsOut)

    def _cancel(self, job_id: str) -> Exchange[JobOut]:
        return fetch(self._call("DELETE", f"{V}/jobs/{quote_id(job_id)}"), JobOut)

    def get_job(self, job_id: str) -> JobOut:
        return self._run(self._get_job(job_id))

    def get_arms(self, job_id: str, *, lines: bool = False) -> ArmsOut:
        """Every arm's statistics; ``lines=True`` adds each grasp plan's lines."""
        return self._run(self._get_arms(job_id, lines))

    def cancel(self, job_id: str) -> JobOut:
        return self._run(self._cancel(job_id))

    def list_jobs(
        self, *, limit: int | None = None, cursor: str | None = None, status: str | None = None
    ) -> JobList:
        """One page of the caller's jobs (``GET /v1/jobs``)."""
        params = {"limit": limit, "cursor": cursor, "status": status}
        return self._run(fetch(self._call("GET", f"{V}/jobs", params=params), JobList))

    # -- service
    def health(self) -> HealthOut:
        """``GET /healthz``: the process is up."""
        return self._run(fetch(self._call("GET", "/healthz"), HealthOut))

    def ready(self) -> ReadyOut:
        """``GET /readyz``: whether the server takes jobs (503 reads as ``ready=False``).

        Sent once, without retries. Raises :class:`TransportError` if the server
        cannot be reached.
        """
        call = self._call("GET", "/readyz")
        return self._run(_ready(dataclasses.replace(call, retried=False)))

    def info(self) -> ServerInfo:
        """``GET /v1/info``: policies, defaults and limits of this server."""
        return self._run(fetch(self._call("GET", f"{V}/info"), ServerInfo))

    def metrics(self) -> str:
        """``GET /metrics`` (Prometheus text)."""
        call = self._call("GET", "/metrics", headers={"Accept": "text/plain"})
        return self._run(_then(_body(call), lambda r: r.text))


class JobHandle:
    """A handle on one job; :class:`~graspbandit.client.Job` and
    :class:`~graspbandit.client.AsyncJob` add ``stream`` (and ``wait(stream=True)``).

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
        client: Endpoints,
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
        return f"<{type(self).__name__} {self.id}{status}>"

    def status(self) -> JobOut:
        """The anytime result now (``GET /v1/jobs/{id}``)."""
        return self.client._run(self._status())

    def arms(self, *, lines: bool = False) -> ArmsOut:
        """Every arm's statistics (``GET /v1/jobs/{id}/arms``), optionally with the lines."""
        return self.client._run(self.client._get_arms(self.id, lines))

    def cancel(self) -> JobOut:
        """Cancel the job (``DELETE /v1/jobs/{id}``); the result so far is kept."""
        return self.client._run(self._seen(self.client._cancel(self.id)))

    def _status(self) -> Exchange[JobOut]:
        return self._seen(self.client._get_job(self.id))

    def _seen(self, exchange: Exchange[JobOut]) -> Exchange[JobOut]:
        self.last = yield from exchange
        return self.last

    def _poll(self, timeout: float | None) -> Exchange[JobOut]:
        """Poll the status at growing intervals (0.1 s up to 2 s) until the job stops."""
        start = self.client._clock()
        schedule = PollSchedule()
        while True:
            snap = yield from self._status()
            if snap.done:
                return snap
            remaining = None if timeout is None else timeout - (self.client._clock() - start)
            if remaining is not None and remaining <= 0:
                raise JobTimeout(self.id, timeout, self.last)
            yield Sleep(schedule.next(remaining))

    def _seen_event(self, plan: Reconnect, snap: JobOut, event_id: str | None) -> JobOut:
        plan.on_event(event_id)
        self.last = snap
        return snap

    def _reconnect(self, timeout: float | None) -> Reconnect:
        return Reconnect(
            self.id, timeout, self.client.retry, self.client._random, self.client._clock
        )
