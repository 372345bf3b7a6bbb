"""``/v1/shapes``: fit observations into a GPIS, read it back, draw it."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import APIRouter, Path, Query, Response
from pydantic import TypeAdapter
from pydantic import ValidationError as PydanticValidationError

from graspbandit.api import GraspIn, ShapeCreate, ShapeOut
from graspbandit.service.errors import ERROR_RESPONSES, HTTPProblem, format_loc
from graspbandit.service.routes.deps import CallerDep, ReadsDep, SettingsDep, ShapesDep

router = APIRouter(prefix="/v1/shapes", tags=["shapes"], responses=ERROR_RESPONSES)

ShapeId = Annotated[str, Path(min_length=1, max_length=128, description="a shape id")]
_GRASPS = TypeAdapter(list[GraspIn])
MAX_DRAWN_GRASPS = 50


@router.post(
    "",
    status_code=201,
    response_model=ShapeOut,
    responses={
        200: {
            "model": ShapeOut,
            "description": "identical observations were fitted before: the cached fit",
        }
    },
    summary="Fit observations (or find the identical fit)",
)
async def create_shape(
    body: ShapeCreate, response: Response, caller: CallerDep, shapes: ShapesDep
) -> ShapeOut:
    """Fit the GPIS to ``observations``; ``gp`` parameters left out are fitted.

    Returns the full fitted ``gp`` (it rebuilds the same posterior), the
    expected centre of mass and the torque scale. Identical observations and
    ``gp`` return the cached fit (status 200, ``cached: true``).
    """
    row, cached = await shapes.ensure(caller.owner, body)
    if cached:
        response.status_code = 200
    response.headers["Location"] = f"/v1/shapes/{row.id}"
    return shapes.to_out(row, cached)


@router.get("/{shape_id}", response_model=ShapeOut, summary="A fitted shape")
async def get_shape(shape_id: ShapeId, caller: CallerDep, shapes: ShapesDep) -> ShapeOut:
    return shapes.to_out(await shapes.get(shape_id, caller.owner), cached=True)


@router.get(
    "/{shape_id}/image.png",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}, "description": "the GPIS picture"}},
    summary="The GPIS picture (paper Figs. 5 and 7)",
)
async def shape_image(
    shape_id: ShapeId,
    caller: CallerDep,
    shapes: ShapesDep,
    reads: ReadsDep,
    settings: SettingsDep,
    job: Annotated[
        str | None, Query(max_length=128, description="draw this job's top grasps")
    ] = None,
    top: Annotated[int, Query(ge=1, le=20, description="how many of the job's top")] = 5,
    grasps: Annotated[
        str | None,
        Query(
            max_length=65536,
            description="JSON list of grasp plans to draw, "
            'e.g. [{"lines": [[[ax, ay], [bx, by]], ...]}]',
        ),
    ] = None,
    samples: Annotated[int, Query(ge=0, le=32, description="sampled outlines")] = 12,
) -> Response:
    """The posterior mean surface and its zero level set, a spread of sampled
    outlines, the unobserved cells, the centre of mass and optional grasps
    (the first drawn as the recommendation)."""
    await shapes.get(shape_id, caller.owner)
    plans: list[np.ndarray] = []
    labels: list[str] = []
    if job is not None:
        out = await reads.job_out(job, caller.owner)
        if out.shape_id != shape_id:
            raise HTTPProblem(
                422,
                "invalid_request",
                f"job {job} is not on shape {shape_id}",
                [("query.job", "belongs to another shape")],
            )
        for arm in out.top[:top]:
            if arm.lines is not None:
                plans.append(np.asarray(arm.lines, dtype=float))
                labels.append(f"#{arm.index}")
    if grasps is not None:
        try:
            extra = _GRASPS.validate_json(grasps)
        except PydanticValidationError as exc:
            err = exc.errors()[0]
            loc = format_loc(("query", "grasps", *err["loc"]))
            raise HTTPProblem(
                422, "invalid_request", f"{loc}: {err['msg']}", [(loc, err["msg"])]
            ) from None
        if len(extra) > MAX_DRAWN_GRASPS:
            raise HTTPProblem.limit(
                422, "query.grasps", f"at most {MAX_DRAWN_GRASPS} grasps are drawn"
            )
        for i, g in enumerate(extra):
            plans.append(np.asarray(g.lines, dtype=float))
            labels.append(str(i))
    png, drawn = await shapes.render(shape_id, plans, labels, samples)
    return Response(
        png,
        media_type="image/png",
        headers={"X-Shape-Samples": str(drawn), "Cache-Control": "private, max-age=60"},
    )
