"""Both clients against the real app in-process, its lifespan running:
``httpx.ASGITransport`` (the blocking client reaches it through an anyio portal).
Shapes use fixed GPIS parameters, so
nothing is fitted and every test takes well under a second of sampling."""

from __future__ import annotations

import contextlib
import importlib.util
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

if importlib.util.find_spec("graspbandit.service.app") is None:  # skip only if absent
    pytest.skip("the server (graspbandit.service.app) has not landed", allow_module_level=True)

from anyio.from_thread import start_blocking_portal
from client_fakes import SyncASGITransport
from fastapi import FastAPI

from graspbandit.client import (
    AsyncClient,
    Client,
    Conflict,
    GridObservationsIn,
    NotFound,
    PayloadTooLarge,
    RateLimited,
    Unauthorized,
    ValidationFailed,
    observations_from_mask,
    random_grasps,
)
from graspbandit.service.app import create_app
from graspbandit.service.settings import Settings

GP = {"variance": 5e-6, "lengthscale": 0.045, "noise_floor": 1e-6}
KEY = "integration-key-1"


def disk_observations() -> GridObservationsIn:
    yy, xx = np.mgrid[0:16, 0:16]
    return observations_from_mask((xx - 7.5) ** 2 + (yy - 7.5) ** 2 < 25, 0.01, noise=1e-6)


def make_settings(tmp_path: Path, **overrides: Any) -> Settings:
    base = {
        "db": str(tmp_path / "jobs.db"),
        "sampler": "local",
        "api_keys": [KEY],
        "snapshot_interval_s": 0.02,
    }
    return Settings(**{**base, **overrides})


@contextlib.asynccontextmanager
async def running_app(settings: Settings) -> AsyncIterator[tuple[FastAPI, AsyncClient]]:
    app = create_app(settings)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with AsyncClient(
            "http://graspbandit.test", api_key=KEY, transport=transport
        ) as client:
            for _ in range(200):
                if (await client.ready()).ready:
                    break
            yield app, client


@pytest.fixture
async def aclient(tmp_path: Path) -> AsyncIterator[AsyncClient]:
    async with running_app(make_settings(tmp_path)) as (_, client):
        yield client


@pytest.fixture
def client(tmp_path: Path) -> Iterator[Client]:
    app = create_app(make_settings(tmp_path))
    with (
        start_blocking_portal() as portal,
        portal.wrap_async_context_manager(app.router.lifespan_context(app)),
        Client(
            "http://graspbandit.test", api_key=KEY, transport=SyncASGITransport(app, portal)
        ) as c,
    ):
        for _ in range(200):
            if c.ready().ready:
                break
        yield c


async def test_async_shape_job_stream_arms_and_picture(aclient: AsyncClient) -> None:
    shape = await aclient.create_shape(disk_observations(), gp=GP)
    assert shape.gp.lengthscale == GP["lengthscale"] and shape.gp.mean is not None
    assert np.allclose(shape.center_of_mass, [0.075, 0.075], atol=1e-3)
    assert (await aclient.get_shape(shape.id)).id == shape.id

    grasps = random_grasps(shape.center_of_mass, shape.torque_scale, 8, seed=1)
    job = await aclient.submit(shape=shape, grasps=grasps, budget={"samples": 600}, top_k=3)
    snaps = [s async for s in job.stream(timeout=60)]
    final = snaps[-1]
    assert final.status == "done" and final.stop_reason in ("budget", "single_arm", "confidence")
    assert all(not s.done for s in snaps[:-1])
    assert final.best is not None and final.best.ci[0] <= final.best.mean <= final.best.ci[1]
    assert len(final.top) <= 3 and final.samples <= 600

    arms = await job.arms()
    assert len(arms.arms) == 8 and sum(a.pulls for a in arms.arms) == final.samples
    png = await aclient.shape_image(shape.id, job=job, top=2, samples=2)
    assert png[:4] == b"\x89PNG"


async def test_async_generate_matches_the_client_helper(aclient: AsyncClient) -> None:
    shape = await aclient.create_shape(disk_observations(), gp=GP)
    job = await aclient.submit(
        shape=shape.id, generate={"count": 5, "seed": 3}, budget={"samples": 100}
    )
    await job.wait(timeout=60)
    arms = await aclient.get_arms(job.id, lines=True)
    lines = [a.lines for a in arms.arms]
    mine = random_grasps(shape.center_of_mass, shape.torque_scale, 5, seed=3)
    np.testing.assert_allclose(lines, [g.lines for g in mine], atol=1e-12)


