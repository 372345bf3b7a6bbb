"""/v1/jobs: submit, anytime reads, arms, listing, cancel, idempotency, limits, admission."""

from __future__ import annotations

import asyncio
import time

import httpx
import pytest
from api_helpers import job_body, serve, settings, shape_body, two_finger_grasps, wait_for

from graspbandit.service.policies import DEFAULT_POLICY

ARM_FIELDS = {"index", "mean", "ci", "pulls", "active", "lines"}


async def test_submit_returns_at_once_then_finishes(api: httpx.AsyncClient, shape: dict) -> None:
    r = await api.post("/v1/jobs", json=job_body({"id": shape["id"]}, top_k=3))
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["status"] in ("queued", "running")
    assert r.headers["location"] == f"/v1/jobs/{job['id']}"
    done = await wait_for(api, job["id"])
    assert done["status"] == "done" and done["stop_reason"] == "deadline"
    assert done["samples"] > 0 and done["elapsed_s"] >= 0.5
    best = done["best"]
    assert set(best) >= ARM_FIELDS and len(best["lines"]) == 2
    assert best["ci"][0] <= best["mean"] <= best["ci"][1]
    assert 1 <= len(done["top"]) <= 3 and done["top"][0]["index"] == best["index"]
    assert 1 <= done["active"] <= 6
    s = done["settings"]
    assert s["policy"] == DEFAULT_POLICY and s["budget"]["deadline_s"] == 0.5
    assert len(s["center_of_mass"]) == 2 and s["torque_scale"] > 0  # resolved from the shape
    assert s["friction"] == 0.5 and s["line_points"] == 50 and s["seed"] == 0


async def test_inline_shape_and_generated_grasps(api: httpx.AsyncClient) -> None:
    body = {"shape": shape_body(), "generate": {"count": 5, "seed": 3}, "budget": {"samples": 400}}
    job = (await api.post("/v1/jobs", json=body)).json()
    done = await wait_for(api, job["id"])
    assert done["status"] == "done" and done["stop_reason"] == "budget"
    assert done["samples"] == 400
    assert (await api.get(f"/v1/shapes/{done['shape_id']}")).status_code == 200
    arms = (await api.get(f"/v1/jobs/{job['id']}/arms", params={"lines": True})).json()
    assert len(arms["arms"]) == 5 and all(len(a["lines"]) == 2 for a in arms["arms"])


async def test_arms_list_every_arm(api: httpx.AsyncClient, shape: dict) -> None:
    job = (
        await api.post("/v1/jobs", json=job_body({"id": shape["id"]}, budget={"samples": 300}))
    ).json()
    done = await wait_for(api, job["id"])
    r = await api.get(f"/v1/jobs/{job['id']}/arms")
    assert r.status_code == 200
    arms = r.json()
    assert arms["job_id"] == job["id"] and arms["status"] == "done"
    assert [a["index"] for a in arms["arms"]] == list(range(6))
    assert sum(a["pulls"] for a in arms["arms"]) == done["samples"] == 300
    for a in arms["arms"]:
        assert a["ci"][0] <= a["ci"][1] and isinstance(a["active"], bool)


async def test_seeded_jobs_are_reproducible(api: httpx.AsyncClient, shape: dict) -> None:
    body = job_body({"id": shape["id"]}, budget={"samples": 500}, seed=11)
    ids = [(await api.post("/v1/jobs", json=body)).json()["id"] for _ in range(2)]
    for i in ids:
        await wait_for(api, i)
    a, b = [(await api.get(f"/v1/jobs/{i}/arms")).json()["arms"] for i in ids]
    assert a == b


async def test_list_is_paginated_and_filtered(api: httpx.AsyncClient, shape: dict) -> None:
    ids = []
    for _ in range(3):
        r = await api.post("/v1/jobs", json=job_body({"id": shape["id"]}, budget={"samples": 50}))
        ids.append(r.json()["id"])
    for i in ids:
        await wait_for(api, i)
    page = (await api.get("/v1/jobs", params={"limit": 2})).json()
    assert [j["id"] for j in page["items"]] == ids[::-1][:2]
    assert page["next_cursor"]
    rest = (await api.get("/v1/jobs", params={"limit": 2, "cursor": page["next_cursor"]})).json()
    assert [j["id"] for j in rest["items"]] == [ids[0]] and rest["next_cursor"] is None
    done = (await api.get("/v1/jobs", params={"status": "done"})).json()
    assert len(done["items"]) == 3
    assert (await api.get("/v1/jobs", params={"status": "running"})).json()["items"] == []
    r = await api.get("/v1/jobs", params={"cursor": "zz"})
    assert r.status_code == 422


