"""POST /v1/plan: blocks until the job stops; the deadline is honoured."""

from __future__ import annotations

import time

import httpx
from api_helpers import job_body

from graspbandit.service.policies import DEFAULT_POLICY


async def test_plan_honours_the_deadline(api: httpx.AsyncClient, shape: dict) -> None:
    body = job_body({"id": shape["id"]}, budget={"deadline_s": 0.5})
    warm = await api.post("/v1/plan", json=body)  # first call builds the line distributions
    assert warm.status_code == 200, warm.text
    worst = 0.0
    for seed in range(3):
        t0 = time.perf_counter()
        r = await api.post("/v1/plan", json=dict(body, seed=seed))
        worst = max(worst, time.perf_counter() - t0)
        out = r.json()
        assert r.status_code == 200 and out["status"] == "done"
        assert out["stop_reason"] == "deadline" and out["settings"]["policy"] == DEFAULT_POLICY
        assert out["samples"] > 0 and out["best"]["lines"]
    assert worst <= 0.5 * 1.10 + 0.05, worst


async def test_plan_with_a_budget_returns_the_final_answer(
    api: httpx.AsyncClient, shape: dict
) -> None:
    r = await api.post("/v1/plan", json=job_body({"id": shape["id"]}, budget={"samples": 240}))
    out = r.json()
    assert out["status"] == "done" and out["stop_reason"] == "budget"
    assert out["samples"] == 240 and out["finished_at"] >= out["started_at"]
    assert (await api.get(f"/v1/jobs/{out['id']}")).json()["samples"] == 240


async def test_plan_validation_errors(api: httpx.AsyncClient, shape: dict) -> None:
    r = await api.post("/v1/plan", json={"shape": {"id": shape["id"]}})
    assert r.status_code == 422
    assert "exactly one of 'grasps' or 'generate'" in r.json()["details"][0]["reason"]
    r = await api.post(
        "/v1/plan", content=b"{not json", headers={"content-type": "application/json"}
    )
    assert r.status_code == 422 and r.json()["code"] == "invalid_request"
