"""/healthz, /readyz (the sampler backend's start-up), /metrics and /v1/info."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys

import httpx
import pytest
from api_helpers import GatedBackend, job_body, serve, settings, shape_body

from graspbandit.service import backends
from graspbandit.service.backends import SamplerBackend, load_backend
from graspbandit.service.policies import DEFAULT_POLICY, policy_names
from graspbandit.service.settings import Settings


@pytest.fixture
def gated(monkeypatch: pytest.MonkeyPatch) -> type[GatedBackend]:
    monkeypatch.setitem(backends.SAMPLER_BACKENDS, "local", "api_helpers:GatedBackend")
    GatedBackend.gate, GatedBackend.fail = asyncio.Event(), None
    return GatedBackend


async def test_ready_once_the_sampler_is_up(tmp_path, gated) -> None:
    async with serve(settings(tmp_path)) as api:
        assert (await api.get("/healthz")).status_code == 200
        r = await api.get("/readyz")
        assert r.status_code == 503
        assert r.json() == {
            "ready": False,
            "sampler": "local",
            "pool_size": 0,
            "detail": "sampler starting",
        }
        sid = (await api.post("/v1/shapes", json=shape_body())).json()["id"]
        r = await api.post("/v1/plan", json=job_body({"id": sid}))
        assert r.status_code == 503 and r.json()["code"] == "not_ready"
        assert "retry-after" in r.headers
        gated.gate.set()
        for _ in range(100):
            if (r := await api.get("/readyz")).status_code == 200:
                break
            await asyncio.sleep(0.01)
        assert r.json()["ready"] is True and r.json()["pool_size"] >= 1
        r = await api.post("/v1/plan", json=job_body({"id": sid}, budget={"samples": 50}))
        assert r.status_code == 200 and r.json()["samples"] == 50


async def test_a_sampler_that_fails_to_start(tmp_path, gated) -> None:
    gated.fail = "no cluster at ray://nowhere"
    gated.gate.set()
    async with serve(settings(tmp_path)) as api:
        await asyncio.sleep(0.05)
        r = await api.get("/readyz")
        assert r.status_code == 503
        assert r.json()["detail"] == "RuntimeError: no cluster at ray://nowhere"


def test_backends_load_on_demand() -> None:
    backend = load_backend(Settings(db=":memory:", sampler="local"))
    assert isinstance(backend, SamplerBackend) and backend.name == "local"
    assert backends.SAMPLER_BACKENDS["ray"] == "graspbandit.service.backends:RayBackend"
    ray = load_backend(Settings(db=":memory:", sampler="ray"))
    assert ray.name == "ray" and not ray.ready  # nothing started (Ray is imported by start())


def test_the_app_does_not_import_ray() -> None:
    code = (
        "import sys; from graspbandit.service.app import create_app; create_app(); "
        "assert 'ray' not in sys.modules, 'ray imported'"
    )
    subprocess.run(
        [sys.executable, "-c", code], check=True, env={**os.environ, "GRASPBANDIT_DB": ":memory:"}
    )


async def test_metrics_after_a_job(api: httpx.AsyncClient, shape: dict) -> None:
    await api.post("/v1/plan", json=job_body({"id": shape["id"]}, budget={"samples": 512}))
    text = (await api.get("/metrics")).text
    for line in (
        'graspbandit_jobs{status="done"} 1.0',
        "graspbandit_samples_total 512.0",
        "graspbandit_jobs_submitted_total 1.0",
        'graspbandit_jobs_finished_total{status="done",stop_reason="budget"} 1.0',
        "graspbandit_pool_ready 1.0",
        "graspbandit_jobs_running 0.0",
    ):
        assert line in text, line
    assert "graspbandit_samples_per_second" in text
    assert (
        'graspbandit_request_duration_seconds_count{method="POST",route="/v1/plan",'
        'status="200"} 1.0' in text
    )
    latency = [ln for ln in text.splitlines() if ln.startswith("graspbandit_request_")]
    assert not any("shp_" in ln or "job_" in ln for ln in latency)  # templates, not ids


async def test_info(api: httpx.AsyncClient) -> None:
    info = (await api.get("/v1/info")).json()
    assert info["api_version"] == "v1" and info["default_policy"] == DEFAULT_POLICY
    assert info["policies"] == policy_names() and info["auth"] is True
    assert info["limits"]["max_grasps"] == 5000


async def test_openapi_lists_the_fixed_names(api: httpx.AsyncClient) -> None:
    paths = (await api.get("/openapi.json")).json()["paths"]
    for path in (
        "/v1/shapes",
        "/v1/shapes/{shape_id}",
        "/v1/shapes/{shape_id}/image.png",
        "/v1/jobs",
        "/v1/jobs/{job_id}",
        "/v1/jobs/{job_id}/arms",
        "/v1/jobs/{job_id}/events",
        "/v1/plan",
        "/healthz",
        "/readyz",
        "/metrics",
    ):
        assert path in paths, path
    assert set(paths["/v1/jobs/{job_id}"]) == {"get", "delete"}
    assert (await api.get("/docs")).status_code == 200


async def test_local_backend_rewards_equal_the_local_sampler(ellipse_gpis) -> None:
    import numpy as np
    from api_helpers import two_finger_grasps

    from graspbandit.service.sampling import LocalSampler, batch_seed
    from graspbandit.workers.evaluator import GraspEvaluator

    plans = [np.asarray(g["lines"]) for g in two_finger_grasps(5, seed=2)]
    arms, counts = np.array([0, 3, 4]), np.array([7, 2, 5])
    reference = await LocalSampler(GraspEvaluator(ellipse_gpis, plans)).sample(
        arms, counts, batch_seed(3, 1)
    )
    backend = load_backend(Settings(db=":memory:", sampler="local"))
    await backend.start()
    try:
        sampler = backend.sampler(GraspEvaluator(ellipse_gpis, plans), job_id="j")
        got = await sampler.sample(arms, counts, batch_seed(3, 1))
    finally:
        await backend.close()
    assert all(np.array_equal(a, b) for a, b in zip(got, reference, strict=True))