async def test_cancel_keeps_the_anytime_answer(api: httpx.AsyncClient, shape: dict) -> None:
    job = (
        await api.post("/v1/jobs", json=job_body({"id": shape["id"]}, budget={"deadline_s": 30}))
    ).json()
    await wait_for(api, job["id"], statuses=("running",))
    while (await api.get(f"/v1/jobs/{job['id']}")).json()["samples"] == 0:
        await asyncio.sleep(0.05)
    r = await api.delete(f"/v1/jobs/{job['id']}")
    assert r.status_code == 200
    out = r.json()
    assert out["status"] == "cancelled" and out["stop_reason"] == "cancelled"
    assert out["samples"] > 0 and out["best"] is not None
    again = await api.delete(f"/v1/jobs/{job['id']}")  # stopped: returned unchanged
    assert again.status_code == 200 and again.json()["status"] == "cancelled"


async def test_idempotency_key(api: httpx.AsyncClient, shape: dict) -> None:
    body = job_body({"id": shape["id"]}, budget={"samples": 100})
    h = {"Idempotency-Key": "submit-1"}
    first = await api.post("/v1/jobs", json=body, headers=h)
    second = await api.post("/v1/jobs", json=body, headers=h)
    assert first.status_code == second.status_code == 202
    assert first.json()["id"] == second.json()["id"]
    await wait_for(api, first.json()["id"])
    third = await api.post("/v1/jobs", json=body, headers=h)  # after it finished, too
    assert third.json()["id"] == first.json()["id"]
    assert len((await api.get("/v1/jobs")).json()["items"]) == 1
    other = dict(body, seed=5)
    r = await api.post("/v1/jobs", json=other, headers=h)
    assert r.status_code == 409 and r.json()["code"] == "idempotency_key_reused"
    r = await api.post("/v1/plan", json=body, headers=h)  # the plan call shares the keys
    assert r.status_code == 200 and r.json()["id"] == first.json()["id"]


async def test_unknown_ids(api: httpx.AsyncClient) -> None:
    for path in ("/v1/jobs/job_x", "/v1/jobs/job_x/arms", "/v1/jobs/job_x/events"):
        r = await api.get(path)
        assert r.status_code == 404 and r.json()["code"] == "job_not_found", path
    assert (await api.delete("/v1/jobs/job_x")).status_code == 404
    r = await api.post("/v1/jobs", json=job_body({"id": "shp_missing"}))
    assert r.status_code == 404 and r.json()["details"][0]["field"] == "body.shape.id"


@pytest.mark.parametrize(
    ("fields", "field"),
    [
        ({"policy": "nope"}, "body.policy"),
        ({"policy_params": {"beta": 2.0}}, "body.policy_params.beta"),
        ({"policy_params": {"bogus": 1}}, "body.policy_params"),
        ({"policy": "successive_elimination", "confidence": {"epsilon": 0.1}}, "body.policy"),
        (
            {"confidence": {"epsilon": 0.1}, "policy_params": {"delta": 0.1}},
            "body.policy_params.delta",
        ),
        ({"friction": -1}, "body.friction"),
        ({"generate": {"count": 3}}, "body"),
        ({"grasps": [{"lines": [[[0, 0], [0, 0]], [[1, 1], [0, 0]]]}]}, "body.grasps[0]"),
        ({"grasps": [{"lines": [[[0, 0], [1, 1]]]}]}, "body.grasps[0].lines"),
        ({"budget": {"deadline_s": 0}}, "body.budget.deadline_s"),
        ({"confidence": {"delta": 1.5}}, "body.confidence.delta"),
    ],
)
async def test_bad_jobs_name_the_field(
    api: httpx.AsyncClient, shape: dict, fields: dict, field: str
) -> None:
    r = await api.post("/v1/jobs", json=job_body({"id": shape["id"]}, **fields))
    assert r.status_code == 422, r.text
    assert r.json()["details"][0]["field"] == field, r.json()


