"""Dependencies shared by the routers: the app's services and the caller."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header, Request

from graspbandit.service.auth import Caller, require_caller
from graspbandit.service.errors import HTTPProblem
from graspbandit.service.jobs import JobManager
from graspbandit.service.reads import JobReads
from graspbandit.service.settings import Settings
from graspbandit.service.shapes import ShapeService

__all__ = ["CallerDep", "IdempotencyKey", "JobsDep", "ReadsDep", "SettingsDep", "ShapesDep"]


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_jobs(request: Request) -> JobManager:
    return request.app.state.jobs


def get_reads(request: Request) -> JobReads:
    return request.app.state.reads


def get_shapes(request: Request) -> ShapeService:
    return request.app.state.shapes


def idempotency_key(
    key: Annotated[
        str | None,
        Header(
            alias="Idempotency-Key",
            description="makes a retried submit return the job the first one made",
        ),
    ] = None,
) -> str | None:
    if key is None:
        return None
    key = key.strip()
    if not 1 <= len(key) <= 255 or not key.isprintable():
        raise HTTPProblem(
            422,
            "invalid_request",
            "Idempotency-Key: 1 to 255 printable characters",
            [("header.Idempotency-Key", "1 to 255 printable characters")],
        )
    return key


SettingsDep = Annotated[Settings, Depends(get_settings)]
JobsDep = Annotated[JobManager, Depends(get_jobs)]
ReadsDep = Annotated[JobReads, Depends(get_reads)]
ShapesDep = Annotated[ShapeService, Depends(get_shapes)]
CallerDep = Annotated[Caller, Depends(require_caller)]
IdempotencyKey = Annotated[str | None, Depends(idempotency_key)]
