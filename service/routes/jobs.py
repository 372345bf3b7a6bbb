"""``/v1/jobs``: submit, read (anytime), stream, cancel and list jobs."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Response
from fastapi.sse import EventSourceResponse, ServerSentEvent

from graspbandit.api import ArmsOut, ErrorBody, JobCreate, JobList, JobOut, JobStatus
from graspbandit.service.errors import ERROR_RESPONSES, HTTPProblem
from graspbandit.service.routes.deps import (
    CallerDep,
    IdempotencyKey,
    JobsDep,
    ReadsDep,
    SettingsDep,
)

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], responses=ERROR_RESPONSES)

JobId = Annotated[str, Path(min_length=1, max_length=128, description="a job id")]


async def _own_job(job_id: JobId, caller: CallerDep, reads: ReadsDep) -> str:
    """404 before a stream starts for a job that does not exist or is another key's."""
    await reads.row(job_id, caller.owner)
    return job_id


@router.post(
    "",
    status_code=202,
    response_model=JobOut,
    summary="Submit a job",
    responses={
        409: {"model": ErrorBody, "description": "Idempotency-Key reused with another body"},
        429: {"model": ErrorBody, "description": "too many jobs for this key"},
        503: {"model": ErrorBody, "description": "server saturated"},
    },
)
async def submit_job(
    body: JobCreate,
    response: Response,
    caller: CallerDep,
    jobs: JobsDep,
    reads: ReadsDep,
    idempotency_key: IdempotencyKey,
) -> JobOut:
    """Returns the job (``queued``) at once; poll it, stream its events or wait
    with ``POST /v1/plan``. With an ``Idempotency-Key`` a retried submit returns
    the job the first one made."""
    row = await jobs.submit(caller.owner, body, idempotency_key)
    response.headers["Location"] = f"/v1/jobs/{row.id}"
    return await reads.job_out(row.id, caller.owner)


@router.get("", response_model=JobList, summary="The caller's jobs, newest first")
async def list_jobs(
    caller: CallerDep,
    reads: ReadsDep,
    settings: SettingsDep,
    limit: Annotated[int, Query(ge=1, le=1000)] = 20,
    cursor: Annotated[
        str | None, Query(max_length=32, description="next_cursor of the previous page")
    ] = None,
    status: JobStatus | None = None,
) -> JobList:
    if limit > settings.max_page_size:
        raise HTTPProblem.limit(422, "query.limit", f"at most {settings.max_page_size} per page")
    items, nxt = await reads.list(caller.owner, limit=limit, cursor=cursor, status=status)
    return JobList(items=items, next_cursor=nxt)


@router.get("/{job_id}", response_model=JobOut, summary="The anytime result of a job")
async def get_job(job_id: JobId, caller: CallerDep, reads: ReadsDep) -> JobOut:
    return await reads.job_out(job_id, caller.owner)


@router.get("/{job_id}/arms", response_model=ArmsOut, summary="Every arm's statistics")
async def get_arms(
    job_id: JobId,
    caller: CallerDep,
    reads: ReadsDep,
    lines: Annotated[bool, Query(description="include each grasp plan's lines")] = False,
) -> ArmsOut:
    return await reads.arms(job_id, caller.owner, include_lines=lines)


@router.get(
    "/{job_id}/events",
    response_class=EventSourceResponse,
    summary="Server-sent anytime snapshots until the job ends",
    responses={
        200: {
            "description": "`event: snapshot` with a JobOut while the job "
            "runs, then one `event: end` with the final one"
        }
    },
)
async def job_events(
    job_id: Annotated[str, Depends(_own_job)], caller: CallerDep, reads: ReadsDep
) -> AsyncIterator[ServerSentEvent]:
    async for kind, out in reads.events(job_id, caller.owner):
        yield ServerSentEvent(data=out, event=kind, id=str(out.samples))


@router.delete("/{job_id}", response_model=JobOut, summary="Cancel a job")
async def cancel_job(job_id: JobId, caller: CallerDep, jobs: JobsDep, reads: ReadsDep) -> JobOut:
    """Stops the job (``cancelled``, its anytime answer kept); a job that has
    already stopped is returned unchanged."""
    await reads.row(job_id, caller.owner)
    await jobs.cancel(job_id, caller.owner)
    return await reads.job_out(job_id, caller.owner)
