"""Two real API replicas on one real PostgreSQL: any replica answers for any job.

Reads, event streams, cancels and the per-key limit, each asked of the replica
that does not run the job.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator

import httpx
import pytest
from loadlib import KEYS, Server, auth, plan_body
from pgserver import PgServer

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


@pytest.fixture(scope="module")
def replicas(pg_server: PgServer, tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple]:
    url = pg_server.create_database("replicas_api")
    work = tmp_path_factory.mktemp("replicas")
    env = {
        "GRASPBANDIT_MAX_JOBS_PER_KEY": "2",
        "GRASPBANDIT_CHECKPOINT_INTERVAL_S": "0.3",
        # Long leases: a job can only change hands quickly if its lease is handed back.
        "GRASPBANDIT_LEASE_S": "30",
    }
    servers = [
        Server(url, work / f"{n}.log", env={**env, "GRASPBANDIT_REPLICA_ID": n}) for n in "ab"
    ]
    try:
        for s in servers:
            s.start()
        shape_id = servers[0].create_shapes()
        yield servers[0], servers[1], shape_id
    finally:
        for s in servers:
            s.stop()


def _submit(
    server: Server, shape_id: str, key: str, deadline_s: float, seed: int = 1, samples: int = 0
) -> str:
    body = plan_body(shape_id, seed, seed, deadline_s=deadline_s)
    if samples:
        body["budget"] = {"samples": samples, "deadline_s": deadline_s}
    r = httpx.post(f"{server.url}/v1/jobs", json=body, headers=auth(key), timeout=30)
    assert r.status_code == 202, r.text
    return r.json()["id"]


def test_the_other_replica_reads_streams_and_cancels_a_job(replicas: tuple) -> None:
    a, b, shape_id = replicas
    key = KEYS[3]
    job = _submit(a, shape_id, key, deadline_s=60.0, samples=60_000)
    # b streams the job a runs: snapshots with growing samples, then the end
    events = []
    with httpx.stream("GET", f"{b.url}/v1/jobs/{job}/events", headers=auth(key), timeout=60) as r:
        assert r.status_code == 200
        kind = None
        for line in r.iter_lines():
            if line.startswith("event:"):
                kind = line.split(":", 1)[1].strip()
            elif line.startswith("data:"):
                events.append((kind, json.loads(line.split(":", 1)[1])))
    assert events[-1][0] == "end" and events[-1][1]["status"] == "done"
    snaps = [e for k, e in events if k == "snapshot"]
    assert len(snaps) >= 2 and snaps[-1]["samples"] > 0
    final = httpx.get(f"{b.url}/v1/jobs/{job}", headers=auth(key), timeout=10).json()
    assert final["status"] == "done" and final["best"] is not None
    arms = httpx.get(f"{b.url}/v1/jobs/{job}/arms", headers=auth(key), timeout=10).json()
    assert sum(x["pulls"] for x in arms["arms"]) == final["samples"]
    listed = httpx.get(f"{b.url}/v1/jobs", headers=auth(key), timeout=10).json()
    assert job in [j["id"] for j in listed["items"]]

    long = _submit(a, shape_id, key, deadline_s=60.0, seed=2)
    time.sleep(1.0)
    r = httpx.delete(f"{b.url}/v1/jobs/{long}", headers=auth(key), timeout=30)
    assert r.status_code == 200, r.text
    end = time.monotonic() + 15
    while True:  # a stops it on its next heartbeat; the row stays cancelled
        got = httpx.get(f"{a.url}/v1/jobs/{long}", headers=auth(key), timeout=10).json()
        if got["status"] == "cancelled":
            break
        assert time.monotonic() < end, got
        time.sleep(0.2)
    time.sleep(2.0)  # a's heartbeat has run: nothing it writes brings the job back
    again = httpx.get(f"{b.url}/v1/jobs/{long}", headers=auth(key), timeout=10).json()
    assert again["status"] == "cancelled"


def test_the_per_key_limit_counts_every_replicas_jobs(replicas: tuple) -> None:
    a, b, shape_id = replicas
    key = KEYS[7]
    first = _submit(a, shape_id, key, deadline_s=30.0, seed=11)
    second = _submit(b, shape_id, key, deadline_s=30.0, seed=12)
    r = httpx.post(
        f"{a.url}/v1/jobs",
        json=plan_body(shape_id, 13, 13, deadline_s=30.0),
        headers=auth(key),
        timeout=30,
    )
    assert r.status_code == 429 and r.json()["code"] == "too_many_jobs", r.text
    assert r.headers.get("retry-after")
    for job, server in ((first, b), (second, a)):  # cancel across, too
        httpx.delete(f"{server.url}/v1/jobs/{job}", headers=auth(key), timeout=30)


def test_a_replica_that_shuts_down_hands_its_jobs_over_at_once(
    replicas: tuple, pg_server: PgServer
) -> None:
    import psycopg

    a, b, shape_id = replicas
    key = KEYS[9]
    job = _submit(a, shape_id, key, deadline_s=120.0, seed=21, samples=2_000_000)
    url = a.db
    end = time.monotonic() + 30
    while httpx.get(f"{a.url}/v1/jobs/{job}", headers=auth(key), timeout=10).json()["samples"] == 0:
        assert time.monotonic() < end
        time.sleep(0.2)
    t0 = time.monotonic()
    a.stop()  # SIGTERM: checkpoint, hand the lease back, exit
    owner = None
    while time.monotonic() - t0 < 25:  # far below the 30-s lease
        with psycopg.connect(url) as con:
            owner = con.execute("SELECT lease_owner FROM jobs WHERE id = %s", (job,)).fetchone()[0]
        if owner == "b":
            break
        time.sleep(0.1)
    moved_s = time.monotonic() - t0
    assert owner == "b", owner
    assert moved_s < 15.0, moved_s  # shutdown + one heartbeat, not the 30-s lease
    got = httpx.get(f"{b.url}/v1/jobs/{job}", headers=auth(key), timeout=10).json()
    assert got["status"] == "running" and got["samples"] > 0  # resumed from the checkpoint
    httpx.delete(f"{b.url}/v1/jobs/{job}", headers=auth(key), timeout=30)
