"""Input coercion: numpy arrays, dicts, ids and the core's objects into wire models."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pydantic

from graspbandit.api.models import (
    Budget,
    GenerateSpec,
    GPSpec,
    GraspIn,
    GridObservationsIn,
    JobCreate,
    PointObservationsIn,
    ShapeCreate,
    ShapeOut,
    ShapeRef,
)

__all__ = ["build_job", "build_shape", "image_params", "to_jsonable"]


def to_jsonable(value: Any) -> Any:
    """Turn numpy arrays and scalars, tuples and pydantic models into JSON types.

    Models are dumped without their ``None`` fields, so the server's defaults apply.
    """
    if isinstance(value, pydantic.BaseModel):
        return value.model_dump(mode="json", exclude_none=True)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if hasattr(value, "to_dict") and callable(value.to_dict):
        # The core's GridObservations/PointObservations (duck-typed: no import).
        return to_jsonable(value.to_dict())
    return value


def _observations(value: Any) -> GridObservationsIn | PointObservationsIn:
    if isinstance(value, GridObservationsIn | PointObservationsIn):
        return value
    return ShapeCreate.model_validate({"observations": to_jsonable(value)}).observations


def build_shape(observations: Any, gp: GPSpec | Mapping[str, Any] | None = None) -> ShapeCreate:
    """A :class:`ShapeCreate` from a wire model, a dict (numpy arrays allowed) or the
    core's observation objects; a :class:`ShapeCreate` passes through (``gp`` overrides)."""
    if isinstance(observations, ShapeCreate):
        if gp is None:
            return observations
        return ShapeCreate(
            observations=observations.observations, gp=GPSpec.model_validate(to_jsonable(gp))
        )
    if isinstance(observations, Mapping) and "observations" in observations:
        data = to_jsonable(observations)
        if gp is not None:
            data["gp"] = to_jsonable(gp)
        return ShapeCreate.model_validate(data)
    return ShapeCreate(
        observations=_observations(observations),
        gp=None if gp is None else GPSpec.model_validate(to_jsonable(gp)),
    )


def _shape_field(value: Any) -> ShapeRef | ShapeCreate:
    if isinstance(value, ShapeRef | ShapeCreate):
        return value
    if isinstance(value, str):
        return ShapeRef(id=value)
    if isinstance(value, ShapeOut):
        return ShapeRef(id=value.id)
    if isinstance(value, Mapping) and set(value) == {"id"}:
        return ShapeRef(id=value["id"])
    return build_shape(value)


def _grasps_field(value: Any) -> list[GraspIn]:
    if isinstance(value, np.ndarray):
        value = list(value)
    out = []
    for g in value:
        if isinstance(g, GraspIn):
            out.append(g)
        elif isinstance(g, Mapping):
            out.append(GraspIn.model_validate(to_jsonable(g)))
        else:
            out.append(GraspIn(lines=to_jsonable(g)))
    return out


def build_job(job: JobCreate | Mapping[str, Any] | None = None, **fields: Any) -> JobCreate:
    """A :class:`JobCreate` from a model or a dict, with keyword fields overriding.

    ``shape`` may be a shape id, a :class:`ShapeOut`/:class:`ShapeRef`, a
    :class:`ShapeCreate`, observations (model, dict or the core's object);
    ``grasps`` a list of :class:`GraspIn`, of ``(m, 2, 2)`` arrays or one
    ``(n, m, 2, 2)`` array; ``generate`` a :class:`GenerateSpec`, a dict or a
    count. Giving ``grasps`` drops the base job's ``generate`` and vice versa.
    Keyword fields that are ``None`` are ignored.

    Raises
    ------
    pydantic.ValidationError
        The job is invalid (the error names the field).
    """
    fields = {k: v for k, v in fields.items() if v is not None}
    if isinstance(job, JobCreate) and not fields:
        return job
    if job is None:
        data: dict[str, Any] = {}
    elif isinstance(job, JobCreate):
        data = dict(job)
        data = {k: v for k, v in data.items() if k in job.model_fields_set}
    else:
        data = dict(job)
    if "grasps" in fields:
        data.pop("generate", None)
    if "generate" in fields:
        data.pop("grasps", None)
    data.update(fields)
    if data.get("shape") is not None:
        data["shape"] = _shape_field(data["shape"])
    if data.get("grasps") is not None:
        data["grasps"] = _grasps_field(data["grasps"])
    generate = data.get("generate")
    if isinstance(generate, int) and not isinstance(generate, bool):
        data["generate"] = GenerateSpec(count=generate)
    if isinstance(data.get("budget"), Mapping):
        data["budget"] = Budget.model_validate(to_jsonable(data["budget"]))
    return JobCreate.model_validate(
        {k: v if isinstance(v, pydantic.BaseModel) else to_jsonable(v) for k, v in data.items()}
    )


def image_params(
    job: Any, top: int | None, grasps: Sequence[Any] | None, samples: int | None
) -> dict[str, Any]:
    """Query parameters of ``GET /v1/shapes/{id}/image.png``."""
    params: dict[str, Any] = {"top": top, "samples": samples}
    if job is not None:
        params["job"] = job if isinstance(job, str) else job.id
    if grasps is not None:
        plans = [g.model_dump(mode="json") for g in _grasps_field(grasps)]
        params["grasps"] = json.dumps(plans, separators=(",", ":"))
    return params
