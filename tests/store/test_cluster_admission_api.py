"""Admission across two real API replicas on one real PostgreSQL, over HTTP.

The cluster-wide cap (``GRASPBANDIT_MAX_CLUSTER_JOBS``) holds under concurrent
submits to both replicas and reopens when a job finishes on either; the
deadline admission's expected wait is each replica's own (a job waits only for
its own replica's slots): one replica refuses a plan the other admits at once.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Iterator
from typing import Any

import httpx
import psycopg
import pytest
from loadlib import KEYS, Server, auth, plan_body
from pgserver import PgServer

from graspbandit.service.auth import hash_key

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

CAP = 3
SLOW_BUDGET = 150_000  # samples: 1-3 s of one local worker on 8 arms


@pytest.fixture(scope="module")
def replicas(pg_server: PgServer, tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple]:
    url = pg_server.create_database("cluster_admission")
    work = tmp_path_factory.mktemp("cluster_admission")
    env = {
        "GRASPBANDIT_MAX_CLUSTER_JOBS": str(CAP),
        # Each replica's own room (1 running + 8 queued) is larger than the cap.
        "GRASPBANDIT_MAX_RUNNING_JOBS": "1",
        "GRASPBANDIT_MAX_QUEUED_JOBS": "8",
        "GRASPBANDIT_MAX_JOBS_PER_KEY": "32",
        "GRASPBANDIT_DEFAULT_DEADLINE_S": "300",  # jobs without a deadline hold their place
        "GRASPBANDIT_LOCAL_WORKERS": "1",
        "GRASPBANDIT_RETRY_AFTER_S": "2",
        "GRASPBANDIT_CHECKPOINT_INTERVAL_S": "0.3",
    }
    servers = [
        Server(url, work / f"{n}.log", env={**env, "GRASPBANDIT_REPLICA_ID": n}) for n in "ab"
    ]
    try:
        for s in servers:
            s.start()
        shape_id = servers[0].create_shapes()
        yield servers[0], servers[1], shape_id, url
    finally:
        for s in servers:
            s.stop()


@pytest.fixture
def cluster(replicas: tuple) -> Iterator[tuple]:
    """The replicas, with every job left active cancelled after the test (pass or fail),
    so that one test's jobs never hold the next one's places."""
    yield replicas
    _cancel_all(replicas[:2], replicas[3])


def _body(shape_id: str, seed: int, **budget: Any) -> dict[str, Any]:
    body = plan_body(shape_id, seed, seed)
    body["generate"]["count"] = 8  # a cheap set-up: the jobs only need to hold places
    body["budget"] = budget
    return body


def _active_in_store(url: str) -> int:
    with psycopg.connect(url) as con:
        return con.execute(
            "SELECT COUNT(*) FROM jobs WHERE status IN ('queued', 'running')"
        ).fetchone()[0]


def _gauge(server: Server, name: str, scope: str) -> float:
    text = httpx.get(f"{server.url}/metrics", timeout=10).text
    m = re.search(rf'^{name}{{scope="{scope}"}} (\S+)$', text, re.M)
    assert m, f"{name}{{scope={scope}}} missing from {server.url}/metrics"
    return float(m.group(1))


def _cancel_all(servers: tuple[Server, ...], url: str) -> None:
    with psycopg.connect(url) as con:
        rows = con.execute(
            "SELECT id, owner FROM jobs WHERE status IN ('queued', 'running')"
        ).fetchall()
    key_of = {hash_key(k): k for k in KEYS}  # the store's owner is the key's hash
    for job_id, owner in rows:
        key = key_of[owner]
        r = httpx.delete(f"{servers[0].url}/v1/jobs/{job_id}", headers=auth(key), timeout=30)
        assert r.status_code == 200, r.text
    end = time.monotonic() + 20
    while _active_in_store(url):
        assert time.monotonic() < end, "jobs still active after their cancel"
        time.sleep(0.2)
    # The store says cancelled before a replica has let go of the job's running slot,
    # which its deadline admission counts: wait for both replicas to hold none.
    while any(_gauge(s, "graspbandit_active_jobs", "replica") for s in servers[:2]):
        assert time.monotonic() < end, "a replica still holds a cancelled job"
        time.sleep(0.2)


def test_concurrent_submits_to_both_replicas_admit_exactly_the_cap(cluster: tuple) -> None:
    a, b, shape_id, url = cluster
    n = 16
    gate = threading.Barrier(n)
    answers: list[httpx.Response | BaseException | None] = [None] * n

    def submit(i: int) -> None:
        server = (a, b)[i % 2]
        body = _body(shape_id, 100 + i)
        with httpx.Client(timeout=60) as client:
            gate.wait()
            try:
                answers[i] = client.post(
                    f"{server.url}/v1/jobs", json=body, headers=auth(KEYS[i % 8])
                )
            except httpx.HTTPError as exc:
                answers[i] = exc

    threads = [threading.Thread(target=submit, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(90)
    assert all(isinstance(r, httpx.Response) for r in answers), answers
    codes = [r.status_code for r in answers]
    assert sorted(codes) == [202] * CAP + [503] * (n - CAP), codes
    for r in answers:
        if r.status_code == 503:
            assert r.json()["code"] == "saturated", r.text
            assert "max_cluster_jobs is 3" in r.json()["message"]
            assert r.headers["retry-after"] == "2"
    assert _active_in_store(url) == CAP
    # Each replica reports the cluster's count beside its own.
    assert _gauge(a, "graspbandit_active_jobs", "cluster") == CAP
    assert _gauge(b, "graspbandit_active_jobs", "cluster") == CAP
    mine = [_gauge(s, "graspbandit_active_jobs", "replica") for s in (a, b)]
    assert sum(mine) == CAP
    assert _gauge(a, "graspbandit_active_jobs_limit", "cluster") == CAP


def test_admission_reopens_when_a_job_finishes_on_the_other_replica(cluster: tuple) -> None:
    a, b, shape_id, url = cluster
    key = KEYS[10]
    made = []
    for server, body in (
        (a, _body(shape_id, 201)),
        (a, _body(shape_id, 202)),
        # b's job finishes on its budget, one large enough to outlast the fourth submit
        # below by a second or more (3,000 samples were spent before it on a fast CI
        # host); a deadline would bring b's deadline admission into the test.
        (b, _body(shape_id, 203, samples=SLOW_BUDGET)),
    ):
        r = httpx.post(f"{server.url}/v1/jobs", json=body, headers=auth(key), timeout=30)
        assert r.status_code == 202, r.text
        made.append(r.json()["id"])
    r = httpx.post(f"{a.url}/v1/jobs", json=_body(shape_id, 204), headers=auth(key), timeout=30)
    assert r.status_code == 503 and r.json()["code"] == "saturated", r.text
    end = time.monotonic() + 90
    while True:
        got = httpx.get(f"{a.url}/v1/jobs/{made[2]}", headers=auth(key), timeout=10).json()
        if got["status"] == "done":
            break
        assert time.monotonic() < end, got
        time.sleep(0.2)
    assert got["stop_reason"] == "budget" and got["samples"] == SLOW_BUDGET, got
    r = httpx.post(f"{a.url}/v1/jobs", json=_body(shape_id, 204), headers=auth(key), timeout=30)
    assert r.status_code == 202, r.text  # the place b's job held is a's now
    assert _active_in_store(url) == CAP


def test_a_plan_waits_only_for_its_own_replicas_slots(cluster: tuple) -> None:
    a, b, shape_id, _url = cluster
    key = KEYS[11]
    r = httpx.post(f"{a.url}/v1/jobs", json=_body(shape_id, 301), headers=auth(key), timeout=30)
    assert r.status_code == 202, r.text
    long = r.json()["id"]
    end = time.monotonic() + 60
    while (
        httpx.get(f"{a.url}/v1/jobs/{long}", headers=auth(key), timeout=10).json()["status"]
        != "running"
    ):
        assert time.monotonic() < end
        time.sleep(0.1)
    plan = _body(shape_id, 302, deadline_s=3.0)
    # a's only slot is held for minutes: a refuses the plan, which would start too late ...
    r = httpx.post(f"{a.url}/v1/jobs", json=plan, headers=auth(key), timeout=30)
    assert r.status_code == 503 and r.json()["code"] == "saturated", r.text
    assert "running slot is expected to free" in r.json()["message"]
    assert _gauge(a, "graspbandit_active_jobs", "cluster") == 1
    # ... and b, whose slot is free, admits it and starts it at once: a's job does not
    # delay it (its own slots, its own sampler workers).
    r = httpx.post(f"{b.url}/v1/jobs", json=plan, headers=auth(key), timeout=30)
    assert r.status_code == 202, r.text
    job = r.json()["id"]
    end = time.monotonic() + 60
    while True:
        got = httpx.get(f"{b.url}/v1/jobs/{job}", headers=auth(key), timeout=10).json()
        if got["status"] == "done":
            break
        assert time.monotonic() < end, got
        time.sleep(0.1)
    queued_s = got["timings"]["queued_s"]
    print(f"plan on the idle replica: queued_s = {queued_s:.3f} s, samples = {got['samples']}")
    assert queued_s < 1.0, got["timings"]  # not the minutes a's job holds its slot
    assert got["samples"] > 0
