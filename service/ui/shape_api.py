"""``GET /v1/shapes`` and ``GET /v1/shapes/{id}/field``: what the pages draw a GPIS from.

The field is the picture's data as JSON (the PNG's ``workspace``, posterior
mean and standard deviation on every cell, which cells were observed, a few
sampled fields, the centre of mass), so a browser draws the same picture as
``image.png`` and keeps it live; the outlines are the zero level sets of these
grids. Sampled fields need the joint posterior over every cell (O(cells³)):
above ``max_image_cells`` none are sent, as for the PNG.
"""

from __future__ import annotations

import asyncio
import collections
from typing import Annotated

import numpy as np
from fastapi import APIRouter, Path, Query, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from graspbandit.api.models import ErrorBody, ShapeOut, WorkspaceIn
from graspbandit.service.errors import ERROR_RESPONSES
from graspbandit.service.routes.deps import CallerDep, SettingsDep, ShapesDep
from graspbandit.service.shapes import FittedShape
from graspbandit.workers.shape_sampling import field_distribution

__all__ = ["ShapeField", "ShapeList", "field_of", "router"]

router = APIRouter(prefix="/v1/shapes", tags=["shapes"], responses=ERROR_RESPONSES)

ShapeId = Annotated[str, Path(min_length=1, max_length=128, description="a shape id")]
MAX_SAMPLED_FIELDS = 16
_FIELD_CACHE_SIZE = 16


class ShapeList(BaseModel):
    """The caller's shapes, newest first."""

    model_config = ConfigDict(extra="ignore")
    items: list[ShapeOut]


class ShapeField(BaseModel):
    """The GPIS on its workspace grid; grids are ``size`` = [rows, cols], row = y."""

    model_config = ConfigDict(extra="ignore")
    shape_id: str
    workspace: WorkspaceIn
    mean: list[list[float]] = Field(description="posterior mean SDF per cell, metres")
    std: list[list[float]] = Field(description="posterior standard deviation per cell, metres")
    observed: list[list[bool]] | None = Field(
        description="grid observations: which cells carried a measurement (None: point form)"
    )
    samples: list[list[list[float]]] = Field(
        description="sampled SDF fields from the joint posterior (seed 0), each rows×cols"
    )
    center_of_mass: tuple[float, float]
    torque_scale: float


def _rounded(a: np.ndarray) -> list:
    # 1e-7 m is far below any cell; it halves the JSON.
    return np.round(a, 7).tolist()


def field_of(fitted: FittedShape, samples: int, max_cells: int) -> ShapeField:
    """The field of one fitted shape (deterministic: sampled with seed 0)."""
    gpis = fitted.gpis
    ws = gpis.workspace_
    rows, cols = ws.size
    mean, std = gpis.predict(ws.cell_centers(), return_std=True)
    drawn = samples if rows * cols <= max_cells else 0
    fields = (
        field_distribution(gpis).sample(drawn, np.random.default_rng(0))
        if drawn
        else np.zeros((0, rows, cols))
    )
    return ShapeField(
        shape_id=fitted.id,
        workspace=WorkspaceIn.model_validate(ws.to_dict()),
        mean=_rounded(mean.reshape(rows, cols)),
        std=_rounded(std.reshape(rows, cols)),
        observed=None if fitted.observed is None else fitted.observed.tolist(),
        samples=_rounded(fields),
        center_of_mass=(float(fitted.center_of_mass[0]), float(fitted.center_of_mass[1])),
        torque_scale=float(fitted.torque_scale),
    )


class _FieldCache:
    """The last few fields computed, by (shape id, samples): a shape never changes."""

    def __init__(self, size: int = _FIELD_CACHE_SIZE) -> None:
        self.size = size
        self._items: collections.OrderedDict[tuple[str, int], ShapeField] = (
            collections.OrderedDict()
        )

    def get(self, key: tuple[str, int]) -> ShapeField | None:
        hit = self._items.get(key)
        if hit is not None:
            self._items.move_to_end(key)
        return hit

    def put(self, key: tuple[str, int], value: ShapeField) -> None:
        self._items[key] = value
        while len(self._items) > self.size:
            self._items.popitem(last=False)


def _cache_for(request: Request) -> _FieldCache:
    state = request.app.state
    if not hasattr(state, "shape_fields"):
        state.shape_fields = _FieldCache()
    return state.shape_fields


def _shape_not_found(shape_id: str) -> JSONResponse:
    # The API's 404 body for a shape (as GET /v1/shapes/{id} answers), built here from the
    # wire model so this router does not depend on how the service raises it.
    body = ErrorBody(code="shape_not_found", message=f"no shape {shape_id!r}")
    return JSONResponse(body.model_dump(mode="json"), status_code=404)


@router.get("", response_model=ShapeList, summary="The caller's shapes, newest first")
async def list_shapes(
    caller: CallerDep,
    shapes: ShapesDep,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
) -> ShapeList:
    def read() -> list[ShapeOut]:  # one trip to the store thread
        rows = (
            shapes.store.get_shape(sid, caller.owner)
            for sid in shapes.store.list_shape_ids(caller.owner, limit)
        )
        return [shapes.to_out(row, cached=True) for row in rows if row is not None]

    return ShapeList(items=await shapes.db(read))


@router.get(
    "/{shape_id}/field",
    response_model=ShapeField,
    summary="The GPIS on its grid as JSON (what the web pages draw)",
)
async def shape_field(
    shape_id: ShapeId,
    request: Request,
    caller: CallerDep,
    shapes: ShapesDep,
    settings: SettingsDep,
    samples: Annotated[int, Query(ge=0, le=MAX_SAMPLED_FIELDS, description="sampled fields")] = 12,
) -> ShapeField | JSONResponse:
    if await shapes.db(shapes.store.get_shape, shape_id, caller.owner) is None:
        return _shape_not_found(shape_id)  # also another key's shape
    cache = _cache_for(request)
    hit = cache.get((shape_id, samples))
    if hit is not None:
        return hit
    fitted = await shapes.fitted(shape_id)
    out = await asyncio.to_thread(field_of, fitted, samples, settings.max_image_cells)
    cache.put((shape_id, samples), out)
    return out
