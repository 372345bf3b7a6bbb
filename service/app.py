"""The graspbandit HTTP service (API v1): the app factory and the server runner.

``create_app(settings)`` builds the FastAPI app; its ``lifespan`` opens the
store, loads the API-key hashes, starts the sampler backend and resumes the
jobs the store lists as queued or running, and at shutdown checkpoints every
live job so the next start resumes it, then stops the embedded Ray (if it
started one) and every process that Ray started. ``run_server(settings, host, port)``
serves it with uvicorn, refusing a non-loopback address without an API key.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import AsyncIterator
from importlib import metadata
from typing import Any

from fastapi import FastAPI
from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from graspbandit.api import ErrorBody, ErrorDetail
from graspbandit.service import routes
from graspbandit.service.auth import check_bind, hash_key
from graspbandit.service.backends import load_backend
from graspbandit.service.errors import HTTPProblem, install_handlers
from graspbandit.service.faults import LimitExceeded
from graspbandit.service.jobs import JobManager
from graspbandit.service.leases import LeaseKeeper
from graspbandit.service.metrics import Metrics, MetricsMiddleware
from graspbandit.service.reads import JobReads
from graspbandit.service.replicas import ReplicaStore
from graspbandit.service.settings import Settings
from graspbandit.service.shapes import ShapeService
from graspbandit.service.shutdown import embedded_ray_running, stop_embedded_ray
from graspbandit.service.store import (
    ACTIVE_STATUSES,
    JobRow,
    StoreThread,
    is_postgres_url,
    open_store,
)
from graspbandit.service.ui import install_ui, operation_id

__all__ = ["VERSION", "BodyLimitMiddleware", "create_app", "run_server"]

log = logging.getLogger(__name__)

try:
    VERSION = metadata.version("graspbandit")
except metadata.PackageNotFoundError:  # pragma: no cover - running from a bare checkout
    VERSION = "0+unknown"


class BodyLimitMiddleware:
    """413 for request bodies over ``max_bytes`` (by Content-Length, or while streaming).

    The rest of an oversized body is read and dropped (up to ``drain_bytes``)
    before the 413 goes out: a client still sending would otherwise see its
    connection reset instead of the answer.
    """

    def __init__(self, app: ASGIApp, max_bytes: int, drain_bytes: int | None = None) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.drain_bytes = max(4 * max_bytes, 64 * 2**20) if drain_bytes is None else drain_bytes

    def _error(self) -> HTTPProblem:
        return HTTPProblem.of(
            LimitExceeded(
                "body", f"the request body exceeds the limit of {self.max_bytes} bytes", size=True
            )
        )

    async def _drain(self, receive: Receive, more: bool) -> bool:
        """Read and drop the rest of the body; False if the client left or sent too much."""
        read = 0
        while more:
            message = await receive()
            if message["type"] != "http.request":
                return False
            read += len(message.get("body", b""))
            more = bool(message.get("more_body", False))
            if read > self.drain_bytes:
                return False
        return True

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = dict(scope.get("headers") or ()).get(b"content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_bytes):
            exc = (
                self._error()
                if length.isdigit()
                else HTTPProblem(400, "bad_request", "invalid Content-Length")
            )
            drained = (
                length.isdigit()
                and int(length) <= self.drain_bytes
                and await self._drain(receive, True)
            )
            body = ErrorBody(
                code=exc.code,
                message=exc.message,
                details=[ErrorDetail(field=f, reason=r) for f, r in exc.details],
            )
            headers = None if drained else {"Connection": "close"}
            await JSONResponse(
                body.model_dump(mode="json"), status_code=exc.status, headers=headers
            )(scope, receive, send)
            return
        seen = 0

        async def limited() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    await self._drain(receive, bool(message.get("more_body", False)))
                    raise self._error()
            return message

        await self.app(scope, limited, send)


def _key_hashes(settings: Settings) -> set[str]:
    return {hash_key(k.get_secret_value()) for k in settings.api_keys} | set(
        settings.api_key_hashes
    )


@contextlib.asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings: Settings = app.state.settings
    metrics: Metrics = app.state.metrics
    db = StoreThread()
    shared = await db(open_store, settings.db)
    leases = LeaseKeeper(
        shared, db, settings.replica_id or None, settings.lease_s, settings.heartbeat_s
    )
    store = ReplicaStore(
        shared,
        leases,
        max_active=settings.max_jobs_per_key,
        max_total=settings.max_cluster_jobs or None,
        single_writer=not is_postgres_url(settings.db),
    )
    app.state.leases = leases
    await db(store.set_api_key_hashes, _key_hashes(settings))
    app.state.key_hashes = frozenset(store.api_key_hashes())
    app.state.store = store
    backend = load_backend(settings)
    # A Ray this process starts now is ours to stop, with every process it starts;
    # one it joined (an address, or a Ray already connected: tests) is not.
    embedded_ray = (
        settings.sampler == "ray" and not settings.ray_address and not embedded_ray_running()
    )
    app.state.backend = backend
    app.state.backend_error = None
    metrics.pool_size.set_function(lambda: backend.size if backend.ready else 0)
    metrics.pool_ready.set_function(lambda: 1.0 if backend.ready else 0.0)
    shapes = ShapeService(store, settings, metrics, db)
    jobs = JobManager(settings, store, shapes, backend, metrics, db)
    metrics.active_jobs.labels("replica").set_function(lambda: len(jobs.live))
    app.state.shapes = shapes
    app.state.jobs = jobs
    app.state.reads = JobReads(jobs, store, db)
    app.state.db = db
    loop = asyncio.get_running_loop()
    # A fenced write refused on the store thread: stop that job on the loop.
    store.on_lost = lambda job_id: loop.call_soon_threadsafe(jobs.abandon, job_id)
    resumed = await jobs.start()
    if resumed:
        log.info("resuming %d job(s) from the store", resumed)

    async def lost(job_id: str) -> None:
        jobs.abandon(job_id)

    async def claimed(row: JobRow) -> None:
        jobs.resume(row)

    def room() -> int:
        return settings.max_running_jobs + settings.max_queued_jobs - len(jobs.live)

    leases.start(lost, claimed, room, lambda: set(jobs.live))

    async def bring_up() -> None:
        try:
            await backend.start()
        except Exception as exc:  # /readyz reports it; jobs stay queued
            log.exception("the %s sampler did not start", backend.name)
            app.state.backend_error = f"{type(exc).__name__}: {exc}"
            return
        jobs.backend_ready()

    up = asyncio.create_task(bring_up(), name="sampler start")
    # A local sampler is up at once; a Ray pool keeps starting while /readyz says 503.
    await asyncio.wait({up}, timeout=1.0)
    try:
        yield
    finally:
        app.state.draining = True
        up.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await up
        await leases.stop_beating()  # claim nothing more
        await jobs.close()  # checkpoints, fenced
        handed = await leases.close()  # another replica may take them over at once
        if handed:
            log.info("handed %d job lease(s) back", handed)
        try:
            await backend.close()
        except Exception:  # shutting down either way; say what did not close
            log.exception("the %s sampler did not close cleanly", backend.name)
        if embedded_ray:  # also after a failed start: its half-started processes
            await asyncio.to_thread(stop_embedded_ray)
        db.close()
        store.close()


def create_app(settings: Settings | None = None) -> FastAPI:
    """The API v1 app; ``settings`` default to the environment (``GRASPBANDIT_*``)."""
    settings = Settings() if settings is None else settings
    app = FastAPI(
        title="graspbandit",
        version=VERSION,
        summary="Grasp planning under shape uncertainty: GPIS, Ferrari–Canny quality, "
        "best-arm bandits",
        description="API v1. Errors are JSON `ErrorBody` objects naming the field and the "
        "reason. With API keys configured every `/v1` call needs "
        "`Authorization: Bearer <key>`. See docs/api.md.",
        lifespan=lifespan,
        docs_url=None,  # /docs and /redoc come from packaged assets (service/ui)
        redoc_url=None,
        generate_unique_id_function=operation_id,
    )
    app.state.settings = settings
    app.state.draining = False
    metrics = Metrics()
    app.state.metrics = metrics
    # /metrics counts the stored jobs on the store's thread before each render.
    metrics.watch_store(lambda: getattr(app.state, "job_counts", {}))
    metrics.active_jobs.labels("cluster").set_function(
        lambda: sum(getattr(app.state, "job_counts", {}).get(s, 0) for s in ACTIVE_STATUSES)
    )
    metrics.active_jobs_limit.labels("replica").set(
        settings.max_running_jobs + settings.max_queued_jobs
    )
    metrics.active_jobs_limit.labels("cluster").set(settings.max_cluster_jobs)
    install_handlers(app)
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    app.add_middleware(MetricsMiddleware, metrics=metrics)
    for module in (routes.shapes, routes.jobs, routes.plan, routes.health):
        app.include_router(module.router)
    install_ui(app)
    return app


def run_server(
    settings: Settings | None = None,
    host: str = "127.0.0.1",
    port: int = 8000,
    **uvicorn_options: Any,
) -> None:
    """Serve the app with uvicorn (blocks until stopped).

    Raises
    ------
    ValueError
        ``host`` is not a loopback address and no API key is configured.
    """
    import uvicorn

    settings = Settings() if settings is None else settings
    check_bind(settings, host)
    options: dict[str, Any] = {
        "timeout_graceful_shutdown": settings.shutdown_grace_s,
        "log_level": "info",
    }
    options.update(uvicorn_options)
    app = create_app(settings)
    config = uvicorn.Config(app, host=host, port=port, **options)
    _draining_server(config, app, settings.drain_s).run()


def _draining_server_class() -> type:
    import uvicorn

    class DrainingServer(uvicorn.Server):
        """uvicorn's server, with a drain: on the first SIGTERM/SIGINT ``/readyz`` answers
        503 "draining" for ``drain_s`` seconds while requests are still served (a load
        balancer stops routing here), then the graceful shutdown starts. A second
        signal starts it at once."""

        def __init__(self, config: Any, app: FastAPI, drain_s: float) -> None:
            super().__init__(config)
            self.app_state = app.state
            self.drain_s = drain_s
            self._drain_timer: threading.Timer | None = None

        def handle_exit(self, sig: int, frame: Any) -> None:
            self.app_state.draining = True
            if self.drain_s > 0 and self._drain_timer is None and not self.should_exit:
                log.info("draining for %.1f s before shutting down", self.drain_s)
                self._captured_signals.append(sig)
                self._drain_timer = threading.Timer(self.drain_s, self._end_drain)
                self._drain_timer.daemon = True
                self._drain_timer.start()
                return
            super().handle_exit(sig, frame)

        def _end_drain(self) -> None:
            self.should_exit = True

    return DrainingServer


def _draining_server(config: Any, app: FastAPI, drain_s: float) -> Any:
    return _draining_server_class()(config, app, drain_s)
