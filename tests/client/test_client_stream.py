"""Server-sent events: the decoder, ``Job.stream()`` (reconnects included) and ``Job.wait()``."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest
from client_fakes import FakeSleep, Script, job_json, sse

from graspbandit.client import Client, JobOut, JobTimeout, ProtocolError, ServerError
from graspbandit.client.sse import ServerSentEvent, SSEDecoder, snapshot_from_event


def decode_all(lines: list[str]) -> list[ServerSentEvent]:
    d = SSEDecoder()
    return [e for line in lines if (e := d.decode(line)) is not None]


def test_decoder_joins_data_lines_and_keeps_fields() -> None:
    events = decode_all(
        [
            "event: snapshot",
            "id: 7",
            "retry: 500",
            'data: {"a":',
            "data:  1}",
            "",
            ": keep-alive comment",
            "",
            "data:x",
            "",
        ]
    )
    assert events[0] == ServerSentEvent(event="snapshot", data='{"a":\n 1}', id="7", retry=500)
    assert events[1] == ServerSentEvent(event="message", data="x", id="7")  # id persists


def test_decoder_drops_an_unterminated_event_and_empty_dispatches() -> None:
    assert decode_all(["event: ping", "", "data: 1"]) == []


def test_snapshot_from_event_kinds() -> None:
    assert snapshot_from_event(ServerSentEvent(data='{"ping": 1}')) is None
    assert snapshot_from_event(ServerSentEvent(data="")) is None
    snap = snapshot_from_event(ServerSentEvent(data='{"job": {"id": "j", "status": "done"}}'))
    assert isinstance(snap, JobOut) and snap.done
    with pytest.raises(ServerError, match="worker lost"):
        snapshot_from_event(
            ServerSentEvent(event="error", data='{"code": "failed", "message": "worker lost"}')
        )
    with pytest.raises(ProtocolError):
        snapshot_from_event(ServerSentEvent(data="not json"))
    with pytest.raises(ProtocolError):
        snapshot_from_event(ServerSentEvent(data='{"id": "j", "status": "exploded"}'))


def stream_response(body: bytes) -> httpx.Response:
    return httpx.Response(200, content=body, headers={"Content-Type": "text/event-stream"})


def test_stream_yields_snapshots_until_the_job_ends(client: Client, script: Script) -> None:
    script.add(
        stream_response(
            sse(
                job_json(samples=10),
                "event: ping\ndata: {}\n\n",
                job_json(samples=20),
                job_json(status="done", samples=30, stop_reason="budget"),
            )
        )
    )
    snaps = list(client.job("job-1").stream())
    assert [s.samples for s in snaps] == [10, 20, 30]
    assert snaps[-1].done and snaps[-1].stop_reason == "budget"
    request = script.requests[0]
    assert request.url.path == "/v1/jobs/job-1/events"
    assert request.headers["Accept"] == "text/event-stream"


class BrokenStream(httpx.SyncByteStream):
    """Sends ``body`` and then drops the connection."""

    def __init__(self, body: bytes) -> None:
        self.body = body

    def __iter__(self) -> Iterator[bytes]:
        yield self.body
        raise httpx.ReadError("connection reset")


def test_a_dropped_stream_is_reopened_with_last_event_id(
    client: Client, script: Script, sleep: FakeSleep
) -> None:
    script.add(
        httpx.Response(
            200,
            stream=BrokenStream(sse(job_json(samples=10))),
            headers={"Content-Type": "text/event-stream"},
        ),
        httpx.Response(200, json=job_json(samples=15)),  # GET status: still running
        stream_response(sse(job_json(status="done", samples=40))),
    )
    snaps = list(client.job("job-1").stream())
    assert [s.samples for s in snaps] == [10, 40]
    assert script.requests[2].headers["Last-Event-ID"] == "0"
    assert len(sleep.calls) == 1


def test_a_stream_that_closes_early_is_completed_from_the_status(
    client: Client, script: Script
) -> None:
    script.add(
        stream_response(sse(job_json(samples=10))),
        httpx.Response(200, json=job_json(status="cancelled", samples=12)),
    )
    snaps = list(client.job("job-1").stream())
    assert [s.status for s in snaps] == ["running", "cancelled"]


def test_a_stream_that_keeps_closing_gives_up(client: Client, script: Script) -> None:
    for _ in range(4):
        script.add(stream_response(b""), httpx.Response(200, json=job_json()))
    with pytest.raises(Exception, match="closed before the job stopped"):
        list(client.job("job-1").stream())


def test_wait_polls_with_growing_intervals(
    client: Client, script: Script, sleep: FakeSleep
) -> None:
    script.add(
        *[httpx.Response(200, json=job_json(samples=i)) for i in range(4)],
        httpx.Response(200, json=job_json(status="done", samples=99)),
    )
    out = client.job("job-1").wait(timeout=60)
    assert out.samples == 99
    assert sleep.calls == pytest.approx([0.1, 0.15, 0.225, 0.3375])


def test_wait_times_out_with_the_last_result(
    client: Client, script: Script, sleep: FakeSleep
) -> None:
    script.add(*[httpx.Response(200, json=job_json(samples=i)) for i in range(50)])
    with pytest.raises(JobTimeout) as info:
        client.job("job-1").wait(timeout=3.0)
    assert info.value.last is not None and info.value.last.status == "running"
    assert sum(sleep.calls) == pytest.approx(3.0)


def test_wait_on_the_stream(client: Client, script: Script) -> None:
    script.add(
        stream_response(
            sse(job_json(samples=5), job_json(status="failed", samples=6, error="boom"))
        )
    )
    out = client.job("job-1").wait(stream=True)
    assert out.status == "failed" and out.error == "boom"


def test_job_handle_methods(client: Client, script: Script) -> None:
    script.add(
        httpx.Response(202, json=job_json(status="queued")),
        httpx.Response(
            200,
            json={
                "job_id": "job-1",
                "arms": [{"index": 0, "mean": 0.1, "ci": [0.0, 0.2], "pulls": 4}],
            },
        ),
        httpx.Response(200, json=job_json(status="cancelled")),
    )
    job = client.submit(shape="shape-1", generate=3)
    assert job.last is not None and job.last.status == "queued"
    assert job.arms().arms[0].pulls == 4
    assert job.cancel().status == "cancelled"
    assert [r.method for r in script.requests] == ["POST", "GET", "DELETE"]
    assert repr(job) == "<Job job-1 status='cancelled'>"
