"""``graspbandit_pool_utilisation``: the busy share of the sampler's workers.

The operator page shows it beside the other pool numbers, read from
``/metrics`` like them, so the page and Prometheus never disagree. For the Ray
pool it is the mean over actors of the busy share over the last ``window_s``
seconds (from the pool's own per-actor busy time, :meth:`PoolStats.utilisation`);
the local backend keeps no busy time, so the gauge reads NaN there.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
from typing import Any

from fastapi import FastAPI
from prometheus_client import Gauge

__all__ = ["PoolUsage", "install_pool_usage"]

log = logging.getLogger(__name__)


class PoolUsage:
    """Callable for ``Gauge.set_function``: the pool's busy share over a sliding window."""

    def __init__(self, app: FastAPI, window_s: float = 10.0) -> None:
        self.app = app
        self.window_s = window_s
        self._seen: collections.deque[tuple[float, Any]] = collections.deque()  # (t, PoolStats)
        self._lock = threading.Lock()

    def _pool(self) -> Any:
        backend = getattr(self.app.state, "backend", None)
        pool = getattr(backend, "pool", None)
        if pool is None or getattr(pool, "closed", True) or not hasattr(pool, "stats"):
            return None
        return pool

    def __call__(self) -> float:
        pool = self._pool()
        if pool is None:
            return math.nan
        try:
            stats = pool.stats()
        except Exception:  # a scrape must not fail because the pool is going away
            log.debug("pool stats unavailable", exc_info=True)
            return math.nan
        now = stats.wall_s  # the pool's own clock: the window and the busy times agree
        with self._lock:
            self._seen.append((now, stats))
            # Keep the newest snapshot at least window_s old as the baseline.
            while len(self._seen) > 2 and self._seen[1][0] <= now - self.window_s:
                self._seen.popleft()
            since = self._seen[0][1] if len(self._seen) > 1 else None
        shares = stats.utilisation(since)
        return float(sum(shares) / len(shares)) if shares else 0.0


def install_pool_usage(app: FastAPI) -> None:
    """Register the gauge on the app's metrics registry."""
    gauge = Gauge(
        "graspbandit_pool_utilisation",
        "busy share of the sampler's workers over the last 10 s (NaN: not measured)",
        registry=app.state.metrics.registry,
    )
    gauge.set_function(PoolUsage(app))
