"""GET /v1/jobs/{id}/events: server-sent anytime snapshots until the job ends."""

from __future__ import annotations

import json

import httpx
from api_helpers import job_body, wait_for


async def read_events(api: httpx.AsyncClient, job_id: str) -> list[tuple[str, dict]]:
    events: list[tuple[str, dict]] = []
    kind = "message"
    async with api.stream("GET", f"/v1/jobs/{job_id}/events") as r:
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/event-stream")
        async for line in r.aiter_lines():
            if line.startswith("event:"):
                kind = line.split(":", 1)[1].strip()
            elif line.startswith("data:"):
                events.append((kind, json.loads(line.split(":", 1)[1])))
    return events


async def test_stream_until_the_job_ends(api: httpx.AsyncClient, shape: dict) -> None:
    job = (
        await api.post("/v1/jobs", json=job_body({"id": shape["id"]}, budget={"deadline_s": 0.8}))
    ).json()
    events = await read_events(api, job["id"])
    kinds = [k for k, _ in events]
    assert kinds[-1] == "end" and kinds.count("end") == 1
    assert kinds.count("snapshot") >= 3
    samples = [e["samples"] for _, e in events]
    assert samples == sorted(samples) and samples[-1] > 0
    final = events[-1][1]
    assert final["status"] == "done" and final["stop_reason"] == "deadline"
    assert final == (await api.get(f"/v1/jobs/{job['id']}")).json()


async def test_a_finished_job_streams_its_result(api: httpx.AsyncClient, shape: dict) -> None:
    job = (
        await api.post("/v1/jobs", json=job_body({"id": shape["id"]}, budget={"samples": 64}))
    ).json()
    await wait_for(api, job["id"])
    events = await read_events(api, job["id"])
    assert [k for k, _ in events] == ["end"] and events[0][1]["samples"] == 64
