"""Drills with a real PostgreSQL store and two API replicas (see drills.py for the rest).

| drill | what is broken |
|---|---|
| ``replica_kill`` | two replicas on one PostgreSQL behind a round-robin balancer; SIGKILL one |
| ``pg_restart`` | PostgreSQL restarted (down a few seconds) under load |
| ``pg_disk_full`` | the jobs table's tablespace on a 1 MiB tmpfs fills up (needs root) |

Jobs are seeded with one batch in flight, so each is reproducible: after the
drill every job is re-run without a fault and its per-arm pulls and means must
match the original exactly. A sample counted twice (or lost) would change them.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import statistics
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psycopg
from loadlib import KEYS, Server, auth, plan_body, run_fleet
from pgserver import PgServer

__all__ = ["Balancer", "pg_disk_full", "pg_restart", "replica_kill"]

REPLICA_ENV = {
    "GRASPBANDIT_MAX_IN_FLIGHT": "1",  # seeded jobs repeat exactly: the double-count check
    "GRASPBANDIT_CHECKPOINT_INTERVAL_S": "0.5",
    "GRASPBANDIT_SNAPSHOT_INTERVAL_S": "0.25",
}


class Balancer:
    """A round-robin TCP balancer on 127.0.0.1 (a thread with its own event loop).

    A connection goes to the next backend that accepts it; a dead one (refused)
    is skipped, as a Kubernetes Service skips a pod whose readiness failed.
    """

    def __init__(self, ports: list[int]) -> None:
        self.ports = list(ports)
        self._next = 0
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="balancer", daemon=True)
        self.port = 0
        self._thread.start()
        self._ready.wait(10)
        self.url = f"http://127.0.0.1:{self.port}"

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        server = self._loop.run_until_complete(asyncio.start_server(self._handle, "127.0.0.1", 0))
        self.port = server.sockets[0].getsockname()[1]
        self._ready.set()
        self._loop.run_forever()

    async def _pipe(self, r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        with contextlib.suppress(Exception):
            while data := await r.read(65536):
                w.write(data)
                await w.drain()
        with contextlib.suppress(Exception):
            w.close()

    async def _handle(self, r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        for _ in range(len(self.ports)):
            port = self.ports[self._next % len(self.ports)]
            self._next += 1
            try:
                br, bw = await asyncio.open_connection("127.0.0.1", port)
            except OSError:
                continue
            await asyncio.gather(self._pipe(r, bw), self._pipe(br, w))
            return
        w.close()

    def close(self) -> None:
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5)


def _replica(pg_url: str, workdir: Path, name: str, lease_s: float) -> Server:
    env = {
        **REPLICA_ENV,
        "GRASPBANDIT_REPLICA_ID": name,
        "GRASPBANDIT_LEASE_S": str(lease_s),
        "GRASPBANDIT_HEARTBEAT_S": str(min(1.0, lease_s / 3)),
    }
    return Server(pg_url, workdir / f"replica-{name}.log", sampler="local", env=env)


def _jobs(pg_url: str) -> dict[str, dict[str, Any]]:
    with psycopg.connect(pg_url, connect_timeout=5) as con:
        rows = con.execute("SELECT id, status, lease_owner, owner FROM jobs").fetchall()
    return {r[0]: {"status": r[1], "lease_owner": r[2], "owner": r[3]} for r in rows}


def _arms(c: httpx.Client, job_id: str, key: str) -> dict[str, Any]:
    job = c.get(f"/v1/jobs/{job_id}", headers=auth(key)).json()
    arms = c.get(f"/v1/jobs/{job_id}/arms", headers=auth(key)).json()
    return {
        "status": job["status"],
        "samples": job["samples"],
        "pulls": [a["pulls"] for a in arms["arms"]],
        "means": [round(a["mean"], 12) for a in arms["arms"]],
    }


def _wait_done(c: httpx.Client, job_id: str, key: str, wait_s: float) -> str:
    end = time.monotonic() + wait_s
    while True:
        r = c.get(f"/v1/jobs/{job_id}", headers=auth(key))
        status = r.json()["status"] if r.status_code == 200 else f"http_{r.status_code}"
        if status not in ("queued", "running") and not status.startswith("http_5"):
            return status
        if time.monotonic() > end:
            return status
        time.sleep(0.2)


def _double_counted(c: httpx.Client, jobs: dict[str, tuple[dict[str, Any], str]]) -> dict[str, Any]:
    """Re-run each job's body (no fault) and compare the arms exactly."""
    bad, checked = [], 0
    for jid, (body, key) in jobs.items():
        got = _arms(c, jid, key)
        if got["status"] != "done":
            continue
        again = c.post("/v1/plan", json=body, headers=auth(key), timeout=120)
        again.raise_for_status()
        ref = _arms(c, again.json()["id"], key)
        checked += 1
        if sum(got["pulls"]) != got["samples"] or (got["pulls"], got["means"]) != (
            ref["pulls"],
            ref["means"],
        ):
            bad.append({"job": jid, "got_samples": got["samples"], "ref_samples": ref["samples"]})
    return {"double_counted": len(bad), "double_count_checked": checked, "mismatches": bad[:5]}


