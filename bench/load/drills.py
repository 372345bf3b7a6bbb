"""Fault drills under load: each a function returning its figures.

Run from the repository root (loopback only; every drill stops by itself)::

    .venv/bin/python bench/load/drills.py                     # every drill
    .venv/bin/python bench/load/drills.py kill_api fuzz       # some
    .venv/bin/python bench/load/drills.py --quick kill_api    # shorter phases

| drill | what is broken |
|---|---|
| ``kill_actor`` | SIGKILL one sampler actor process of the Ray pool (sampler=ray) |
| ``kill_node`` | SIGKILL the raylet of the worker node of a two-node ``ray start`` cluster |
| ``kill_api`` | SIGKILL the API process, restart it on the same SQLite store |
| ``disk_full`` | the store on a 4 MiB tmpfs filled with a junk file, then freed |
| ``fuzz`` | malformed and oversized requests while robots run |
| ``replica_kill``, ``pg_restart``, ``pg_disk_full`` | two replicas on PostgreSQL (drills_pg.py) |

Each reports jobs affected (plans in flight at the fault or answered slower
than the bound after it), jobs lost (a plan or job that never came back
``done`` with a result: must be 0) and the time to recover. Writes
``drills.json`` under ``--out`` (the figures are in ``docs/reliability.md``).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import asyncio
import contextlib
import json
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent))

import drills_pg
import fuzz as fuzzing
from loadlib import (
    BOUND_S,
    KEYS,
    RESULTS,
    FleetResult,
    Server,
    auth,
    check_jobs,
    free_port,
    plan_body,
    run_fleet,
)

RAY = str(Path(sys.executable).with_name("ray"))


# ---------------------------------------------------------------- helpers
def _fleet_in_thread(
    url: str, shape_id: str, robots: int, duration_s: float, **kw: Any
) -> tuple[threading.Thread, dict[str, FleetResult]]:
    box: dict[str, FleetResult] = {}

    def go() -> None:
        box["res"] = asyncio.run(run_fleet(url, shape_id, robots, duration_s, **kw))

    t = threading.Thread(target=go, daemon=True, name="fleet")
    t.start()
    return t, box


def _affected(res: FleetResult, t_fault: float, settle_s: float = 30.0) -> dict[str, Any]:
    """Plans in flight at ``t_fault`` and plans over the bound after it (within ``settle_s``).

    Recovery: from the fault to the end of the last plan over the bound that
    started within ``settle_s`` of it (0 when none was slow).
    """
    spans = [(end - lat, end, lat) for end, lat in res.timeline]
    in_flight = [s for s in spans if s[0] <= t_fault <= s[1]]
    slow_after = [
        s for s in spans if s[1] >= t_fault and s[0] <= t_fault + settle_s and s[2] > BOUND_S
    ]
    affected = {(round(s[0], 4), round(s[1], 4)) for s in in_flight + slow_after}
    last_slow = max((s[1] for s in slow_after), default=t_fault)
    before = [s for s in spans if s[1] < t_fault]
    after = [s for s in spans if s[0] > max(last_slow, t_fault)]

    def rate(ss: list[Any], w: float) -> float:
        return len(ss) / w if w > 0 else float("nan")

    w_before = t_fault - min((s[0] for s in before), default=t_fault)
    w_after = max((s[1] for s in after), default=t_fault) - max(last_slow, t_fault)
    failures_after = [t for t, _ in res.fail_times if t >= t_fault - 1]
    return {
        "in_flight_at_fault": len(in_flight),
        "slow_after_fault": len(slow_after),
        "affected": len(affected) + res.retried,
        "recover_s": last_slow - t_fault,
        "plans_per_s_before": rate(before, w_before),
        "plans_per_s_after": rate(after, w_after),
        "p50_before": float(np.median([s[2] for s in before])) if before else None,
        "p50_after": float(np.median([s[2] for s in after])) if after else None,
        "client_failures_after_fault": len(failures_after),
    }


def _lost(url: str, res: FleetResult) -> dict[str, Any]:
    chk = check_jobs(url, dict(res.job_keys))
    done = chk["by_status"].get("done", 0)
    return {
        "jobs_checked": chk["checked"],
        "jobs_done": done,
        "jobs_lost": chk["checked"] - done + res.error_count,
        "check": chk,
    }


def _ray_procs(pred: Any) -> list[psutil.Process]:
    out = []
    for p in psutil.process_iter(["pid", "name", "cmdline"]):
        with contextlib.suppress(psutil.Error):
            if pred(p.info["name"] or "", " ".join(p.info["cmdline"] or [])):
                out.append(p)
    return out


def _descendants(pid: int) -> list[psutil.Process]:
    with contextlib.suppress(psutil.Error):
        return psutil.Process(pid).children(recursive=True)
    return []


def _actor_pids(server_pid: int) -> list[int]:
    """Live sampler actors below the server (a just-killed one is a zombie: skipped)."""
    out = []
    for p in _descendants(server_pid):
        with contextlib.suppress(psutil.Error):  # gone, or a zombie not yet reaped
            if "SamplerActor" in (p.name() + " ".join(p.cmdline())):
                out.append(p.pid)
    return out


def _side_job(url: str, shape_id: str, deadline_s: float) -> tuple[str, str]:
    """One long job (``POST /v1/jobs``) that samples across the fault; (id, key)."""
    key = KEYS[-1]
    r = httpx.post(
        f"{url}/v1/jobs",
        json=plan_body(shape_id, 0, 777, deadline_s=deadline_s),
        headers=auth(key),
        timeout=30,
    )
    r.raise_for_status()
    return r.json()["id"], key


def _side_result(url: str, job: tuple[str, str], wait_s: float = 120.0) -> dict[str, Any]:
    end = time.monotonic() + wait_s
    while True:
        j = httpx.get(f"{url}/v1/jobs/{job[0]}", headers=auth(job[1]), timeout=30).json()
        if j["status"] not in ("queued", "running") or time.monotonic() > end:
            return {
                k: j.get(k) for k in ("status", "samples", "elapsed_s", "stop_reason", "error")
            } | {"best": j.get("best") is not None}
        time.sleep(0.2)


# ---------------------------------------------------------------- drill 1
def kill_actor(
    workdir: Path, robots: int = 2, before_s: float = 15.0, after_s: float = 25.0, log: Any = print
) -> dict[str, Any]:
    """SIGKILL one SamplerActor process of the server's local Ray mid-load."""
    server = Server(workdir / "actor.db", workdir / "actor.log", sampler="ray")
    server.start()
    try:
        shape_id = server.create_shapes()
        asyncio.run(run_fleet(server.url, shape_id, 1, 0.1, max_plans=1))
        actors = _actor_pids(server.pid)
        side = _side_job(server.url, shape_id, before_s + after_s)
        t, box = _fleet_in_thread(server.url, shape_id, robots, before_s + after_s)
        time.sleep(before_s)
        victim = actors[0]
        t_kill = time.time()
        os.kill(victim, signal.SIGKILL)
        log(f"killed actor pid {victim} (actors were {actors})")
        back = None
        end = time.monotonic() + after_s
        while time.monotonic() < end:
            now = _actor_pids(server.pid)
            if len(now) >= len(actors) and victim not in now:
                back = time.time() - t_kill
                break
            time.sleep(0.2)
        t.join(before_s + after_s + 200)
        res = box["res"]
        side_out = _side_result(server.url, side)
        lost = _lost(server.url, res)
        out = {
            "drill": "kill_actor",
            "robots": robots,
            "actors": len(actors),
            "actor_restarted_s": back,
            "side_job": side_out,
            "fleet": res.summary(),
            **_affected(res, t_kill),
            **lost,
            "jobs_lost": lost["jobs_lost"] + (side_out["status"] != "done"),
        }
    finally:
        server.stop()
    return out


