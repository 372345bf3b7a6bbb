"""``graspbandit serve`` with its embedded Ray exits cleanly on SIGINT and SIGTERM.

Counts the processes below the server before the signal (Ray's GCS, raylet,
DashboardAgent, RuntimeEnvAgent, the SamplerActors) and checks that none is
left 10 s after it, and that the job running at the signal was checkpointed
for the next start. Were left: both agents (they ignore SIGTERM), ~125 MB each.
"""

from __future__ import annotations

import signal
import sqlite3
import time
from pathlib import Path

import httpx
import psutil
import pytest
from loadlib import KEYS, Server, auth, plan_body

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]


def _alive(procs: list[psutil.Process]) -> list[psutil.Process]:
    out = []
    for p in procs:
        try:
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                out.append(p)
        except psutil.Error:
            pass
    return out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_serve_stops_ray_and_every_process_it_started(tmp_path: Path, sig: signal.Signals) -> None:
    db = tmp_path / "store.db"
    server = Server(db, tmp_path / "server.log", sampler="ray")
    try:
        server.start()
        shape_id = server.create_shapes()
        body = plan_body(shape_id, 1, 1, deadline_s=120.0)
        r = httpx.post(f"{server.url}/v1/jobs", json=body, headers=auth(KEYS[0]), timeout=60)
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        deadline = time.monotonic() + 60
        while (
            httpx.get(f"{server.url}/v1/jobs/{job_id}", headers=auth(KEYS[0]), timeout=10).json()[
                "samples"
            ]
            == 0
        ):
            assert time.monotonic() < deadline, "the job never sampled"
            time.sleep(0.2)
        me = psutil.Process(server.pid)
        before = me.children(recursive=True)
        names = {p.name() for p in before}
        assert {"raylet", "gcs_server", "ray::DashboardAgent", "ray::RuntimeEnvAgent"} <= names
        assert any(n.startswith("ray::SamplerActor") for n in names)

        t0 = time.monotonic()
        server.proc.send_signal(sig)
        left = [me, *before]
        while time.monotonic() - t0 < 10.0 and _alive(left):
            time.sleep(0.1)
        gone_s = time.monotonic() - t0
        left = _alive(left)
        assert not left, [(p.pid, p.name()) for p in left]
        print(f"{sig.name}: {len(before)} processes below the server, all gone in {gone_s:.1f} s")
        # the new listening socket is closed: no work is accepted
        with pytest.raises(httpx.TransportError):
            httpx.get(f"{server.url}/readyz", timeout=2)
    finally:
        server.kill()  # only if the test failed: the drill's own processes, by descent
    con = sqlite3.connect(db)
    status, checkpoint = con.execute(
        "SELECT status, checkpoint FROM jobs WHERE id = ?", (job_id,)
    ).fetchone()
    con.close()
    assert status in ("queued", "running") and checkpoint is not None  # resumable


def test_a_draining_replica_answers_readyz_503_then_exits(tmp_path: Path) -> None:
    server = Server(
        tmp_path / "store.db", tmp_path / "server.log", env={"GRASPBANDIT_DRAIN_S": "3"}
    )
    try:
        server.start()
        assert httpx.get(f"{server.url}/readyz", timeout=5).status_code == 200
        t0 = time.monotonic()
        server.proc.send_signal(signal.SIGTERM)
        r = httpx.get(f"{server.url}/readyz", timeout=5)
        assert r.status_code == 503 and r.json()["detail"] == "draining", r.text
        assert httpx.get(f"{server.url}/healthz", timeout=5).status_code == 200  # still serving
        server.proc.wait(15)
        assert 3.0 <= time.monotonic() - t0 < 13.0
    finally:
        server.kill()
