"""Both clients over real HTTP: uvicorn on 127.0.0.1 (a free port) in a background thread."""

from __future__ import annotations

import importlib.util
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

if importlib.util.find_spec("graspbandit.service.app") is None:  # skip only if absent
    pytest.skip("the server (graspbandit.service.app) has not landed", allow_module_level=True)

from graspbandit.client import (
    AsyncClient,
    Client,
    Retry,
    TransportError,
    observations_from_mask,
)
from graspbandit.service.cli import background_server
from graspbandit.service.settings import Settings

GP = {"variance": 5e-6, "lengthscale": 0.045, "noise_floor": 1e-6}


@pytest.fixture(scope="module")
def server_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    db = Path(tmp_path_factory.mktemp("uvicorn")) / "jobs.db"
    settings = Settings(db=str(db), sampler="local", api_keys=[], snapshot_interval_s=0.05)
    with background_server(settings) as url:
        with Client(url) as c:
            deadline = time.monotonic() + 30
            while not c.ready().ready and time.monotonic() < deadline:
                time.sleep(0.05)
        yield url


def disk() -> dict:
    yy, xx = np.mgrid[0:16, 0:16]
    obs = observations_from_mask((xx - 7.5) ** 2 + (yy - 7.5) ** 2 < 25, 0.01, noise=1e-6)
    return {"observations": obs, "gp": GP}


def test_sync_stream_arrives_while_the_job_runs(server_url: str) -> None:
    with Client(server_url) as client:
        assert client.health().status == "ok"
        shape = client.create_shape(**disk())
        job = client.submit(shape=shape, generate=30, budget={"deadline_s": 2.0})
        seen: list[tuple[float, int]] = []  # (wall clock on receipt, samples)
        for snap in job.stream(timeout=60):
            seen.append((time.time(), snap.samples))
        final = job.last
        assert final is not None and final.done and final.stop_reason == "deadline"
        assert final.finished_at is not None
        running = [t for t, s in seen[:-1] if s > 0]
        # Snapshots come while the job runs (same machine, same clock), not all at its end.
        assert len(running) >= 2
        assert running[0] < final.finished_at - 0.1
        assert [s for _, s in seen] == sorted(s for _, s in seen)


async def test_async_client_over_http(server_url: str) -> None:
    async with AsyncClient(server_url) as client:
        shape = await client.create_shape(**disk())
        job = await client.submit(shape=shape.id, generate=5, budget={"samples": 200})
        out = await job.wait(timeout=60, stream=True)
        assert out.status == "done" and out.samples <= 200
        planned = await client.plan(shape=shape.id, generate=5, budget={"samples": 200})
        assert planned.status == "done" and planned.id != out.id


def test_connection_refused_is_retried_then_raised() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again when the block ends: nothing listens
    with Client(f"http://127.0.0.1:{port}", retries=Retry(retries=2, backoff_factor=0.01)) as c:
        t0 = time.monotonic()
        with pytest.raises(TransportError, match="after 3 attempts"):
            c.get_job("job_x")
        assert time.monotonic() - t0 < 5