# ---------------------------------------------------------------- drill 2
@contextlib.contextmanager
def ray_cluster(workdir: Path, log: Any = print) -> Iterator[dict[str, Any]]:
    """``ray start`` head + one worker node on 127.0.0.1, 1 CPU each.

    Cleanup kills only the processes these commands started (found by diffing
    the process table), never ``ray stop``: other jobs on this machine may run
    their own Ray.
    """
    port = free_port()
    temp = Path(tempfile.mkdtemp(prefix="gbray-", dir="/tmp"))
    # Token auth off: this machine's ~/.ray/auth_token belongs to other jobs, and
    # every process here talks over 127.0.0.1 only.
    env = {
        **os.environ,
        "RAY_USAGE_STATS_ENABLED": "0",
        "OPENBLAS_NUM_THREADS": "1",
        "RAY_AUTH_MODE": "disabled",
    }
    before = {p.pid for p in psutil.process_iter()}
    info: dict[str, Any] = {"address": f"127.0.0.1:{port}", "temp": str(temp)}
    common = ["--num-cpus", "1", "--node-ip-address", "127.0.0.1", "--disable-usage-stats"]
    try:
        subprocess.run(
            [
                RAY,
                "start",
                "--head",
                "--port",
                str(port),
                "--temp-dir",
                str(temp),
                "--include-dashboard=false",
                *common,
            ],
            check=True,
            env=env,
            capture_output=True,
            timeout=120,
        )
        head = {p.pid for p in psutil.process_iter()} - before
        subprocess.run(
            [RAY, "start", "--address", info["address"], *common],
            check=True,
            env=env,
            capture_output=True,
            timeout=120,
        )
        worker = {p.pid for p in psutil.process_iter()} - before - head
        info["head_pids"], info["worker_pids"] = sorted(head), sorted(worker)
        info["worker_raylet"] = [p for p in worker if _is(p, "raylet")]
        log(f"ray cluster at {info['address']}: worker raylet {info['worker_raylet']}")
        yield info
    finally:
        # Only processes of this cluster: new since we began and naming its session dir.
        for p in psutil.process_iter():
            with contextlib.suppress(psutil.Error):
                if p.pid not in before and str(temp) in " ".join(p.cmdline()):
                    p.kill()
        shutil.rmtree(temp, ignore_errors=True)