@contextlib.contextmanager
def _cluster(workdir: Path, lease_s: float) -> Iterator[tuple[PgServer, str, list[Server]]]:
    pg = PgServer()
    pg.start()
    servers: list[Server] = []
    try:
        url = pg.create_database("graspbandit")
        servers = [_replica(url, workdir, n, lease_s) for n in ("a", "b")]
        for s in servers:
            s.start()
        yield pg, url, servers
    finally:
        for s in servers:
            s.kill()
        pg.close()


def _side_jobs(
    url: str, shape_id: str, n: int, samples: int
) -> dict[str, tuple[dict[str, Any], str]]:
    out = {}
    with httpx.Client(base_url=url, timeout=30) as c:
        for j in range(n):
            key = KEYS[-1 - j % 4]
            body = plan_body(shape_id, j, 5000 + j, deadline_s=120.0)
            # A sample budget and no deadline: the set-up does not overlap the sampling,
            # so the job repeats exactly (what the double-count check compares).
            body["budget"] = {"samples": samples}
            end = time.monotonic() + 60
            while True:  # admission may answer 503/429 at load: honour Retry-After
                r = c.post("/v1/jobs", json=body, headers=auth(key))
                if r.status_code not in (429, 503) or time.monotonic() > end:
                    break
                time.sleep(float(r.headers.get("Retry-After", "1")))
            r.raise_for_status()
            out[r.json()["id"]] = (body, key)
    return out


def replica_kill(
    workdir: Path,
    robots: int = 2,
    before_s: float = 4.0,
    after_s: float = 8.0,
    side_jobs: int = 4,
    samples: int = 40_000,
    lease_s: float = 3.0,
    log: Any = print,
) -> dict[str, Any]:
    """SIGKILL replica ``a`` mid-load; ``b`` takes its jobs over from their checkpoints."""
    with _cluster(workdir, lease_s) as (_pg, url, (a, b)):
        lb = Balancer([a.port, b.port])
        try:
            shape_id = a.create_shapes()
            box: dict[str, Any] = {}
            fleet = threading.Thread(
                target=lambda: box.update(
                    res=asyncio.run(
                        run_fleet(
                            lb.url,
                            shape_id,
                            robots,
                            before_s + after_s,
                            idempotent="replica",
                            retry_s=60.0,
                        )
                    )
                )
            )
            fleet.start()
            time.sleep(before_s / 2)
            side = _side_jobs(lb.url, shape_id, side_jobs, samples)
            time.sleep(before_s / 2)
            at_kill = _jobs(url)
            held = {
                j
                for j, v in at_kill.items()
                if v["lease_owner"] == "a" and v["status"] in ("queued", "running")
            }
            t_kill = time.monotonic()
            a.kill()
            log(f"killed replica a holding {len(held)} active jobs")
            taken: dict[str, float] = {}
            while held - set(taken) and time.monotonic() - t_kill < lease_s + 30:
                now = _jobs(url)
                for j in held - set(taken):
                    if now[j]["lease_owner"] == "b" or now[j]["status"] not in (
                        "queued",
                        "running",
                    ):
                        taken[j] = time.monotonic() - t_kill
                time.sleep(0.05)
            fleet.join(before_s + after_s + 300)
            res = box["res"]
            with httpx.Client(base_url=b.url, timeout=60) as c:
                finals = {jid: _wait_done(c, jid, key, 120) for jid, (_, key) in side.items()}
                dc = _double_counted(c, side)
            from loadlib import check_jobs

            chk = check_jobs(b.url, dict(res.job_keys))
            fleet_lost = chk["checked"] - chk["by_status"].get("done", 0)
            times = sorted(taken.values())
            return {
                "drill": "replica_kill",
                "lease_s": lease_s,
                "robots": robots,
                "held_by_killed": len(held),
                "taken_over": len(taken),
                "takeover_s_max": max(times) if times else None,
                "takeover_s_median": statistics.median(times) if times else None,
                "side_jobs": len(side),
                "side_jobs_done": sum(1 for s in finals.values() if s == "done"),
                "fleet": res.summary(),
                "fleet_jobs_checked": chk["checked"],
                "jobs_lost": fleet_lost + sum(1 for s in finals.values() if s != "done"),
                **dc,
            }
        finally:
            lb.close()