@pytest.mark.parametrize(
    ("fields", "status", "field"),
    [
        ({"grasps": two_finger_grasps(9)}, 413, "body.grasps"),
        ({"grasps": None, "generate": {"count": 9}}, 413, "body.generate.count"),
        (
            {"grasps": [{"lines": [[[0.0, 0.1 * i], [0.15, 0.15]] for i in range(4)]}]},
            422,
            "body.grasps[0].lines",
        ),
        ({"line_points": 61}, 422, "body.line_points"),
        ({"budget": {"samples": 10_001}}, 422, "body.budget.samples"),
        ({"budget": {"deadline_s": 5.5}}, 422, "body.budget.deadline_s"),
    ],
)
async def test_limits(tmp_path, fields: dict, status: int, field: str) -> None:
    s = settings(
        tmp_path,
        max_grasps=8,
        max_lines_per_grasp=3,
        max_line_points=60,
        max_budget_samples=10_000,
        max_deadline_s=5.0,
    )
    async with serve(s) as api:
        sid = (await api.post("/v1/shapes", json=shape_body())).json()["id"]
        r = await api.post("/v1/jobs", json=job_body({"id": sid}, **fields))
        assert r.status_code == status, r.text
        detail = r.json()["details"][0]
        assert detail["field"] == field and "limit" in detail["reason"]


async def test_total_lines_limit(tmp_path) -> None:
    async with serve(settings(tmp_path, max_total_lines=10)) as api:
        sid = (await api.post("/v1/shapes", json=shape_body())).json()["id"]
        r = await api.post("/v1/jobs", json=job_body({"id": sid}))  # 6 plans x 2 lines
        assert r.status_code == 413 and r.json()["details"][0]["field"] == "body.grasps"


async def test_concurrent_jobs_per_key(tmp_path) -> None:
    async with serve(settings(tmp_path, max_jobs_per_key=1, retry_after_s=3)) as api:
        sid = (await api.post("/v1/shapes", json=shape_body())).json()["id"]
        first = (
            await api.post("/v1/jobs", json=job_body({"id": sid}, budget={"deadline_s": 30}))
        ).json()
        r = await api.post("/v1/jobs", json=job_body({"id": sid}))
        assert r.status_code == 429 and r.headers["retry-after"] == "3"
        assert r.json()["code"] == "too_many_jobs"
        await api.delete(f"/v1/jobs/{first['id']}")
        assert (await api.post("/v1/jobs", json=job_body({"id": sid}))).status_code == 202


async def test_queueing_and_saturation(tmp_path) -> None:
    # admission_max_wait=0: only the queue length limits admission here.
    s = settings(tmp_path, max_running_jobs=1, max_queued_jobs=1, admission_max_wait=0)
    async with serve(s) as api:
        sid = (await api.post("/v1/shapes", json=shape_body())).json()["id"]
        long = job_body({"id": sid}, budget={"deadline_s": 30})
        a = (await api.post("/v1/jobs", json=long)).json()
        await wait_for(api, a["id"], statuses=("running",))
        b = (await api.post("/v1/jobs", json=job_body({"id": sid}))).json()
        await asyncio.sleep(0.2)
        assert (await api.get(f"/v1/jobs/{b['id']}")).json()["status"] == "queued"
        r = await api.post("/v1/jobs", json=job_body({"id": sid}))
        assert r.status_code == 503 and "retry-after" in r.headers
        assert r.json()["code"] == "saturated"
        await api.delete(f"/v1/jobs/{a['id']}")
        assert (await wait_for(api, b["id"]))["status"] == "done"
        metrics = (await api.get("/metrics")).text
        assert 'graspbandit_jobs{status="done"} 1.0' in metrics
        assert 'graspbandit_jobs{status="cancelled"} 1.0' in metrics


async def test_cancel_a_queued_job(tmp_path) -> None:
    async with serve(settings(tmp_path, max_running_jobs=1, admission_max_wait=0)) as api:
        sid = (await api.post("/v1/shapes", json=shape_body())).json()["id"]
        a = (
            await api.post("/v1/jobs", json=job_body({"id": sid}, budget={"deadline_s": 30}))
        ).json()
        b = (await api.post("/v1/jobs", json=job_body({"id": sid}))).json()
        r = await api.delete(f"/v1/jobs/{b['id']}")
        assert r.json()["status"] == "cancelled" and r.json()["samples"] == 0
        await api.delete(f"/v1/jobs/{a['id']}")


