"""API keys: 401 without, other keys' jobs invisible, keys stored hashed, loopback rule."""

from __future__ import annotations

import hashlib
import sqlite3

import httpx
import pytest
from api_helpers import KEY, OTHER_KEY, job_body, serve, settings, shape_body, wait_for

from graspbandit.service.app import run_server
from graspbandit.service.auth import check_bind
from graspbandit.service.settings import Settings


async def test_calls_need_a_key(api: httpx.AsyncClient) -> None:
    bare = {"Authorization": ""}
    for method, path in (
        ("GET", "/v1/jobs"),
        ("POST", "/v1/shapes"),
        ("GET", "/v1/info"),
        ("GET", "/v1/jobs/job_x"),
        ("POST", "/v1/plan"),
        ("GET", "/metrics"),
    ):
        r = await api.request(method, path, headers=bare)
        assert r.status_code == 401, (method, path)
        assert r.headers["www-authenticate"] == "Bearer"
        assert r.json()["code"] == "unauthorized"
    r = await api.get("/v1/jobs", headers={"Authorization": "Bearer not-a-key-of-ours"})
    assert r.status_code == 401 and r.json()["message"] == "unknown API key"
    r = await api.get("/v1/jobs", headers={"Authorization": f"Basic {KEY}"})
    assert r.status_code == 401


async def test_probes_and_docs_are_open(api: httpx.AsyncClient) -> None:
    bare = {"Authorization": ""}
    assert (await api.get("/healthz", headers=bare)).json() == {"status": "ok"}
    ready = await api.get("/readyz", headers=bare)
    assert ready.status_code == 200 and ready.json()["ready"] is True
    assert (await api.get("/openapi.json", headers=bare)).status_code == 200


async def test_jobs_belong_to_their_key(api: httpx.AsyncClient, shape: dict) -> None:
    job = (
        await api.post("/v1/jobs", json=job_body({"id": shape["id"]}, budget={"samples": 50}))
    ).json()
    await wait_for(api, job["id"])
    bob = {"Authorization": f"Bearer {OTHER_KEY}"}
    for path in (
        f"/v1/jobs/{job['id']}",
        f"/v1/jobs/{job['id']}/arms",
        f"/v1/jobs/{job['id']}/events",
        f"/v1/shapes/{shape['id']}",
    ):
        assert (await api.get(path, headers=bob)).status_code == 404, path
    assert (await api.delete(f"/v1/jobs/{job['id']}", headers=bob)).status_code == 404
    assert (await api.get("/v1/jobs", headers=bob)).json()["items"] == []
    assert len((await api.get("/v1/jobs")).json()["items"]) == 1
    # Bob cannot run jobs on Alice's shape by id, but may send the same observations.
    r = await api.post("/v1/jobs", json=job_body({"id": shape["id"]}), headers=bob)
    assert r.status_code == 404
    r = await api.post("/v1/shapes", json=shape_body(), headers=bob)
    assert r.status_code == 200 and r.json()["id"] == shape["id"]
    assert (await api.get(f"/v1/shapes/{shape['id']}", headers=bob)).status_code == 200


async def test_keys_are_stored_hashed(tmp_path) -> None:
    s = settings(tmp_path, api_keys=[KEY])
    async with serve(s, KEY) as api:
        assert (await api.get("/v1/jobs")).status_code == 200
    db = sqlite3.connect(s.db)
    assert [r[0] for r in db.execute("SELECT hash FROM api_keys")] == [
        hashlib.sha256(KEY.encode()).hexdigest()
    ]
    db.close()
    raw = b"".join(p.read_bytes() for p in tmp_path.iterdir() if p.is_file())
    assert KEY.encode() not in raw


async def test_hashed_keys_in_settings(tmp_path) -> None:
    digest = hashlib.sha256(OTHER_KEY.encode()).hexdigest()
    async with serve(settings(tmp_path, api_key_hashes=[digest]), OTHER_KEY) as api:
        assert (await api.get("/v1/jobs")).status_code == 200
        assert (
            await api.get("/v1/jobs", headers={"Authorization": f"Bearer {KEY}"})
        ).status_code == 401


async def test_public_metrics(tmp_path) -> None:
    async with serve(settings(tmp_path, api_keys=[KEY], metrics_public=True)) as api:
        r = await api.get("/metrics")
        assert r.status_code == 200 and "graspbandit_samples_total" in r.text


def test_keys_from_the_environment(monkeypatch) -> None:
    monkeypatch.setenv("GRASPBANDIT_API_KEYS", f"{KEY}, {OTHER_KEY}")
    monkeypatch.setenv("GRASPBANDIT_DB", ":memory:")
    s = Settings()
    assert [k.get_secret_value() for k in s.api_keys] == [KEY, OTHER_KEY]
    assert KEY not in repr(s)


@pytest.mark.parametrize("host", ["127.0.0.1", "::1", "localhost", "127.0.0.2"])
def test_loopback_needs_no_key(host: str) -> None:
    check_bind(Settings(db=":memory:"), host)


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.4", "example.org"])
def test_public_address_needs_a_key(host: str) -> None:
    with pytest.raises(ValueError, match="API key"):
        check_bind(Settings(db=":memory:"), host)
    check_bind(Settings(db=":memory:", api_keys=[KEY]), host)


def test_run_server_refuses_before_serving() -> None:
    with pytest.raises(ValueError, match="refusing to bind"):
        run_server(Settings(db=":memory:"), host="0.0.0.0", port=1)
