"""A closed client refuses reuse; the retry and reconnect decisions, without I/O."""

from __future__ import annotations

import random

import httpx
import pytest
from client_fakes import BASE, NO_JITTER, Script, job_json

from graspbandit.api.models import JobOut
from graspbandit.client import AsyncClient, Client, ClientClosed, JobTimeout, Retry, TransportError
from graspbandit.client.retry import Attempts
from graspbandit.client.waits import Reconnect


def test_a_closed_client_refuses_requests_and_reopening(script: Script) -> None:
    with Client(BASE, transport=httpx.MockTransport(script)) as client:
        script.add(httpx.Response(200, json=job_json()))
        assert client.get_job("job-1").status == "running"
    for use in (lambda: client.get_job("job-1"), lambda: client.job("job-1").status()):
        with pytest.raises(ClientClosed, match="Client is closed"):
            use()
    with pytest.raises(ClientClosed), client:
        pass
    assert not script.requests[1:]  # nothing was sent after the close


def test_a_closed_client_over_a_borrowed_pool_refuses_too(script: Script) -> None:
    pool = httpx.Client(transport=httpx.MockTransport(script))
    client = Client(BASE, http_client=pool)
    client.close()
    assert not pool.is_closed  # the caller's pool stays the caller's
    with pytest.raises(ClientClosed):
        client.health()
    with pytest.raises(ClientClosed):
        list(client.job("job-1").stream())
    pool.close()


async def test_a_closed_async_client_refuses_requests_and_reopening(script: Script) -> None:
    async with AsyncClient(BASE, transport=httpx.MockTransport(script)) as client:
        script.add(httpx.Response(200, json=job_json()))
        assert (await client.get_job("job-1")).status == "running"
    with pytest.raises(ClientClosed, match="AsyncClient is closed"):
        await client.get_job("job-1")
    with pytest.raises(ClientClosed):
        await client.job("job-1").wait(timeout=1)
    with pytest.raises(ClientClosed):
        async with client:
            pass
    assert len(script.requests) == 1


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def snapshot(status: str = "running") -> JobOut:
    return JobOut.model_validate(job_json(status=status))


def test_reconnect_backs_off_resets_on_events_and_gives_up() -> None:
    clock = Clock()
    plan = Reconnect("job-1", None, NO_JITTER, random.Random(0), clock)
    assert plan.remaining() is None
    assert [plan.backoff(snapshot(), None) for _ in range(2)] == [0.5, 1.0]
    plan.on_event("7")
    assert (plan.failures, plan.last_event_id) == (0, "7")
    plan.on_event(None)  # an event without an id resumes from the last one
    assert plan.last_event_id == "7"
    assert [plan.backoff(snapshot(), None) for _ in range(3)] == [0.5, 1.0, 2.0]
    with pytest.raises(TransportError, match="closed before the job stopped"):
        plan.backoff(snapshot(), None)
    broken = TransportError("read error")
    with pytest.raises(TransportError, match="read error"):
        plan.backoff(snapshot(), broken)


def test_reconnect_times_out_with_the_last_result() -> None:
    clock = Clock()
    plan = Reconnect("job-1", 5.0, NO_JITTER, random.Random(0), clock)
    clock.now += 4.0
    assert plan.remaining() == pytest.approx(1.0)
    plan.check_time(None)
    clock.now += 1.0
    last = snapshot()
    with pytest.raises(JobTimeout) as err:
        plan.check_time(last)
    assert err.value.last is last


def test_attempts_follow_the_policy_and_name_the_request() -> None:
    request = httpx.Request("GET", f"{BASE}/v1/jobs/job-1")
    attempts = Attempts(Retry(retries=2, jitter=0.0), request, False, random.Random(0))
    assert attempts.after_response(httpx.Response(503)) == 0.5
    assert attempts.after_response(httpx.Response(200)) is None
    assert attempts.after_error(httpx.ConnectError("refused")) == 1.0
    with pytest.raises(TransportError, match=r"GET .*job-1: ConnectError: refused \(after 3"):
        attempts.after_error(httpx.ConnectError("refused"))
    sent = Attempts(Retry(retries=2), request, False, random.Random(0))
    with pytest.raises(TransportError):  # the request went out and is not replayable
        sent.after_error(httpx.ReadError("reset"))