def _is(pid: int, name: str) -> bool:
    with contextlib.suppress(psutil.Error):
        p = psutil.Process(pid)
        return name in p.name() or name in " ".join(p.cmdline()[:1])
    return False


def kill_node(
    workdir: Path, robots: int = 2, before_s: float = 15.0, after_s: float = 30.0, log: Any = print
) -> dict[str, Any]:
    """SIGKILL the worker node's raylet of a two-node cluster the server joined."""
    with ray_cluster(workdir, log) as cluster:
        server = Server(
            workdir / "node.db",
            workdir / "node.log",
            sampler="ray",
            env={"GRASPBANDIT_RAY_ADDRESS": cluster["address"], "RAY_AUTH_MODE": "disabled"},
        )
        server.start(300)
        try:
            shape_id = server.create_shapes()
            asyncio.run(run_fleet(server.url, shape_id, 1, 0.1, max_plans=1))
            side = _side_job(server.url, shape_id, before_s + after_s)
            t, box = _fleet_in_thread(server.url, shape_id, robots, before_s + after_s)
            time.sleep(before_s)
            t_kill = time.time()
            for pid in cluster["worker_raylet"]:
                os.kill(pid, signal.SIGKILL)
            log(f"killed worker raylet {cluster['worker_raylet']}")
            t.join(before_s + after_s + 200)
            res = box["res"]
            ready = httpx.get(f"{server.url}/readyz", timeout=10).json()
            side_out = _side_result(server.url, side)
            lost = _lost(server.url, res)
            out = {
                "drill": "kill_node",
                "robots": robots,
                "cluster": cluster["address"],
                "readyz_after": ready,
                "side_job": side_out,
                "fleet": res.summary(),
                **_affected(res, t_kill),
                **lost,
                "jobs_lost": lost["jobs_lost"] + (side_out["status"] != "done"),
            }
        finally:
            server.stop()
    return out