async def test_async_idempotent_submit_returns_the_same_job(aclient: AsyncClient) -> None:
    shape = await aclient.create_shape(disk_observations(), gp=GP)
    body = {"shape": {"id": shape.id}, "generate": {"count": 4}, "budget": {"samples": 50}}
    first = await aclient.submit(body, idempotency_key="same-key")
    again = await aclient.submit(body, idempotency_key="same-key")
    assert first.id == again.id
    with pytest.raises(Conflict):
        await aclient.submit({**body, "seed": 9}, idempotency_key="same-key")


async def test_async_plan_list_and_cancel(aclient: AsyncClient) -> None:
    shape = await aclient.create_shape(disk_observations(), gp=GP)
    result = await aclient.plan(shape=shape.id, generate=4, budget={"samples": 200})
    assert result.status == "done" and result.samples <= 200
    long = await aclient.submit(shape=shape.id, generate=6, budget={"deadline_s": 60})
    cancelled = await long.cancel()
    assert cancelled.status in ("cancelled", "done")
    assert (await long.wait(timeout=30)).done
    ids = [j.id async for j in aclient.iter_jobs(limit=1)]
    assert {result.id, long.id} <= set(ids)


async def test_async_errors_name_the_field(aclient: AsyncClient) -> None:
    with pytest.raises(NotFound):
        await aclient.get_job("job_does_not_exist")
    with pytest.raises(NotFound) as info:
        await aclient.submit(shape="shp_missing", generate=3)
    assert info.value.fields == ["body.shape.id"]
    shape = await aclient.create_shape(disk_observations(), gp=GP)
    with pytest.raises(ValidationFailed) as bad:
        await aclient.submit(shape=shape.id, generate=3, budget={"deadline_s": 1e6})
    assert any("deadline" in f for f in bad.value.fields)


async def test_async_unauthorized_without_the_key(aclient: AsyncClient) -> None:
    async with AsyncClient(
        aclient.base_url, api_key="wrong-key-123", transport=aclient._http._transport
    ) as anonymous:
        with pytest.raises(Unauthorized):
            await anonymous.get_job("anything")
        assert (await anonymous.health()).status == "ok"


async def test_async_limits_payload_and_concurrency(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, max_grasps=3, max_jobs_per_key=1)
    async with running_app(settings) as (_, client):
        shape = await client.create_shape(disk_observations(), gp=GP)
        with pytest.raises(PayloadTooLarge) as big:
            await client.submit(shape=shape.id, generate=10)
        assert big.value.status == 413
        await client.submit(shape=shape.id, generate=2, budget={"deadline_s": 30})
        with pytest.raises(RateLimited) as many:
            await client.submit(shape=shape.id, generate=2, budget={"deadline_s": 30})
        assert many.value.retry_after is not None
        info = await client.info()
        assert info.limits["max_grasps"] == 3


def test_sync_client_end_to_end(client: Client) -> None:
    shape = client.create_shape(disk_observations(), gp=GP)
    job = client.submit(shape=shape, generate=6, budget={"samples": 300})
    snaps = list(job.stream(timeout=60))
    assert snaps[-1].done and snaps[-1].samples <= 300
    assert job.wait(timeout=10).id == job.id
    assert len(job.arms().arms) == 6
    result = client.plan(shape=shape.id, generate=3, budget={"samples": 90})
    assert result.status == "done"
    assert "graspbandit" in client.metrics()
    assert client.ready().ready


def test_sync_client_errors(client: Client) -> None:
    with pytest.raises(NotFound):
        client.job("job_nope").status()
    with pytest.raises(PayloadTooLarge) as big:
        client.create_shape({"sdf": np.ones((200, 200)), "origin": [0, 0], "resolution": 0.01})
    assert big.value.fields == ["body.observations.sdf"]
    shape = client.create_shape(disk_observations(), gp=GP)
    with pytest.raises(ValidationFailed) as bad:
        client.plan(shape=shape.id, generate=2, budget={"deadline_s": 1e6})
    assert bad.value.fields == ["body.budget.deadline_s"]