def pg_restart(
    workdir: Path,
    robots: int = 3,
    before_s: float = 3.0,
    down_s: float = 3.0,
    after_s: float = 6.0,
    side_jobs: int = 4,
    samples: int = 40_000,
    log: Any = print,
) -> dict[str, Any]:
    """Restart PostgreSQL under load: 503 + Retry-After while down, recovery, nothing lost."""
    with _cluster(workdir, lease_s=5.0) as (pg, _url, (a, b)):
        lb = Balancer([a.port, b.port])
        try:
            shape_id = a.create_shapes()
            side = _side_jobs(lb.url, shape_id, side_jobs, samples)
            box: dict[str, Any] = {}
            total = before_s + down_s + after_s
            fleet = threading.Thread(
                target=lambda: box.update(
                    res=asyncio.run(
                        run_fleet(lb.url, shape_id, robots, total, stop_on_errors=100_000)
                    )
                )
            )
            fleet.start()
            time.sleep(before_s)
            pg.stop("fast")
            t_down = time.monotonic()
            with httpx.Client(base_url=lb.url, timeout=30) as c:
                r = c.post("/v1/jobs", json=plan_body(shape_id, 0, 1), headers=auth(KEYS[0]))
                while_down = {
                    "status": r.status_code,
                    "retry_after": r.headers.get("Retry-After"),
                    "body": r.text[:300],
                }
                time.sleep(max(0.0, down_s - (time.monotonic() - t_down)))
                pg.start()
                t_up = time.monotonic()
                rec = None
                while time.monotonic() - t_up < 60:
                    r = c.post("/v1/plan", json=plan_body(shape_id, 0, 2), headers=auth(KEYS[0]))
                    if r.status_code == 200:
                        rec = time.monotonic() - t_up
                        break
                    time.sleep(0.2)
            fleet.join(total + 300)
            res = box["res"]
            s = res.summary()
            with httpx.Client(base_url=lb.url, timeout=60) as c:
                finals = {jid: _wait_done(c, jid, key, 120) for jid, (_, key) in side.items()}
                dc = _double_counted(c, side)
            alive = all(x.proc is not None and x.proc.poll() is None for x in (a, b))
            from loadlib import check_jobs

            # Every plan a robot was answered must end done in the store (a plan that
            # ended while PostgreSQL was down is finished again from its checkpoint).
            chk = check_jobs(lb.url, dict(res.job_keys))
            fleet_lost = chk["checked"] - chk["by_status"].get("done", 0)
            return {
                "drill": "pg_restart",
                "down_s": down_s,
                "while_down": while_down,
                "recover_s_after_start": rec,
                "replicas_alive": alive,
                "fleet": s,
                "side_jobs_done": sum(1 for v in finals.values() if v == "done"),
                "fleet_jobs_checked": chk["checked"],
                "fleet_failures": [k for _, k in res.fail_times],
                "jobs_lost": fleet_lost + sum(1 for v in finals.values() if v != "done"),
                **dc,
            }
        finally:
            lb.close()


def pg_disk_full(workdir: Path, log: Any = print) -> dict[str, Any]:
    """The jobs table's tablespace full: 507 naming the store, earlier jobs intact."""
    import shutil
    import subprocess

    with _cluster(workdir, lease_s=5.0) as (pg, _url, (a, _b)):
        small = pg.root / "small"
        small.mkdir()
        subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(small)], check=True)
        try:
            if os.geteuid() == 0:
                shutil.chown(small, "postgres", "postgres")
            shape_id = a.create_shapes()
            with httpx.Client(base_url=a.url, timeout=60) as c:
                first = c.post("/v1/plan", json=plan_body(shape_id, 0, 1), headers=auth(KEYS[0]))
                first.raise_for_status()
                pg.psql(f"CREATE TABLESPACE small LOCATION '{small}'")
                pg.psql("ALTER TABLE jobs SET TABLESPACE small", dbname="graspbandit")
                # Explicit grasps make each request row big at submit (about 0.2 MB of
                # lines), so the 1-MB tablespace fills within a few submits whatever the
                # jobs' speed; a sample budget (no deadline) keeps the deadline admission
                # out of it. 429/503 are honoured, bounded by wall time, not by count.
                rng = np.random.default_rng(0)
                lines = np.round(rng.uniform(-1.0, 1.0, size=(2000, 2, 2, 2)), 6).tolist()
                body = {
                    "shape": {"id": shape_id},
                    "grasps": [{"lines": g} for g in lines],
                    "budget": {"samples": 2000},
                }
                answers = []
                sample = {"status": None}
                end = time.monotonic() + 150.0
                while time.monotonic() < end:
                    r = c.post("/v1/jobs", json=body, headers=auth(KEYS[1]))
                    answers.append(r.status_code)
                    if r.status_code == 507:
                        sample = {
                            "status": 507,
                            "retry_after": r.headers.get("Retry-After"),
                            "body": r.text[:300],
                        }
                        break
                    if r.status_code in (429, 503):  # saturated: let admitted jobs finish
                        time.sleep(min(1.0, float(r.headers.get("Retry-After", "1"))))
                kept = c.get(f"/v1/jobs/{first.json()['id']}", headers=auth(KEYS[0])).json()
                health = c.get("/healthz").status_code
        finally:
            subprocess.run(["umount", "-l", str(small)], check=False)
        return {
            "drill": "pg_disk_full",
            "sample_error": sample,
            "accepted_before_full": answers.count(202),
            "answers": {code: answers.count(code) for code in sorted(set(answers))},
            "earlier_job": kept["status"],
            "healthz_while_full": health,
        }


DRILLS = {"replica_kill": replica_kill, "pg_restart": pg_restart, "pg_disk_full": pg_disk_full}
