"""End to end through a real uvicorn server on loopback (subprocesses).

The server is started with ``run_server`` exactly as ``graspbandit serve`` does;
the restart test kills it with SIGKILL mid-job and starts it again on the same
database: finished jobs are all still there and the running one resumes from
its last checkpoint.
"""

from __future__ import annotations

import asyncio
import json
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from api_helpers import KEY, UvicornProcess, job_body, shape_body

pytestmark = pytest.mark.slow

AUTH = {"Authorization": f"Bearer {KEY}"}


def server_env(tmp_path: Path, **extra: str) -> dict[str, str]:
    return {
        "GRASPBANDIT_DB": str(tmp_path / "graspbandit.db"),
        "GRASPBANDIT_API_KEYS": KEY,
        "GRASPBANDIT_SAMPLER": "local",
        "GRASPBANDIT_CHECKPOINT_INTERVAL_S": "0.2",
        **extra,
    }


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[UvicornProcess]:
    tmp = tmp_path_factory.mktemp("e2e")
    proc = UvicornProcess(server_env(tmp), tmp / "server.log").start()
    yield proc
    proc.stop()


def test_events_stream_live_over_http(server: UvicornProcess) -> None:
    with httpx.Client(base_url=server.url, headers=AUTH, timeout=30) as c:
        sid = c.post("/v1/shapes", json=shape_body()).json()["id"]
        job = c.post("/v1/jobs", json=job_body({"id": sid}, budget={"deadline_s": 1.5})).json()
        t0 = time.monotonic()
        arrivals: list[tuple[float, str, dict]] = []
        kind = "message"
        with c.stream("GET", f"/v1/jobs/{job['id']}/events") as r:
            for line in r.iter_lines():
                if line.startswith("event:"):
                    kind = line.split(":", 1)[1].strip()
                elif line.startswith("data:"):
                    arrivals.append(
                        (time.monotonic() - t0, kind, json.loads(line.split(":", 1)[1]))
                    )
    assert arrivals[-1][1] == "end" and arrivals[-1][2]["status"] == "done"
    running = [t for t, k, e in arrivals if k == "snapshot" and e["samples"] > 0]
    assert running and running[0] < 1.0  # snapshots arrive while the job runs


def test_client_against_server(server: UvicornProcess) -> None:
    from graspbandit.client import Client
    from graspbandit.client.errors import NotFound, ValidationFailed

    with Client(server.url, api_key=KEY) as client:
        assert client.ready()
        shape = client.create_shape(shape_body()["observations"], gp=shape_body()["gp"])
        job = client.submit(
            shape=shape.id, grasps=job_body({})["grasps"], budget={"deadline_s": 0.6}
        )
        final = job.wait(timeout=30, stream=True)
        assert final.status == "done" and final.best is not None
        assert len(client.get_arms(final.id).arms) == 6
        planned = client.plan(shape=shape.id, generate=4, budget={"samples": 200})
        assert planned.status == "done" and planned.samples == 200
        assert client.shape_image(shape.id, job=final.id)[:4] == b"\x89PNG"
        ids = [j.id for j in client.iter_jobs(limit=1)]
        assert {final.id, planned.id} <= set(ids)
        with pytest.raises(NotFound):
            client.get_job("job_missing")
        with pytest.raises(ValidationFailed) as err:  # checked by the server, not the models
            client.plan(shape=shape.id, generate=4, policy="nope")
        assert err.value.fields == ["body.policy"]
        assert "graspbandit_samples_total" in client.metrics()