# ---------------------------------------------------------------- drill 3
def kill_api(
    workdir: Path,
    robots: int = 3,
    before_s: float = 10.0,
    after_s: float = 15.0,
    side_jobs: int = 2,
    sampler: str = "local",
    log: Any = print,
) -> dict[str, Any]:
    """SIGKILL the API mid-load, restart it on the same store.

    The robots send every plan with an Idempotency-Key and re-send it after a
    connection failure; ``side_jobs`` 2-second jobs are submitted with
    ``POST /v1/jobs`` just before the kill so that jobs are running when it dies.
    """
    db = workdir / "api.db"
    server = Server(db, workdir / "api.log", sampler=sampler)
    server.start()
    try:
        shape_id = server.create_shapes()
        asyncio.run(run_fleet(server.url, shape_id, 1, 0.1, max_plans=1))
        t, box = _fleet_in_thread(
            server.url, shape_id, robots, before_s + after_s, idempotent="kill", retry_s=120.0
        )
        time.sleep(before_s - 1.0)
        side: dict[str, str | None] = {}
        with httpx.Client(base_url=server.url, timeout=30) as c:
            for j in range(side_jobs):
                key = KEYS[-1 - j % 4]
                r = c.post(
                    "/v1/jobs",
                    json=plan_body(shape_id, 0, 9000 + j, deadline_s=2.0),
                    headers=auth(key),
                )
                r.raise_for_status()
                side[r.json()["id"]] = key
        time.sleep(1.0)
        statuses_before = {}
        with httpx.Client(base_url=server.url, timeout=30) as c:
            for jid, key in side.items():
                statuses_before[jid] = c.get(f"/v1/jobs/{jid}", headers=auth(key or "")).json()[
                    "status"
                ]
        t_kill = time.time()
        server.kill()
        log(f"killed the API (side jobs {statuses_before})")
        t_restart = time.monotonic()
        server.start()
        ready_s = time.monotonic() - t_restart
        t_ready = time.time()
        log(f"restarted: /readyz 200 after {ready_s:.2f} s")
        t.join(before_s + after_s + 300)
        res = box["res"]
        # Side jobs: each must end done with a result after the restart.
        end = time.monotonic() + 60
        side_final = {}
        with httpx.Client(base_url=server.url, timeout=30) as c:
            for jid, key in side.items():
                while True:
                    job = c.get(f"/v1/jobs/{jid}", headers=auth(key or "")).json()
                    if job["status"] not in ("queued", "running") or time.monotonic() > end:
                        break
                    time.sleep(0.2)
                side_final[jid] = {
                    "status": job["status"],
                    "samples": job["samples"],
                    "elapsed_s": job["elapsed_s"],
                    "best": job.get("best") is not None,
                    "stop_reason": job["stop_reason"],
                    "error": job["error"],
                }
        lost = _lost(server.url, res)
        side_lost = sum(1 for v in side_final.values() if v["status"] != "done" or not v["best"])
        aff = _affected(res, t_kill)
        out = {
            "drill": "kill_api",
            "robots": robots,
            "sampler": sampler,
            "readyz_after_restart_s": ready_s,
            "kill_to_ready_s": t_ready - t_kill,
            "side_jobs_at_kill": statuses_before,
            "side_jobs_after": side_final,
            "fleet": res.summary(),
            **aff,
            "affected": aff["affected"]
            + sum(1 for s in statuses_before.values() if s in ("queued", "running")),
            **lost,
            "jobs_lost": lost["jobs_lost"] + side_lost,
        }
    finally:
        server.stop()
    return out


# ---------------------------------------------------------------- drill 4
@contextlib.contextmanager
def small_fs(size: str = "4m") -> Iterator[Path]:
    """A tmpfs of ``size`` (needs root); unmounted afterwards."""
    mnt = Path(tempfile.mkdtemp(prefix="gbfull-", dir="/tmp"))
    subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)], check=True, timeout=30
    )
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False, timeout=30)
        with contextlib.suppress(OSError):
            mnt.rmdir()


def fill(path: Path) -> int:
    """Write zeros to ``path`` until the filesystem is full; returns bytes written."""
    n = 0
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        for size in (65536, 512):
            chunk = b"\0" * size
            with contextlib.suppress(OSError):
                while True:
                    n += os.write(fd, chunk)
    finally:
        os.close(fd)
    return n