async def test_confidence_target(api: httpx.AsyncClient, shape: dict) -> None:
    good = {"lines": [[[0.15, 0.02], [0.15, 0.15]], [[0.15, 0.28], [0.15, 0.15]]]}
    miss = {"lines": [[[0.0, 0.0], [0.0, 0.01]], [[0.3, 0.3], [0.3, 0.29]]]}  # no contact
    body = {
        "shape": {"id": shape["id"]},
        "grasps": [good, miss],
        "confidence": {"epsilon": 0.05, "delta": 0.05},
        "budget": {"deadline_s": 20},
    }
    job = (await api.post("/v1/jobs", json=body)).json()
    assert job["settings"]["policy"] == "lucb_betting"  # settings.confidence_policy
    assert job["settings"]["policy_params"]["epsilon"] == 0.05
    done = await wait_for(api, job["id"])
    assert done["stop_reason"] in ("confidence", "single_arm")
    assert done["best"]["index"] == 0


async def test_concurrent_submits_respect_the_key_limit(tmp_path) -> None:
    async with serve(settings(tmp_path, max_jobs_per_key=2)) as api:
        sid = (await api.post("/v1/shapes", json=shape_body())).json()["id"]
        body = job_body({"id": sid}, budget={"deadline_s": 30})
        rs = await asyncio.gather(*[api.post("/v1/jobs", json=body) for _ in range(6)])
        codes = sorted(r.status_code for r in rs)
        assert codes == [202, 202, 429, 429, 429, 429]
        for r in rs:
            if r.status_code == 202:
                await api.delete(f"/v1/jobs/{r.json()['id']}")


async def test_cancelling_one_job_does_not_cancel_a_shared_fit(api: httpx.AsyncClient) -> None:
    body = {
        "shape": shape_body(n=20, fit=True),
        "grasps": two_finger_grasps(1) * 2,
        "budget": {"samples": 100},
    }
    a = (await api.post("/v1/jobs", json=body)).json()
    b = (await api.post("/v1/jobs", json=dict(body, seed=1))).json()
    inflight = api.app.state.shapes._inflight  # type: ignore[attr-defined]
    while not inflight:  # both wait for the one fit of their shape
        await asyncio.sleep(0.001)
    assert (await api.delete(f"/v1/jobs/{a['id']}")).json()["status"] == "cancelled"
    assert inflight, "the fit was still running when its first job was cancelled"
    done = await wait_for(api, b["id"])
    assert done["status"] == "done" and done["samples"] == 100


async def test_a_job_that_would_wait_past_its_deadline_gets_503_at_once(tmp_path) -> None:
    s = settings(tmp_path, max_running_jobs=1, retry_after_s=5)
    async with serve(s) as api:
        sid = (await api.post("/v1/shapes", json=shape_body())).json()["id"]
        a = (
            await api.post("/v1/jobs", json=job_body({"id": sid}, budget={"deadline_s": 3}))
        ).json()
        await wait_for(api, a["id"], statuses=("running",))
        # ~3 s until the slot frees: a 0.5-s plan would be answered after ~3.5 s.
        t0 = time.perf_counter()
        r = await api.post("/v1/plan", json=job_body({"id": sid}))
        assert time.perf_counter() - t0 < 1.0
        assert r.status_code == 503 and r.json()["code"] == "saturated", r.text
        assert "deadline" in r.json()["message"]
        # Retry-After: the expected wait rounded up, at most retry_after_s.
        assert 1 <= int(r.headers["retry-after"]) <= 3
        # A job with a long deadline can wait 3 s (10 % of 60 s): it is queued.
        b = await api.post("/v1/jobs", json=job_body({"id": sid}, budget={"deadline_s": 60}))
        assert b.status_code == 202, b.text
        assert b.json()["status"] == "queued"
        # A job that gives no deadline (a batch job) is never refused for the wait.
        c = await api.post("/v1/jobs", json=job_body({"id": sid}, budget={"samples": 1000}))
        assert c.status_code == 202, c.text
        await api.delete(f"/v1/jobs/{c.json()['id']}")
        metrics = (await api.get("/metrics")).text
        assert "graspbandit_jobs_rejected_late_total 1.0" in metrics
        await api.delete(f"/v1/jobs/{b.json()['id']}")
        await api.delete(f"/v1/jobs/{a['id']}")
