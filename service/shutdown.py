"""A clean exit for a server with an embedded Ray: nothing left running after it.

``ray.shutdown()`` stops the workers, the raylet and the GCS this process
started, but Ray's ``DashboardAgent`` and ``RuntimeEnvAgent`` (children of the
raylet) outlive it and ignore SIGTERM: each restart of ``graspbandit serve``
on a laptop leaked about 250 MB. :func:`stop_embedded_ray` snapshots this
process's Ray descendants *before* shutting Ray down, then ends the ones still
alive: SIGTERM, and SIGKILL after a grace period. It only ever signals
processes it found below this process (psutil checks each one's start time, so
a reused pid is never hit), never a Ray someone else started.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import time
from typing import Any

import psutil

__all__ = ["embedded_ray_running", "ray_descendants", "reap", "stop_embedded_ray"]

log = logging.getLogger(__name__)

_RAY_NAMES = ("ray::", "raylet", "gcs_server")


def _is_ray(p: psutil.Process) -> bool:
    with contextlib.suppress(psutil.Error):
        name = p.name()
        if name.startswith(_RAY_NAMES):
            return True
        # dashboard, log monitor, runtime-env agent before it renames itself: python -m ray...
        return any("/ray/" in part or part.startswith("ray.") for part in p.cmdline()[:4])
    return False


def ray_descendants(pid: int | None = None) -> list[psutil.Process]:
    """Ray's processes below ``pid`` (default: this process), at any depth."""
    try:
        kids = psutil.Process(pid).children(recursive=True)
    except psutil.Error:
        return []
    return [k for k in kids if _is_ray(k)]


def _alive(procs: list[psutil.Process]) -> list[psutil.Process]:
    out = []
    for p in procs:
        with contextlib.suppress(psutil.Error):
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                out.append(p)
    return out


def reap(procs: list[psutil.Process], term_s: float = 1.0, kill_s: float = 2.0) -> dict[str, int]:
    """End ``procs``: SIGTERM, then SIGKILL whatever is alive after ``term_s``.

    Returns how many were signalled each way and how many are still alive.
    """
    alive = _alive(procs)
    terminated = len(alive)
    for p in alive:
        with contextlib.suppress(psutil.Error):
            p.terminate()
    _, alive = psutil.wait_procs(alive, timeout=term_s)
    alive = _alive(alive)
    killed = len(alive)
    for p in alive:
        with contextlib.suppress(psutil.Error):
            p.kill()
    _, alive = psutil.wait_procs(alive, timeout=kill_s)
    return {"terminated": terminated, "killed": killed, "left": len(_alive(alive))}


def embedded_ray_running() -> bool:
    """Whether this process is connected to Ray (without importing Ray)."""
    ray = sys.modules.get("ray")
    return bool(ray is not None and ray.is_initialized())


def stop_embedded_ray(grace_s: float = 2.0) -> dict[str, Any]:
    """``ray.shutdown()``, then end every Ray process this process started that outlived it.

    Call only for a Ray this process started (``ray.init(address="local")``);
    bounded by about ``grace_s + 3`` seconds.
    """
    t0 = time.monotonic()
    procs = ray_descendants()
    ray = sys.modules.get("ray")
    if ray is not None:
        try:
            ray.shutdown()
        except Exception:  # still reap what it started
            log.exception("ray.shutdown() failed")
    _, alive = psutil.wait_procs(_alive(procs), timeout=grace_s)
    outcome = reap(_alive(alive))
    outcome.update(found=len(procs), seconds=round(time.monotonic() - t0, 2))
    log.info(
        "embedded Ray stopped: %d processes, %d needed SIGKILL, %.2f s",
        len(procs),
        outcome["killed"],
        outcome["seconds"],
    )
    return outcome
