"""``POST /v1/plan``: the robot's one call."""

from __future__ import annotations

import time

from fastapi import APIRouter, Request

from graspbandit.api import ErrorBody, JobCreate, JobOut
from graspbandit.service.errors import ERROR_RESPONSES
from graspbandit.service.routes.deps import CallerDep, IdempotencyKey, JobsDep, ReadsDep

router = APIRouter(prefix="/v1", tags=["plan"], responses=ERROR_RESPONSES)


@router.post(
    "/plan",
    response_model=JobOut,
    summary="Plan a grasp: submit and wait",
    responses={
        409: {"model": ErrorBody, "description": "Idempotency-Key reused with another body"},
        429: {"model": ErrorBody, "description": "too many jobs for this key"},
        503: {"model": ErrorBody, "description": "server saturated"},
    },
)
async def plan(
    request: Request,
    body: JobCreate,
    caller: CallerDep,
    jobs: JobsDep,
    reads: ReadsDep,
    idempotency_key: IdempotencyKey,
) -> JobOut:
    """The same body as ``POST /v1/jobs``; blocks until the job stops (its
    deadline, budget or confidence target) and returns the final result.

    The robot's normal call: the observations inline (identical ones reuse the
    cached fit), and ``deadline_s`` counting from the request's arrival, the
    fit and the arms' set-up included."""
    arrived = getattr(request.state, "arrived", None) or time.monotonic()  # MetricsMiddleware
    row = await jobs.submit(caller.owner, body, idempotency_key, arrived=arrived)
    await jobs.wait(row.id)
    return await reads.job_out(row.id, caller.owner)
