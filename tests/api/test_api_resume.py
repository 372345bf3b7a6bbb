"""Shutdown checkpoints live jobs; the next start resumes them (in-process)."""

from __future__ import annotations

import asyncio

from api_helpers import job_body, serve, settings, shape_body, wait_for


async def test_shutdown_checkpoints_and_start_resumes(tmp_path) -> None:
    s = settings(tmp_path, checkpoint_interval_s=30.0)  # only the shutdown checkpoint counts
    async with serve(s) as api:
        sid = (await api.post("/v1/shapes", json=shape_body())).json()["id"]
        done = (
            await api.post("/v1/plan", json=job_body({"id": sid}, budget={"samples": 100}))
        ).json()
        job = (
            await api.post("/v1/jobs", json=job_body({"id": sid}, budget={"deadline_s": 2.0}))
        ).json()
        while (await api.get(f"/v1/jobs/{job['id']}")).json()["samples"] < 200:
            await asyncio.sleep(0.02)
        queued = (
            await api.post("/v1/jobs", json=job_body({"id": sid}, budget={"samples": 50}))
        ).json()
    async with serve(s) as api:
        out = (await api.get(f"/v1/jobs/{job['id']}")).json()
        assert out["status"] in ("queued", "running") and out["samples"] >= 200
        final = await wait_for(api, job["id"])
        assert final["stop_reason"] == "deadline" and final["samples"] > out["samples"]
        assert 2.0 <= final["elapsed_s"] < 2.5
        assert (await wait_for(api, queued["id"]))["samples"] == 50
        assert (await api.get(f"/v1/jobs/{done['id']}")).json()["samples"] == 100
