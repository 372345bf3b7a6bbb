"""``/healthz``, ``/readyz``, ``/metrics`` and ``/v1/info``."""

from __future__ import annotations

import logging

from fastapi import APIRouter, Depends, Request, Response
from fastapi.responses import JSONResponse

from graspbandit.api import HealthOut, ReadyOut, ServerInfo
from graspbandit.service.auth import require_metrics_access
from graspbandit.service.errors import ERROR_RESPONSES
from graspbandit.service.metrics import CONTENT_TYPE_LATEST
from graspbandit.service.policies import DEFAULT_POLICY, policy_names
from graspbandit.service.routes.deps import CallerDep, SettingsDep

router = APIRouter(tags=["health"])

log = logging.getLogger(__name__)


@router.get("/healthz", response_model=HealthOut, summary="The process is up")
async def healthz() -> HealthOut:
    return HealthOut()


@router.get(
    "/readyz",
    response_model=ReadyOut,
    summary="The sampler takes jobs",
    responses={503: {"model": ReadyOut, "description": "not ready yet"}},
)
async def readyz(request: Request) -> Response:
    backend = getattr(request.app.state, "backend", None)
    error = getattr(request.app.state, "backend_error", None)
    draining = getattr(request.app.state, "draining", False)
    ready = backend is not None and backend.ready and error is None and not draining
    detail = "draining" if draining else error if error else None if ready else "sampler starting"
    out = ReadyOut(
        ready=ready,
        sampler=request.app.state.settings.sampler,
        pool_size=backend.size if backend is not None and ready else 0,
        detail=detail,
    )
    return JSONResponse(out.model_dump(mode="json"), status_code=200 if ready else 503)


@router.get(
    "/metrics",
    response_class=Response,
    dependencies=[Depends(require_metrics_access)],
    responses={
        200: {"content": {CONTENT_TYPE_LATEST: {}}, "description": "Prometheus exposition"},
        **ERROR_RESPONSES,
    },
    summary="Prometheus metrics",
)
async def metrics(request: Request) -> Response:
    state = request.app.state
    store, db = getattr(state, "store", None), getattr(state, "db", None)
    if store is not None and db is not None:  # counted on the store's thread, not here
        try:
            state.job_counts = await db(store.count_jobs_by_status)
        except Exception as exc:  # a closed store must not break the scrape
            log.warning("could not count the stored jobs for /metrics: %s", exc)
            state.job_counts = {}
    return Response(state.metrics.render(), media_type=CONTENT_TYPE_LATEST)


@router.get(
    "/v1/info",
    response_model=ServerInfo,
    responses=ERROR_RESPONSES,
    summary="Policies, defaults and limits of this server",
)
async def info(_: CallerDep, settings: SettingsDep) -> ServerInfo:
    from graspbandit.service.app import VERSION

    return ServerInfo(
        version=VERSION,
        policies=policy_names(),
        default_policy=settings.default_policy or DEFAULT_POLICY,
        confidence_policy=settings.confidence_policy,
        sampler=settings.sampler,
        auth=settings.auth_enabled,
        limits=settings.limits(),
    )