def disk_full(
    workdir: Path, robots: int = 2, during_s: float = 8.0, size: str = "16m", log: Any = print
) -> dict[str, Any]:
    """Fill the store's filesystem under load; expect clear errors, no corruption, recovery."""
    with small_fs(size) as mnt:
        db = mnt / "store.db"
        server = Server(db, workdir / "full.log", sampler="local")
        server.start()
        try:
            shape_id = server.create_shapes()
            pre = asyncio.run(run_fleet(server.url, shape_id, robots, 5.0))
            junk = mnt / "junk"
            filled = fill(junk)
            t_full = time.time()
            log(f"filled {filled} bytes; df: {shutil.disk_usage(mnt)}")
            during = asyncio.run(
                run_fleet(server.url, shape_id, robots, during_s, stop_on_errors=10_000)
            )
            with httpx.Client(base_url=server.url, timeout=30) as c:
                health = c.get("/healthz").status_code
                r = c.post("/v1/jobs", json=plan_body(shape_id, 0, 1), headers=auth(KEYS[0]))
                sample_error = {
                    "status": r.status_code,
                    "body": r.text[:400],
                    "retry_after": r.headers.get("Retry-After"),
                }
            junk.unlink()
            t_free = time.time()
            # Recovery: the first plan answered 200 after space is freed.
            rec = None
            with httpx.Client(base_url=server.url, timeout=30) as c:
                end = time.monotonic() + 60
                while time.monotonic() < end:
                    r = c.post("/v1/plan", json=plan_body(shape_id, 0, 2), headers=auth(KEYS[0]))
                    if r.status_code == 200:
                        rec = time.time() - t_free
                        break
                    time.sleep(0.2)
            post = asyncio.run(run_fleet(server.url, shape_id, robots, 5.0))
            pre_check = _lost(server.url, pre)
            post_check = _lost(server.url, post)
            during_ok = _lost(server.url, during)
            alive = server.proc is not None and server.proc.poll() is None
        finally:
            server.stop()
        con = sqlite3.connect(db)
        try:
            integrity = con.execute("PRAGMA integrity_check").fetchone()[0]
            rows = con.execute("SELECT status, COUNT(*) FROM jobs GROUP BY status").fetchall()
        finally:
            con.close()
        d = during.summary()
        return {
            "drill": "disk_full",
            "fs_size": size,
            "filled_bytes": filled,
            "t_full": t_full,
            "during": {
                k: d[k]
                for k in (
                    "plans",
                    "errors",
                    "errors_by_status",
                    "error_examples",
                    "rejected_503",
                    "retry_after_missing",
                    "timeouts",
                    "transport_errors",
                )
            },
            "during_jobs_done": during_ok["jobs_done"],
            "sample_error": sample_error,
            "healthz_while_full": health,
            "recover_s_after_free": rec,
            "server_alive": alive,
            "pre_jobs_lost": pre_check["jobs_lost"],
            "pre_jobs": pre_check["jobs_checked"],
            "post_jobs_lost": post_check["jobs_lost"],
            "post_plans": post.summary()["plans"],
            "integrity_check": integrity,
            "jobs_by_status": dict(rows),
        }


# ---------------------------------------------------------------- drill 5
def fuzz(
    workdir: Path, robots: int = 2, duration_s: float = 30.0, log: Any = print
) -> dict[str, Any]:
    """Robots at about half capacity while a second client sends malformed requests."""
    server = Server(workdir / "fuzz.db", workdir / "fuzz.log", sampler="local")
    server.start()
    try:
        shape_id = server.create_shapes()
        asyncio.run(run_fleet(server.url, shape_id, 1, 0.1, max_plans=1))
        t, box = _fleet_in_thread(server.url, shape_id, robots, duration_s)
        fz = asyncio.run(
            fuzzing.run_fuzz(
                server.url, shape_id, KEYS[-1], duration_s - 1, max_requests=20_000, concurrency=2
            )
        )
        raw_status, _ = fuzzing.bad_content_length(server.port, KEYS[-1])
        t.join(duration_s + 200)
        res = box["res"]
        out = {
            "drill": "fuzz",
            "robots": robots,
            "fuzz": fz.summary(),
            "bad_content_length_status": raw_status,
            "fleet": res.summary(),
            **_lost(server.url, res),
        }
    finally:
        server.stop()
    return out


DRILLS = {
    "kill_actor": kill_actor,
    "kill_node": kill_node,
    "kill_api": kill_api,
    "disk_full": disk_full,
    "fuzz": fuzz,
    **drills_pg.DRILLS,  # replica_kill, pg_restart, pg_disk_full: a real PostgreSQL
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("drills", nargs="*", default=list(DRILLS))
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    dest = Path(args.out)
    dest.mkdir(parents=True, exist_ok=True)
    path = dest / "drills.json"
    results = json.loads(path.read_text()) if path.exists() else {}
    for name in args.drills:
        with tempfile.TemporaryDirectory(prefix=f"gbdrill-{name}-") as tmp:
            t0 = time.monotonic()
            load0 = os.getloadavg()[0]
            try:
                r = DRILLS[name](Path(tmp))
            except Exception as exc:  # a drill that cannot run is reported, not hidden
                r = {"drill": name, "failed": f"{type(exc).__name__}: {exc}"}
                log_tail = sorted(Path(tmp).glob("*.log"))
                if log_tail:
                    r["server_log_tail"] = log_tail[0].read_text()[-3000:]
            r["seconds"] = time.monotonic() - t0
            r["loadavg_start"], r["loadavg_end"] = load0, os.getloadavg()[0]
            r["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
            results[name] = r
            path.write_text(json.dumps(results, indent=1, default=str))
            print(
                json.dumps(
                    {k: v for k, v in r.items() if k not in ("fleet", "check")},
                    indent=1,
                    default=str,
                )
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
