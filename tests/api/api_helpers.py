"""Helpers of the API tests: request bodies, an in-process server, a real uvicorn process."""

from __future__ import annotations

import asyncio
import contextlib
import copy
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from builders import ellipse_observations

from graspbandit.service.app import create_app
from graspbandit.service.settings import Settings
from graspbandit.workers.gpis import GPIS

KEY = "key-alice-0123456789"
OTHER_KEY = "key-bob-9876543210"
REPO = Path(__file__).resolve().parents[2]


def grid_observations(n: int = 12, seed: int = 0) -> dict[str, Any]:
    """The half-occluded ellipse of ``builders`` as wire grid observations."""
    o = ellipse_observations(n, seed=seed)
    return {
        "kind": "grid",
        "sdf": o.sdf.tolist(),
        "origin": [0.0, 0.0],
        "resolution": o.workspace.resolution,
        "observed": o.observed.tolist(),
        "noise": 0.003**2,
    }


_GP: dict[int, dict[str, Any]] = {}


def fitted_gp(n: int = 12) -> dict[str, Any]:
    """A complete ``gp`` for :func:`grid_observations` (fitted once per process), so shape
    requests that carry it fit nothing."""
    if n not in _GP:
        o = ellipse_observations(n)
        _GP[n] = GPIS(seed=0).fit(o).params_.to_dict()
    return copy.deepcopy(_GP[n])


def shape_body(n: int = 12, *, fit: bool = False, seed: int = 0) -> dict[str, Any]:
    body: dict[str, Any] = {"observations": grid_observations(n, seed)}
    if not fit:
        body["gp"] = fitted_gp(n)
    return body


def two_finger_grasps(count: int, seed: int = 0) -> list[dict[str, Any]]:
    """``count`` opposing two-finger plans around the ellipse centre (0.15, 0.15)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        t = rng.uniform(0, 2 * np.pi)
        d = np.array([np.cos(t), np.sin(t)])
        p = np.array([-d[1], d[0]]) * rng.uniform(-0.02, 0.02)
        c = np.array([0.15, 0.15])
        out.append(
            {
                "lines": [
                    [(c + 0.13 * d + p).tolist(), (c + p).tolist()],
                    [(c - 0.13 * d + p).tolist(), (c + p).tolist()],
                ]
            }
        )
    return out


def job_body(shape: dict[str, Any], **fields: Any) -> dict[str, Any]:
    """A job on ``shape``; its six arms are copies of one grasp, so none is ever eliminated
    and a job with a deadline runs until it."""
    body: dict[str, Any] = {
        "shape": shape,
        "grasps": two_finger_grasps(1) * 6,
        "budget": {"deadline_s": 0.5},
    }
    body.update(fields)
    return body


def settings(tmp_path: Path, **overrides: Any) -> Settings:
    base: dict[str, Any] = {
        "db": str(tmp_path / "graspbandit.db"),
        "sampler": "local",
        "checkpoint_interval_s": 0.2,
        "snapshot_interval_s": 0.05,
    }
    base.update(overrides)
    return Settings(**base)


@contextlib.asynccontextmanager
async def serve(s: Settings, api_key: str | None = None) -> AsyncIterator[httpx.AsyncClient]:
    """The app in-process (its lifespan run here) behind an ``httpx.AsyncClient``."""
    app = create_app(s)
    headers = {"Authorization": f"Bearer {api_key}"} if api_key else None
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(
            transport=transport, base_url="http://testserver", headers=headers, timeout=60.0
        ) as client:
            client.app = app  # type: ignore[attr-defined]
            yield client


async def wait_for(
    client: httpx.AsyncClient,
    job_id: str,
    *,
    statuses: tuple[str, ...] = ("done", "failed", "cancelled"),
    timeout: float = 30.0,
) -> dict[str, Any]:
    """Poll a job until its status is one of ``statuses``."""
    end = time.monotonic() + timeout
    while True:
        r = await client.get(f"/v1/jobs/{job_id}")
        assert r.status_code == 200, r.text
        job = r.json()
        if job["status"] in statuses:
            return job
        if time.monotonic() > end:
            raise AssertionError(f"job {job_id} still {job['status']} after {timeout} s")
        await asyncio.sleep(0.05)


# --------------------------------------------------------------- real uvicorn
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class UvicornProcess:
    """``run_server`` in a subprocess on a free loopback port (env: GRASPBANDIT_*)."""

    def __init__(self, env: dict[str, str], log: Path) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", **env}
        self.log = log
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self, timeout: float = 60.0) -> UvicornProcess:
        code = (
            "from graspbandit.service.app import run_server; "
            f"run_server(host='127.0.0.1', port={self.port}, log_level='warning')"
        )
        out = self.log.open("ab")
        self.proc = subprocess.Popen(
            [sys.executable, "-c", code],
            env=self.env,
            cwd=REPO,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.log.read_text()[-3000:]}")
            with contextlib.suppress(httpx.TransportError):
                if httpx.get(f"{self.url}/healthz", timeout=1.0).status_code == 200:
                    return self
            time.sleep(0.1)
        raise RuntimeError("server did not come up")

    def kill(self) -> None:
        """SIGKILL: no shutdown, no final checkpoint."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.kill()


class GatedBackend:
    """A local sampler backend that comes up only when ``GatedBackend.gate`` is set
    (or fails to, with ``GatedBackend.fail``): for readiness tests."""

    name = "local"
    gate: asyncio.Event | None = None
    fail: str | None = None

    def __init__(self, settings: Settings) -> None:
        from graspbandit.service.backends import LocalBackend

        self.inner = LocalBackend(settings)

    async def start(self) -> None:
        assert GatedBackend.gate is not None
        await GatedBackend.gate.wait()
        if GatedBackend.fail:
            raise RuntimeError(GatedBackend.fail)
        await self.inner.start()

    async def close(self) -> None:
        await self.inner.close()

    @property
    def ready(self) -> bool:
        return self.inner.ready

    @property
    def size(self) -> int:
        return self.inner.size

    def sampler(
        self, evaluator: Any, *, job_id: str, shared: bool = False, deadline_s: float | None = None
    ) -> Any:
        return self.inner.sampler(evaluator, job_id=job_id, shared=shared, deadline_s=deadline_s)

    def release(self, sampler: Any) -> None:
        self.inner.release(sampler)
