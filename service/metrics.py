"""Prometheus metrics of one app, on a registry of its own (tests build many apps).

``graspbandit_jobs{status}``               jobs in the store by status (read at scrape time)
``graspbandit_jobs_submitted_total``        jobs accepted
``graspbandit_jobs_rejected_late_total``    jobs refused (503) since they would start too late
``graspbandit_expected_wait_seconds``       expected wait for a running slot (read at scrape)
``graspbandit_jobs_finished_total{status,stop_reason}``
``graspbandit_jobs_running`` / ``_queued``  this process's live jobs
``graspbandit_active_jobs{scope}``          queued + running jobs: ``replica`` (this process's)
                                           and ``cluster`` (every replica's, in the store)
``graspbandit_active_jobs_limit{scope}``    where admission answers 503 (``cluster`` 0: no cap)
``graspbandit_samples_total``              grasp samples (pulls) drawn
``graspbandit_samples_per_second``         over the last ``window_s`` seconds
``graspbandit_request_duration_seconds{method,route,status}``
``graspbandit_job_duration_seconds``       sampling wall time of finished jobs
``graspbandit_shape_fit_seconds``          GPIS fit + centre of mass
``graspbandit_shape_cache_total{result}``  hit / miss / refit / cut_short / provisional
``graspbandit_pool_size``, ``graspbandit_pool_ready``  the sampler backend
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable, Iterable

from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Gauge, Histogram
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.exposition import generate_latest
from prometheus_client.registry import Collector
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from graspbandit.api import JobStatus

log = logging.getLogger(__name__)

__all__ = ["CONTENT_TYPE_LATEST", "Metrics", "MetricsMiddleware"]

_LATENCY_BUCKETS = (
    0.005,
    0.01,
    0.025,
    0.05,
    0.1,
    0.25,
    0.5,
    0.6,
    0.75,
    1.0,
    2.5,
    5.0,
    10.0,
    30.0,
    60.0,
    120.0,
    600.0,
)


class _StoreCollector(Collector):
    def __init__(self, counts: Callable[[], dict[str, int]]) -> None:
        self._counts = counts

    def collect(self) -> Iterable[GaugeMetricFamily]:
        fam = GaugeMetricFamily(
            "graspbandit_jobs", "jobs in the store by status", labels=["status"]
        )
        try:
            counts = self._counts()
        except Exception:  # a closed store must not break the scrape
            log.warning("could not count the stored jobs", exc_info=True)
            counts = {}
        for status in JobStatus:
            fam.add_metric([status], counts.get(status, 0))
        yield fam


class Metrics:
    """The app's collectors; ``render()`` gives the exposition text."""

    def __init__(self, window_s: float = 10.0) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.jobs_submitted = Counter("graspbandit_jobs_submitted", "jobs accepted", registry=r)
        self.jobs_rejected_late = Counter(
            "graspbandit_jobs_rejected_late",
            "jobs refused with 503 because their wait for a slot would eat their deadline",
            registry=r,
        )
        self.expected_wait = Gauge(
            "graspbandit_expected_wait_seconds",
            "expected wait of a new job for a running slot",
            registry=r,
        )
        self.jobs_finished = Counter(
            "graspbandit_jobs_finished", "jobs that stopped", ["status", "stop_reason"], registry=r
        )
        self.jobs_running = Gauge("graspbandit_jobs_running", "jobs sampling now", registry=r)
        self.jobs_queued = Gauge("graspbandit_jobs_queued", "jobs waiting for a slot", registry=r)
        self.active_jobs = Gauge(
            "graspbandit_active_jobs",
            "queued + running jobs: this replica's (scope=replica) and every replica's, "
            "counted in the store (scope=cluster)",
            ["scope"],
            registry=r,
        )
        self.active_jobs_limit = Gauge(
            "graspbandit_active_jobs_limit",
            "active jobs at which admission answers 503 (scope=cluster: max_cluster_jobs, "
            "0 when there is no cluster-wide cap)",
            ["scope"],
            registry=r,
        )
        self.samples = Counter("graspbandit_samples", "grasp samples (pulls) drawn", registry=r)
        self.samples_rate = Gauge(
            "graspbandit_samples_per_second",
            f"grasp samples per second over the last {window_s:g} s",
            registry=r,
        )
        self.samples_rate.set_function(self._rate)
        self.requests = Histogram(
            "graspbandit_request_duration_seconds",
            "HTTP request latency",
            ["method", "route", "status"],
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.job_duration = Histogram(
            "graspbandit_job_duration_seconds",
            "sampling wall time of finished jobs",
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.fit_seconds = Histogram(
            "graspbandit_shape_fit_seconds",
            "GPIS fit and centre of mass",
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.shape_cache = Counter(
            "graspbandit_shape_cache", "shape look-ups", ["result"], registry=r
        )
        self.pool_size = Gauge("graspbandit_pool_size", "sampler workers", registry=r)
        self.pool_ready = Gauge("graspbandit_pool_ready", "1 once the sampler is up", registry=r)
        self.window_s = window_s
        self._events: collections.deque[tuple[float, int]] = collections.deque()
        self._lock = threading.Lock()

    def watch_store(self, counts: Callable[[], dict[str, int]]) -> None:
        self.registry.register(_StoreCollector(counts))

    def add_samples(self, n: int) -> None:
        if n <= 0:
            return
        self.samples.inc(n)
        now = time.monotonic()
        with self._lock:
            self._events.append((now, n))
            self._trim(now)

    def _trim(self, now: float) -> None:
        while self._events and self._events[0][0] < now - self.window_s:
            self._events.popleft()

    def _rate(self) -> float:
        now = time.monotonic()
        with self._lock:
            self._trim(now)
            return sum(n for _, n in self._events) / self.window_s

    def render(self) -> bytes:
        return generate_latest(self.registry)


class MetricsMiddleware:
    """Times every HTTP request into ``graspbandit_request_duration_seconds``.

    The route label is the matched path template (``/v1/jobs/{job_id}``), so
    ids do not explode the label set; unmatched paths are ``"unmatched"``.
    """

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500
        # The request's arrival, before its body is read: a plan's deadline counts from here.
        scope.setdefault("state", {})["arrived"] = time.monotonic()

        async def send_wrapper(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            route = scope.get("route")
            path = getattr(route, "path", None) or "unmatched"
            self.metrics.requests.labels(scope["method"], path, str(status)).observe(
                time.perf_counter() - start
            )
