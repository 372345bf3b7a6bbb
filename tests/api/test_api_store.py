"""The store: a full disk answers 507 naming the store, and nothing is lost or corrupted."""

from __future__ import annotations

import secrets
import sqlite3

import httpx
import pytest
from api_helpers import job_body, wait_for

from graspbandit.service.store import JobRow, SQLiteStore


def _fill(store: SQLiteStore) -> None:
    """SQLITE_FULL from now on, exactly as a full disk (no root or tmpfs needed)."""
    pages = store._db.execute("PRAGMA page_count").fetchone()[0]
    store._db.execute(f"PRAGMA max_page_count={pages + 1}")


def test_a_full_store_raises_the_disk_full_error(tmp_path) -> None:
    store = SQLiteStore(tmp_path / "s.db")
    _fill(store)
    row = JobRow(
        id=f"job_{secrets.token_hex(4)}",
        owner="o",
        status="queued",
        request={"pad": "x" * 50_000},
        settings={},
    )
    with pytest.raises(sqlite3.OperationalError, match="full"):
        store.create_job(row, ("key", "hash"))
    assert store._db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    store.close()


async def test_a_full_store_answers_507_and_recovers(api: httpx.AsyncClient, shape: dict) -> None:
    done = (
        await api.post("/v1/plan", json=job_body({"id": shape["id"]}, budget={"samples": 64}))
    ).json()
    store: SQLiteStore = api.app.state.store  # type: ignore[attr-defined]
    _fill(store)
    big = job_body(
        {"id": shape["id"]},
        policy_params={"recommend": "mean"},
        grasps=job_body({})["grasps"] * 200,
    )
    r = await api.post("/v1/jobs", json=big)
    assert r.status_code == 507, r.text
    assert r.json()["code"] == "store_unavailable" and "full" in r.json()["message"]
    assert "retry-after" in r.headers
    store._db.execute("PRAGMA max_page_count=1073741823")
    again = (await api.post("/v1/jobs", json=big)).json()
    assert (await wait_for(api, again["id"]))["status"] == "done"
    assert (await api.get(f"/v1/jobs/{done['id']}")).json()["samples"] == 64
