"""Retries: which failures are retried, how long the client waits, idempotency keys."""

from __future__ import annotations

import random

import httpx
import pytest
from client_fakes import BASE, FakeSleep, Script, job_json

from graspbandit.client import Client, Retry, ServiceUnavailable, TransportError
from graspbandit.client.decoding import parse_retry_after

JOB = {"shape": {"id": "shape-1"}, "generate": {"count": 10}}


def test_backoff_doubles_per_retry_without_jitter(
    client: Client, script: Script, sleep: FakeSleep
) -> None:
    script.add(
        httpx.Response(503),
        httpx.Response(502),
        httpx.Response(504),
        httpx.Response(200, json=job_json()),
    )
    assert client.get_job("job-1").id == "job-1"
    assert len(script.requests) == 4
    assert sleep.calls == [0.5, 1.0, 2.0]


def test_gives_up_after_retries_with_the_typed_error(
    client: Client, script: Script, sleep: FakeSleep
) -> None:
    script.add(*[httpx.Response(503, json={"code": "unavailable", "message": "busy"})] * 4)
    with pytest.raises(ServiceUnavailable) as info:
        client.get_job("job-1")
    assert info.value.status == 503 and info.value.code == "unavailable"
    assert len(script.requests) == 4 and len(sleep.calls) == 3


def test_retry_after_seconds_is_honoured(client: Client, script: Script, sleep: FakeSleep) -> None:
    script.add(
        httpx.Response(503, headers={"Retry-After": "7"}), httpx.Response(200, json=job_json())
    )
    client.get_job("job-1")
    assert sleep.calls == [7.0]


def test_retry_after_above_the_cap_raises_at_once(script: Script, sleep: FakeSleep) -> None:
    c = Client(BASE, retries=Retry(retry_after_max=10), transport=httpx.MockTransport(script))
    c._sleep = sleep
    script.add(httpx.Response(503, headers={"Retry-After": "3600"}))
    with pytest.raises(ServiceUnavailable) as info:
        c.get_job("job-1")
    assert info.value.retry_after == 3600.0
    assert sleep.calls == []


def test_retry_after_http_date() -> None:
    assert parse_retry_after("Wed, 21 Oct 2015 07:28:30 GMT", now=1445412500.0) == 10.0
    assert parse_retry_after("Wed, 21 Oct 2015 07:28:00 GMT", now=1445412500.0) == 0.0
    assert parse_retry_after("soon") is None


def test_jitter_stays_within_its_band() -> None:
    r = Retry(backoff_factor=1.0, backoff_max=5.0, jitter=0.5)
    rng = random.Random(0)
    waits = [r.backoff(3, rng) for _ in range(200)]
    assert all(2.5 <= w <= 5.0 for w in waits)  # capped at 5, scaled by [0.5, 1]
    assert max(waits) - min(waits) > 1.0


def test_connection_errors_are_retried_for_any_request(
    client: Client, script: Script, sleep: FakeSleep
) -> None:
    script.add(
        httpx.ConnectError("refused"),
        httpx.ConnectTimeout("slow"),
        httpx.Response(
            200,
            json={
                "id": "shape-1",
                "gp": {},
                "center_of_mass": [0, 0],
                "torque_scale": 1.0,
                "workspace": {"origin": [0, 0], "resolution": 0.1, "size": [2, 2]},
                "training_points": 4,
                "created_at": 0.0,
            },
        ),
    )
    obs = {"sdf": [[1.0, 1.0], [-1.0, 1.0]], "origin": [0, 0], "resolution": 0.1}
    assert client.create_shape(obs).id == "shape-1"
    assert len(sleep.calls) == 2


def test_read_errors_are_not_retried_for_a_non_replayable_post(
    client: Client, script: Script
) -> None:
    script.add(httpx.ReadTimeout("no answer"))
    obs = {"sdf": [[1.0, 1.0], [-1.0, 1.0]], "origin": [0, 0], "resolution": 0.1}
    with pytest.raises(TransportError, match="ReadTimeout") as info:
        client.create_shape(obs)
    assert isinstance(info.value.__cause__, httpx.ReadTimeout)
    assert len(script.requests) == 1


def test_read_errors_are_retried_for_get(client: Client, script: Script) -> None:
    script.add(httpx.ReadError("reset"), httpx.Response(200, json=job_json()))
    assert client.get_job("job-1").status == "running"


def test_transport_error_after_exhausting_retries(
    client: Client, script: Script, sleep: FakeSleep
) -> None:
    script.add(*[httpx.ConnectError("refused")] * 4)
    with pytest.raises(TransportError, match="after 4 attempts"):
        client.get_job("job-1")
    assert len(sleep.calls) == 3


@pytest.mark.parametrize("status", [400, 404, 422, 429, 500])
def test_other_statuses_are_not_retried(client: Client, script: Script, status: int) -> None:
    script.add(httpx.Response(status, json={"code": "x", "message": "no"}))
    with pytest.raises(Exception, match="no"):
        client.get_job("job-1")
    assert len(script.requests) == 1


def test_retries_zero_sends_once(script: Script) -> None:
    c = Client(BASE, retries=0, transport=httpx.MockTransport(script))
    script.add(httpx.Response(503))
    with pytest.raises(ServiceUnavailable):
        c.get_job("job-1")
    assert len(script.requests) == 1


def test_submit_reuses_one_idempotency_key_across_retries(
    client: Client, script: Script, sleep: FakeSleep
) -> None:
    script.add(
        httpx.Response(503),
        httpx.ReadTimeout("lost answer"),
        httpx.Response(202, json=job_json(status="queued")),
    )
    job = client.submit(JOB)
    keys = {r.headers["Idempotency-Key"] for r in script.requests}
    assert len(script.requests) == 3 and len(keys) == 1
    assert job.idempotency_key == keys.pop()
    assert [r.content for r in script.requests] == [script.requests[0].content] * 3


def test_each_submit_gets_a_fresh_key_unless_given(client: Client, script: Script) -> None:
    script.add(*[httpx.Response(202, json=job_json(status="queued"))] * 3)
    client.submit(JOB)
    client.submit(JOB)
    client.submit(JOB, idempotency_key="mine")
    keys = [r.headers["Idempotency-Key"] for r in script.requests]
    assert keys[0] != keys[1] and keys[2] == "mine"


def test_plan_sends_a_key_and_a_read_timeout_past_the_deadline(
    client: Client, script: Script
) -> None:
    script.add(httpx.Response(200, json=job_json(status="done")))
    out = client.plan(JOB, budget={"deadline_s": 100})
    request = script.requests[0]
    assert out.done and request.url.path == "/v1/plan"
    assert "Idempotency-Key" in request.headers
    assert request.extensions["timeout"]["read"] == 160.0
