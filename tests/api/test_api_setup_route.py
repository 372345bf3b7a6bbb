"""The job's set-up route on the wire: default, named in the settings, validated (issue #14)."""

from __future__ import annotations

import httpx
from api_helpers import job_body, wait_for


async def test_default_route_is_lowrank_and_named_in_the_settings(
    api: httpx.AsyncClient, shape: dict
) -> None:
    job = (
        await api.post("/v1/jobs", json=job_body({"id": shape["id"]}, budget={"samples": 200}))
    ).json()
    done = await wait_for(api, job["id"])
    assert done["status"] == "done" and done["settings"]["setup"] == "lowrank"


async def test_exact_route_can_be_chosen(api: httpx.AsyncClient, shape: dict) -> None:
    body = job_body({"id": shape["id"]}, budget={"samples": 200}, setup="exact")
    job = (await api.post("/v1/jobs", json=body)).json()
    done = await wait_for(api, job["id"])
    assert done["status"] == "done" and done["settings"]["setup"] == "exact"


async def test_unknown_route_is_a_4xx_naming_the_field(api: httpx.AsyncClient, shape: dict) -> None:
    r = await api.post("/v1/jobs", json=job_body({"id": shape["id"]}, setup="local"))
    assert 400 <= r.status_code < 500
    assert "setup" in r.text


async def test_a_deadline_job_builds_its_arms_in_nominal_order(
    api: httpx.AsyncClient, shape: dict
) -> None:
    # The set-up that overlaps sampling (deadline jobs) is ordered by nominal quality and
    # says so; a job without a deadline builds each arm in its first pull (no order).
    body = job_body({"id": shape["id"]}, budget={"deadline_s": 0.3})
    done = await wait_for(api, (await api.post("/v1/jobs", json=body)).json()["id"])
    assert done["status"] == "done" and done["settings"]["setup_order"] == "nominal"
    body = job_body({"id": shape["id"]}, budget={"samples": 200})
    done = await wait_for(api, (await api.post("/v1/jobs", json=body)).json()["id"])
    assert done["settings"]["setup_order"] is None


async def test_exact_route_over_the_memory_bound_is_refused_at_submit_for_a_stored_shape(
    api: httpx.AsyncClient, shape: dict, monkeypatch
) -> None:
    # A stored shape is refused at submit, as an inline one is, not when the job starts.
    from graspbandit.service import admission

    monkeypatch.setattr(admission, "MEMORY_LIMIT_BYTES", 1024)  # every shape is too big
    before = (await api.get("/v1/jobs")).json()
    r = await api.post("/v1/jobs", json=job_body({"id": shape["id"]}, setup="exact"))
    assert r.status_code in (413, 422), r.text
    assert "body.setup" in r.text and "use 'lowrank'" in r.text
    assert (await api.get("/v1/jobs")).json() == before  # no job was stored
    ok = await api.post("/v1/jobs", json=job_body({"id": shape["id"]}, budget={"samples": 100}))
    assert ok.status_code == 202  # the default (lowrank) route is not bound by it
