"""``AsyncClient`` behaves as ``Client`` does: retries, keys, errors, streams, waits."""

from __future__ import annotations

import httpx
import pytest
from client_fakes import AsyncFakeSleep, Script, job_json, sse

from graspbandit.client import AsyncClient, NotFound, ServiceUnavailable, TransportError


async def test_retries_with_backoff_and_retry_after(
    aclient: AsyncClient, script: Script, asleep: AsyncFakeSleep
) -> None:
    script.add(
        httpx.Response(503),
        httpx.Response(503, headers={"Retry-After": "4"}),
        httpx.ConnectError("refused"),
        httpx.Response(200, json=job_json()),
    )
    assert (await aclient.get_job("job-1")).status == "running"
    assert asleep.calls == [0.5, 4.0, 2.0]


async def test_gives_up_with_typed_errors(aclient: AsyncClient, script: Script) -> None:
    script.add(*[httpx.Response(503)] * 4)
    with pytest.raises(ServiceUnavailable):
        await aclient.get_job("job-1")
    script.add(*[httpx.ConnectError("refused")] * 4)
    with pytest.raises(TransportError):
        await aclient.get_job("job-1")
    script.add(httpx.Response(404, json={"code": "job_not_found", "message": "no job 'x'"}))
    with pytest.raises(NotFound, match="no job"):
        await aclient.get_job("x")


async def test_submit_key_survives_retries(aclient: AsyncClient, script: Script) -> None:
    script.add(
        httpx.Response(502),
        httpx.WriteError("broken pipe"),
        httpx.Response(202, json=job_json(status="queued")),
    )
    job = await aclient.submit(shape="shape-1", generate={"count": 4, "seed": 2})
    assert len({r.headers["Idempotency-Key"] for r in script.requests}) == 1
    assert job.idempotency_key == script.requests[0].headers["Idempotency-Key"]


async def test_stream_and_wait(
    aclient: AsyncClient, script: Script, asleep: AsyncFakeSleep
) -> None:
    body = sse(job_json(samples=1), job_json(samples=2), job_json(status="done", samples=3))
    script.add(httpx.Response(200, content=body, headers={"Content-Type": "text/event-stream"}))
    snaps = [s async for s in aclient.job("job-1").stream()]
    assert [s.samples for s in snaps] == [1, 2, 3]
    script.add(
        httpx.Response(200, json=job_json()),
        httpx.Response(200, json=job_json(status="done", samples=7)),
    )
    assert (await aclient.job("job-1").wait(timeout=10)).samples == 7
    assert asleep.calls == [0.1]


async def test_iter_jobs_follows_cursors(aclient: AsyncClient, script: Script) -> None:
    script.add(
        httpx.Response(200, json={"items": [job_json("a"), job_json("b")], "next_cursor": "c2"}),
        httpx.Response(200, json={"items": [job_json("c")], "next_cursor": None}),
    )
    ids = [j.id async for j in aclient.iter_jobs(limit=2)]
    assert ids == ["a", "b", "c"]
    assert script.requests[1].url.params["cursor"] == "c2"
    assert script.requests[0].url.params["limit"] == "2"


async def test_async_context_manager_closes_its_pool() -> None:
    async with AsyncClient("http://x.test") as c:
        pass
    assert c._http.is_closed


async def test_a_borrowed_http_client_stays_open() -> None:
    async with httpx.AsyncClient() as http:
        async with AsyncClient("http://x.test", http_client=http):
            pass
        assert not http.is_closed
