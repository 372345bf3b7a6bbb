"""Shared pieces of the load, soak and drill scripts: the server, the robots, the meters.

Everything talks to 127.0.0.1 only, and every loop is bounded in count and in
time: a robot stops at its step's end time (or after ``max_plans``), every
request has a client timeout, and every wait has a deadline.

- :class:`Server` runs ``graspbandit serve`` as a subprocess (on a free
  loopback port, its own SQLite file, API keys so that each robot is its own
  caller), can be killed with SIGKILL and restarted on the same store.
- :func:`run_fleet` runs N simulated robots for a fixed time; each loops
  ``POST /v1/plan`` (100 generated grasps, deadline 0.5 s) then
  ``GET /v1/jobs/{id}``, and backs off ``Retry-After`` seconds on a 503.
- :class:`ProcMeter` samples CPU and RSS of the server, every process it
  started (Ray's gcs/raylet/workers when the sampler is a local Ray) and this
  process, with psutil.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "bench" / "results"
GRASPBANDIT = str(Path(sys.executable).with_name("graspbandit"))
OBJECT, GRID = "measuring_cup", 25
DEADLINE_S = 0.5
# The API's own tolerance for POST /v1/plan (docs/api.md "Plan").
BOUND_S = DEADLINE_S * 1.10 + 0.05
CLIENT_TIMEOUT_S = 60.0
KEYS = [f"robot-key-{i:03d}" for i in range(32)]


def _die_with_parent() -> None:
    """In the child: SIGTERM when the process that started it dies (Linux), so a
    killed test run or drill never leaves a server (and its Ray) behind."""
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_quiet(
    threshold: float = 1.0, poll_s: float = 30.0, max_s: float = 1200.0, log: Any = print
) -> dict[str, Any]:
    """Wait (bounded) for the 1-minute load average to drop below ``threshold``."""
    t0 = time.monotonic()
    while True:
        load = os.getloadavg()
        if load[0] < threshold:
            return {"quiet": True, "loadavg": load, "waited_s": time.monotonic() - t0}
        if time.monotonic() - t0 >= max_s:
            return {"quiet": False, "loadavg": load, "waited_s": time.monotonic() - t0}
        log(f"load average {load[0]:.2f} >= {threshold}; waiting {poll_s:.0f} s")
        time.sleep(poll_s)


def shape_body() -> dict[str, Any]:
    """``POST /v1/shapes`` body of the bundled object at 25×25."""
    from graspbandit.workers.objects import make_object

    return {"observations": make_object(OBJECT, GRID).observations.to_dict()}


def plan_body(
    shape_id: str, grasp_seed: int, job_seed: int, deadline_s: float = DEADLINE_S
) -> dict[str, Any]:
    return {
        "shape": {"id": shape_id},
        "generate": {"count": 100, "seed": grasp_seed},
        "budget": {"deadline_s": deadline_s},
        "seed": job_seed,
    }


def auth(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


# ------------------------------------------------------------------ the server
class Server:
    """``graspbandit serve`` in a subprocess on 127.0.0.1 (bounded start-up waits)."""

    def __init__(
        self,
        db: Path | str,
        log: Path,
        sampler: str | None = "local",
        env: dict[str, str] | None = None,
        port: int | None = None,
        keys: list[str] | None = None,
    ) -> None:
        """``sampler`` None: no ``--sampler`` flag and no ``GRASPBANDIT_SAMPLER``, so
        ``serve`` runs its own default (the Ray backend)."""
        # a PostgreSQL URL stays a string (Path would fold its "//")
        self.db = db if str(db).startswith("postgres") else Path(db)
        self.log, self.sampler = Path(log), sampler
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.keys = KEYS if keys is None else keys
        self.env = {
            **os.environ,
            "OPENBLAS_NUM_THREADS": "1",
            "GRASPBANDIT_API_KEYS": ",".join(self.keys),
            "GRASPBANDIT_METRICS_PUBLIC": "true",
            **(env or {}),
        }
        if sampler is None:
            self.env.pop("GRASPBANDIT_SAMPLER", None)
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def start(self, timeout_s: float = 180.0) -> float:
        """Start and wait until ``/readyz`` is 200; returns the seconds that took."""
        cmd = [
            GRASPBANDIT,
            "serve",
            "--host",
            "127.0.0.1",
            "--port",
            str(self.port),
            "--db",
            str(self.db),
            *([] if self.sampler is None else ["--sampler", self.sampler]),
        ]
        t0 = time.monotonic()
        with self.log.open("ab") as out:
            # Own session: a SIGKILL drill must not take this process with it.
            self.proc = subprocess.Popen(
                cmd,
                cwd=REPO,
                stdout=out,
                stderr=subprocess.STDOUT,
                env=self.env,
                start_new_session=True,
                preexec_fn=_die_with_parent,
            )
        try:
            self.wait_ready(timeout_s)
        except BaseException:
            self.stop()  # a server that will not be ready must not outlive the caller
            raise
        return time.monotonic() - t0

    def wait_ready(self, timeout_s: float = 180.0) -> float:
        t0 = time.monotonic()
        while True:
            if self.proc is not None and self.proc.poll() is not None:
                raise RuntimeError(
                    f"server exited {self.proc.returncode}: {self.log.read_text()[-3000:]}"
                )
            with contextlib.suppress(httpx.TransportError):
                r = httpx.get(f"{self.url}/readyz", timeout=2)
                if r.status_code == 200:
                    return time.monotonic() - t0
                detail = r.json().get("detail") if r.status_code == 503 else None
                if detail and detail != "sampler starting":
                    # The sampler failed to start (e.g. a local Ray timed out on a
                    # loaded host): it will not become ready, so stop waiting.
                    raise RuntimeError(f"server not ready: {detail}")
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"server not ready in {timeout_s} s")
            time.sleep(0.1)

    def kill(self) -> None:
        """SIGKILL the server and (for a local Ray) the processes it started."""
        if self.proc is None:
            return
        kids = []
        with contextlib.suppress(psutil.Error):
            kids = psutil.Process(self.proc.pid).children(recursive=True)
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(30)
        for k in kids:
            with contextlib.suppress(psutil.Error):
                k.kill()
        psutil.wait_procs(kids, timeout=10)

    def stop(self, timeout_s: float = 30.0) -> None:
        """SIGTERM (graceful: running jobs checkpoint), SIGKILL if it hangs."""
        if self.proc is None or self.proc.poll() is not None:
            return
        kids = []
        with contextlib.suppress(psutil.Error):
            kids = psutil.Process(self.proc.pid).children(recursive=True)
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        _, alive = psutil.wait_procs(kids, timeout=10)
        for k in alive:
            with contextlib.suppress(psutil.Error):
                k.kill()

    def __enter__(self) -> Server:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def create_shapes(self) -> str:
        """Every key sends the same observations (one fit, cached); returns the id."""
        body = shape_body()
        ids = set()
        with httpx.Client(base_url=self.url, timeout=120) as c:
            for key in self.keys:
                r = c.post("/v1/shapes", json=body, headers=auth(key))
                r.raise_for_status()
                ids.add(r.json()["id"])
        assert len(ids) == 1, ids
        return ids.pop()

    def samples_total(self) -> float:
        """``graspbandit_samples_total`` from ``/metrics``."""
        text = httpx.get(f"{self.url}/metrics", timeout=10).text
        for line in text.splitlines():
            if line.startswith("graspbandit_samples_total "):
                return float(line.split()[1])
        return float("nan")


# ------------------------------------------------------------------ the meters
def _role(p: psutil.Process, server_pid: int | None) -> str:
    if p.pid == os.getpid():
        return "loadgen"
    if p.pid == server_pid:
        return "api"
    try:
        cmd = " ".join(p.cmdline())
        name = p.name()
    except psutil.Error:
        return "gone"
    for key in (
        "gcs_server",
        "raylet",
        "dashboard",
        "log_monitor",
        "monitor.py",
        "runtime_env",
        "ray_client_server",
    ):
        if key in cmd:
            return key.removesuffix(".py")
    if "SamplerActor" in name or "SamplerActor" in cmd or "ray::" in name:
        return "ray_actor"
    if "default_worker" in cmd:
        return "ray_worker"
    return name


class ProcMeter:
    """Samples CPU% and RSS of the server's process tree and this process.

    ``extra_pids`` adds processes outside the tree (a ``ray start`` cluster).
    Runs on a thread every ``interval_s`` until :meth:`stop`.
    """

    def __init__(self, server_pid: int | None, interval_s: float = 1.0, extra: Any = None) -> None:
        self.server_pid, self.interval_s = server_pid, interval_s
        self.extra = extra  # callable -> list[int]
        self.samples: list[dict[str, Any]] = []
        self._procs: dict[int, psutil.Process] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="procmeter")

    def _tree(self) -> list[psutil.Process]:
        pids = [os.getpid()]
        if self.server_pid is not None:
            with contextlib.suppress(psutil.Error):
                root = psutil.Process(self.server_pid)
                pids += [root.pid] + [c.pid for c in root.children(recursive=True)]
        if self.extra is not None:
            with contextlib.suppress(Exception):
                pids += list(self.extra())
        out = []
        for pid in dict.fromkeys(pids):
            if pid not in self._procs:
                with contextlib.suppress(psutil.Error):
                    p = psutil.Process(pid)
                    p.cpu_percent(None)  # prime
                    self._procs[pid] = p
            if pid in self._procs:
                out.append(self._procs[pid])
        return out

    def sample(self) -> dict[str, Any]:
        rows = []
        for p in self._tree():
            try:
                with p.oneshot():
                    rows.append(
                        {
                            "pid": p.pid,
                            "role": _role(p, self.server_pid),
                            "cpu": p.cpu_percent(None),
                            "rss_mb": p.memory_info().rss / 2**20,
                        }
                    )
            except psutil.Error:
                self._procs.pop(p.pid, None)
        snap = {"t": time.time(), "loadavg": os.getloadavg()[0], "procs": rows}
        self.samples.append(snap)
        return snap

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.sample()

    def start(self) -> ProcMeter:
        self._tree()
        self._thread.start()
        return self

    def stop(self) -> list[dict[str, Any]]:
        self._stop.set()
        self._thread.join(10)
        return self.samples

    @staticmethod
    def summary(samples: list[dict[str, Any]], skip: int = 1) -> dict[str, dict[str, float]]:
        """Per role: mean and max CPU% (of one core), mean and max RSS (MiB), process count."""
        by: dict[str, list[tuple[float, float]]] = {}
        counts: dict[str, int] = {}
        for snap in samples[skip:] or samples:
            per: dict[str, list[float]] = {}
            for r in snap["procs"]:
                per.setdefault(r["role"], [0.0, 0.0, 0])  # type: ignore[list-item]
                per[r["role"]][0] += r["cpu"]
                per[r["role"]][1] += r["rss_mb"]
                per[r["role"]][2] += 1
            for role, (cpu, rss, n) in per.items():
                by.setdefault(role, []).append((cpu, rss))
                counts[role] = max(counts.get(role, 0), int(n))
        out = {}
        for role, vals in by.items():
            a = np.asarray(vals)
            out[role] = {
                "procs": counts[role],
                "cpu_mean": float(a[:, 0].mean()),
                "cpu_max": float(a[:, 0].max()),
                "rss_mean_mb": float(a[:, 1].mean()),
                "rss_max_mb": float(a[:, 1].max()),
            }
        return out


# ------------------------------------------------------------------ the robots
@dataclasses.dataclass
class FleetResult:
    robots: int
    duration_s: float
    latencies: list[float] = dataclasses.field(default_factory=list)
    samples: list[int] = dataclasses.field(default_factory=list)
    job_ids: list[str] = dataclasses.field(default_factory=list)
    job_keys: dict[str, str] = dataclasses.field(default_factory=dict)
    statuses: Counter[str] = dataclasses.field(default_factory=Counter)
    errors: list[str] = dataclasses.field(default_factory=list)
    rejected_503: int = 0
    retry_after_missing: int = 0
    rejected_429: int = 0
    timeouts: int = 0
    transport_errors: int = 0
    poll_errors: int = 0
    retried: int = 0  # idempotent re-sends after a connection failure
    stop_reasons: Counter[str] = dataclasses.field(default_factory=Counter)
    # (wall time, latency) of each served plan, for recovery curves
    timeline: list[tuple[float, float]] = dataclasses.field(default_factory=list)
    # (wall time, kind) of each failure
    fail_times: list[tuple[float, str]] = dataclasses.field(default_factory=list)
    # cold calls: per served plan, the case and the answer (for grading)
    answers: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    cases_exhausted: int = 0

    @property
    def served(self) -> int:
        return len(self.latencies)

    @property
    def error_count(self) -> int:
        return len(self.errors) + self.timeouts + self.transport_errors + self.poll_errors

    @property
    def misses(self) -> int:
        return sum(lat > BOUND_S for lat in self.latencies)

    def summary(self) -> dict[str, Any]:
        lat = np.asarray(self.latencies) if self.latencies else np.asarray([np.nan])
        attempts = self.served + self.error_count + self.rejected_503 + self.rejected_429
        return {
            "robots": self.robots,
            "duration_s": round(self.duration_s, 2),
            "plans": self.served,
            "plans_per_s": self.served / self.duration_s,
            "p50_s": float(np.percentile(lat, 50)),
            "p99_s": float(np.percentile(lat, 99)),
            "max_s": float(np.max(lat)),
            "deadline_misses": self.misses,
            "miss_rate": self.misses / max(self.served, 1),
            "errors": self.error_count,
            "error_rate": self.error_count / max(attempts, 1),
            "errors_by_status": dict(Counter(e.split(":")[0] for e in self.errors)),
            "error_examples": self.errors[:5],
            "rejected_503": self.rejected_503,
            "retry_after_missing": self.retry_after_missing,
            "rejected_429": self.rejected_429,
            "timeouts": self.timeouts,
            "transport_errors": self.transport_errors,
            "poll_errors": self.poll_errors,
            "retried": self.retried,
            "samples_per_s": float(np.sum(self.samples)) / self.duration_s,
            "samples_per_plan_p50": float(np.median(self.samples)) if self.samples else 0.0,
            "samples_per_plan_mean": float(np.mean(self.samples)) if self.samples else 0.0,
            "stop_reasons": dict(self.stop_reasons),
            "cases_exhausted": self.cases_exhausted,
        }


@dataclasses.dataclass
class ColdSource:
    """Cold calls: ready ``POST /v1/plan`` bodies (a new object and new grasps each),
    handed out in order, each to one robot once (a 503 resends the same body)."""

    bodies: list[tuple[str, bytes]]  # (case key, JSON body)
    taken: int = 0

    def take(self) -> tuple[str, bytes] | None:
        if self.taken >= len(self.bodies):
            return None
        self.taken += 1
        return self.bodies[self.taken - 1]


async def _robot(
    i: int,
    client: httpx.AsyncClient,
    shape_id: str,
    end: float,
    res: FleetResult,
    *,
    grasp_seed: int | None,
    max_plans: int,
    stop_on_errors: int,
    keys: list[str],
    poll: bool,
    idempotent: str | None,
    retry_s: float,
    cold: ColdSource | None = None,
) -> None:
    """One robot. With ``idempotent`` (a tag), every plan carries an Idempotency-Key
    and a connection failure is retried with the same key (for at most ``retry_s``),
    as a robot riding out a server restart does; the answer is then the job the
    first attempt made. With ``cold``, every plan is the next body of the source
    (a new object each call) and each answer is kept in ``res.answers``."""
    key = keys[i % len(keys)]
    gseed = i if grasp_seed is None else grasp_seed
    n = 0
    pending: tuple[str, bytes] | None = None  # a cold body to resend after a 503
    while time.monotonic() < end and n < max_plans and res.error_count < stop_on_errors:
        n += 1
        case_key = None
        if cold is not None:
            item = pending or cold.take()
            pending = None
            if item is None:
                res.cases_exhausted += 1
                break
            case_key, content = item
        else:
            body = plan_body(shape_id, gseed, job_seed=i * 100_000 + n)
        headers = auth(key)
        if cold is not None:
            headers["Content-Type"] = "application/json"
        if idempotent:
            headers["Idempotency-Key"] = f"{idempotent}-r{i}-p{n}"
        t0 = time.monotonic()
        give_up = t0 + retry_s
        r = None
        while r is None:
            try:
                if cold is not None:
                    r = await client.post("/v1/plan", content=content, headers=headers)
                else:
                    r = await client.post("/v1/plan", json=body, headers=headers)
            except httpx.HTTPError as exc:
                timeout = isinstance(exc, httpx.TimeoutException)
                res.fail_times.append((time.time(), f"{type(exc).__name__}"))
                if idempotent and time.monotonic() < give_up:
                    res.retried += 1
                    await asyncio.sleep(0.2)
                    continue
                if timeout:
                    res.timeouts += 1
                else:
                    res.transport_errors += 1
                    await asyncio.sleep(0.2)
                break
            if idempotent and r.status_code == 503 and time.monotonic() < give_up:
                # not_ready while a restarted server's sampler starts: same key again.
                res.retried += 1
                await asyncio.sleep(min(float(r.headers.get("Retry-After", 1)), 5.0))
                r = None
        if r is None:
            continue
        lat = time.monotonic() - t0
        res.statuses[str(r.status_code)] += 1
        if r.status_code == 200:
            job = r.json()
            res.latencies.append(lat)
            res.samples.append(int(job["samples"]))
            res.job_ids.append(job["id"])
            res.job_keys[job["id"]] = key
            res.stop_reasons[str(job["stop_reason"])] += 1
            res.timeline.append((time.time(), lat))
            if case_key is not None:
                best = job.get("best") or {}
                res.answers.append(
                    {
                        "case": case_key,
                        "latency_s": lat,
                        "samples": int(job["samples"]),
                        "best_index": best.get("index"),
                        "best_pulls": best.get("pulls"),
                        "center_of_mass": (job.get("settings") or {}).get("center_of_mass"),
                    }
                )
            if job["status"] != "done":
                res.errors.append(f"200-{job['status']}: {job.get('error')}")
            if poll:
                try:
                    g = await client.get(f"/v1/jobs/{job['id']}", headers=auth(key))
                    if g.status_code != 200 or g.json()["status"] != "done":
                        res.poll_errors += 1
                        res.fail_times.append((time.time(), f"poll {g.status_code}"))
                except httpx.HTTPError as exc:
                    res.poll_errors += 1
                    res.fail_times.append((time.time(), f"poll {type(exc).__name__}"))
        elif r.status_code in (503, 429):
            ra = r.headers.get("Retry-After")
            if r.status_code == 503:
                res.rejected_503 += 1
            else:
                res.rejected_429 += 1
            if ra is None:
                res.retry_after_missing += 1
            res.fail_times.append((time.time(), str(r.status_code)))
            if cold is not None:
                pending = (case_key, content)
            await asyncio.sleep(min(float(ra or 1), 5.0))
        else:
            res.errors.append(f"{r.status_code}: {r.text[:200]}")
            res.fail_times.append((time.time(), str(r.status_code)))


async def run_fleet(
    url: str,
    shape_id: str,
    robots: int,
    duration_s: float,
    *,
    grasp_seed: int | None = 0,
    max_plans: int = 100_000,
    stop_on_errors: int = 50,
    keys: list[str] | None = None,
    poll: bool = True,
    ramp_s: float = 0.0,
    idempotent: str | None = None,
    retry_s: float = 90.0,
    cold: ColdSource | None = None,
) -> FleetResult:
    """``robots`` robots for ``duration_s`` seconds (each stops by itself at the end).

    ``grasp_seed``: the ``generate.seed`` of every robot (one grasp set, as a fleet
    re-planning one part), or None for a set per robot. ``ramp_s`` staggers starts.
    ``cold``: bodies of cold calls (then ``shape_id`` and ``grasp_seed`` are unused).
    """
    keys = KEYS if keys is None else keys
    res = FleetResult(robots=robots, duration_s=duration_s)
    limits = httpx.Limits(max_connections=robots + 8, max_keepalive_connections=robots + 8)
    timeout = httpx.Timeout(CLIENT_TIMEOUT_S, connect=10.0)
    t0 = time.monotonic()
    end = t0 + duration_s
    async with httpx.AsyncClient(base_url=url, limits=limits, timeout=timeout) as client:

        async def staggered(i: int) -> None:
            if ramp_s:
                await asyncio.sleep(ramp_s * i / robots)
            await _robot(
                i,
                client,
                shape_id,
                end,
                res,
                grasp_seed=grasp_seed,
                max_plans=max_plans,
                stop_on_errors=stop_on_errors,
                keys=keys,
                poll=poll,
                idempotent=idempotent,
                retry_s=retry_s,
                cold=cold,
            )

        # Bounded: every robot stops at `end`; in-flight calls end within the client timeout.
        await asyncio.wait_for(
            asyncio.gather(*(staggered(i) for i in range(robots))),
            timeout=duration_s + CLIENT_TIMEOUT_S + retry_s + 30,
        )
    res.duration_s = time.monotonic() - t0
    return res


def check_jobs(
    url: str,
    job_keys: dict[str, str | None],
    keys: list[str] | None = None,
    deadline_s: float = 600.0,
) -> dict[str, Any]:
    """GET every job (with the key that owns it, else every key); counts by status."""
    keys = KEYS if keys is None else keys
    job_ids = list(job_keys)
    out: Counter[str] = Counter()
    bad: list[str] = []
    end = time.monotonic() + deadline_s
    with httpx.Client(base_url=url, timeout=30) as c:
        for jid in job_ids:
            if time.monotonic() > end:
                out["unchecked"] += 1
                continue
            found = False
            owner = job_keys[jid]
            for key in ([owner] if owner else []) + [k for k in keys if k != owner]:
                r = c.get(f"/v1/jobs/{jid}", headers=auth(key))
                if r.status_code == 200:
                    job = r.json()
                    ok = job["status"] == "done" and job.get("best") is not None
                    out[job["status"] if ok else f"{job['status']}_no_result"] += 1
                    if not ok and len(bad) < 10:
                        bad.append(
                            json.dumps(
                                {k: job.get(k) for k in ("id", "status", "stop_reason", "error")}
                            )
                        )
                    found = True
                    break
            if not found:
                out["missing"] += 1
                if len(bad) < 10:
                    bad.append(f"{jid}: missing")
    return {"checked": len(job_ids), "by_status": dict(out), "bad_examples": bad}


@contextlib.contextmanager
def metering(
    server_pid: int | None, interval_s: float = 1.0, extra: Any = None
) -> Iterator[ProcMeter]:
    m = ProcMeter(server_pid, interval_s, extra).start()
    try:
        yield m
    finally:
        m.stop()