def test_restart_resumes_from_the_checkpoint(tmp_path: Path) -> None:
    env = server_env(tmp_path)
    first = UvicornProcess(env, tmp_path / "server.log").start()
    try:
        with httpx.Client(base_url=first.url, headers=AUTH, timeout=30) as c:
            sid = c.post("/v1/shapes", json=shape_body()).json()["id"]
            quick = c.post("/v1/plan", json=job_body({"id": sid}, budget={"samples": 300})).json()
            assert quick["status"] == "done"
            long = c.post("/v1/jobs", json=job_body({"id": sid}, budget={"deadline_s": 4.0})).json()
            while c.get(f"/v1/jobs/{long['id']}").json()["elapsed_s"] < 1.0:
                time.sleep(0.05)
        first.kill()  # mid-job, no shutdown hook: only the periodic checkpoints remain
    finally:
        first.kill()
    db = sqlite3.connect(env["GRASPBANDIT_DB"])
    status, ckpt = db.execute(
        "SELECT status, checkpoint FROM jobs WHERE id = ?", (long["id"],)
    ).fetchone()
    db.close()
    assert status == "running" and ckpt is not None
    saved = json.loads(ckpt)
    assert saved["samples"] > 0 and saved["elapsed_s"] >= 0.5

    second = UvicornProcess(env, tmp_path / "server.log")
    second.port, second.url = first.port, first.url  # the same address, as an operator would
    second.start()
    try:
        with httpx.Client(base_url=second.url, headers=AUTH, timeout=30) as c:
            resumed = c.get(f"/v1/jobs/{long['id']}").json()
            assert resumed["status"] in ("queued", "running")
            assert resumed["samples"] >= saved["samples"]  # not from 0
            deadline = time.monotonic() + 30
            while (out := c.get(f"/v1/jobs/{long['id']}").json())["status"] != "done":
                assert time.monotonic() < deadline
                time.sleep(0.1)
            assert out["stop_reason"] == "deadline"
            assert out["samples"] > saved["samples"]
            # The deadline counts the time run before the kill, so the job did not start over.
            assert 4.0 <= out["elapsed_s"] < 4.0 + 0.5
            arms = c.get(f"/v1/jobs/{long['id']}/arms").json()["arms"]
            assert sum(a["pulls"] for a in arms) == out["samples"]
            again = c.get(f"/v1/jobs/{quick['id']}").json()
            for k in ("status", "samples", "best", "top", "stop_reason", "settings"):
                assert again[k] == quick[k], k
            listed = {j["id"] for j in c.get("/v1/jobs").json()["items"]}
            assert listed == {quick["id"], long["id"]}
    finally:
        second.stop()


def test_ray_pool_backend(tmp_path: Path) -> None:
    env = server_env(tmp_path, GRASPBANDIT_SAMPLER="ray", GRASPBANDIT_RAY_NUM_ACTORS="2")
    proc = UvicornProcess(env, tmp_path / "server.log").start()
    try:
        with httpx.Client(base_url=proc.url, headers=AUTH, timeout=60) as c:
            end = time.monotonic() + 120
            while (ready := c.get("/readyz")).status_code != 200:
                assert ready.status_code == 503 and ready.json()["ready"] is False
                assert time.monotonic() < end, ready.json()
                time.sleep(0.2)
            assert ready.json() == {"ready": True, "sampler": "ray", "pool_size": 2, "detail": None}
            sid = c.post("/v1/shapes", json=shape_body()).json()["id"]
            t0 = time.monotonic()
            out = c.post("/v1/plan", json=job_body({"id": sid}, budget={"deadline_s": 0.5})).json()
            assert time.monotonic() - t0 < 0.5 * 1.1 + 0.05 + 0.5  # + the first job's set-up
            assert out["status"] == "done" and out["samples"] > 0
            assert out["settings"]["sampler"] == "ray"
            # A plan keeps fixed batches; a job with the default (60-s) deadline
            # sizes them from the pool's measured cost: far fewer than 1,024-pull ones.
            assert (out["settings"]["batch_size"], out["settings"]["max_batch_size"]) == (
                1024,
                None,
            )
            budget = c.post(
                "/v1/plan", json=job_body({"id": sid}, budget={"samples": 200_000})
            ).json()
            assert budget["samples"] == 200_000 and budget["stop_reason"] == "budget"
            assert budget["settings"]["max_batch_size"] == 65_536
            # ... growing with the samples completed (0.25 ×) from 1,024: 25 batches.
            assert budget["settings"]["batch_growth"] == 0.25
            assert out["settings"]["batch_growth"] is None
            assert budget["batches"] <= 50, budget["batches"]  # 196 at 1,024 pulls
            assert "graspbandit_pool_size 2.0" in c.get("/metrics").text
    finally:
        proc.stop()


def test_an_oversized_body_gets_its_413_not_a_reset(server: UvicornProcess) -> None:
    body = b'{"shape": {"id": "' + b"x" * (9 * 2**20) + b'"}}'  # over the 8 MiB default

    async def send() -> list[httpx.Response]:
        async with httpx.AsyncClient(base_url=server.url, headers=AUTH, timeout=30) as c:
            fixed = [
                await c.post("/v1/plan", content=body, headers={"Content-Type": "application/json"})
                for _ in range(2)
            ]

            async def chunks():  # no Content-Length: the limit trips while streaming
                for i in range(0, len(body), 2**20):
                    yield body[i : i + 2**20]

            streamed = await c.post(
                "/v1/plan", content=chunks(), headers={"Content-Type": "application/json"}
            )
            return [*fixed, streamed]

    for r in asyncio.run(send()):
        assert r.status_code == 413
        assert r.json()["code"] == "limit_exceeded"
        assert r.json()["details"][0]["field"] == "body"
