"""Inputs: wire models, plain dicts, numpy arrays and the core's objects all build a request."""

from __future__ import annotations

import json

import httpx
import numpy as np
import pydantic
import pytest
from client_fakes import Script, job_json

from graspbandit.client import (
    Client,
    GenerateSpec,
    GraspIn,
    GridObservationsIn,
    JobCreate,
    ShapeCreate,
    ShapeOut,
    ShapeRef,
    build_job,
    build_shape,
)

SDF = np.array([[0.1, 0.1, 0.1], [0.1, -0.1, 0.1], [0.1, 0.1, 0.1]])


def test_build_shape_from_numpy_dict_model_and_duck_typed_core_object() -> None:
    from_dict = build_shape({"sdf": SDF, "origin": np.zeros(2), "resolution": np.float64(0.1)})
    model = GridObservationsIn(sdf=SDF.tolist(), origin=(0, 0), resolution=0.1)
    assert from_dict == build_shape(model) == build_shape(ShapeCreate(observations=model))

    class CoreObservations:  # what graspbandit.workers' GridObservations offers
        def to_dict(self) -> dict:
            return {
                "kind": "grid",
                "sdf": SDF.tolist(),
                "origin": [0.0, 0.0],
                "resolution": 0.1,
                "observed": np.ones((3, 3), bool).tolist(),
                "noise": np.zeros((3, 3)).tolist(),
            }

    assert build_shape(CoreObservations()).observations.sdf == SDF.tolist()
    with_gp = build_shape(model, gp={"lengthscale": 0.2})
    assert with_gp.gp is not None and with_gp.gp.lengthscale == 0.2


def test_build_shape_rejects_bad_input_naming_the_field() -> None:
    with pytest.raises(pydantic.ValidationError, match="sdf"):
        build_shape({"sdf": [[1.0, float("nan")], [1.0, 1.0]], "origin": [0, 0], "resolution": 0.1})


def test_build_job_shapes_grasps_and_generate() -> None:
    shape_out = ShapeOut(
        id="s1",
        gp={},
        center_of_mass=(0, 0),
        torque_scale=1.0,
        workspace={"origin": (0, 0), "resolution": 0.1, "size": (3, 3)},
        training_points=9,
        created_at=0.0,
    )
    plans = np.array([[[[0, 1], [0, 0.1]], [[0, -1], [0, -0.1]]]] * 3)  # (3, 2, 2, 2)
    for shape in ("s1", {"id": "s1"}, ShapeRef(id="s1"), shape_out):
        job = build_job(shape=shape, grasps=plans, budget={"samples": 100})
        assert job.shape == ShapeRef(id="s1")
        assert len(job.grasps) == 3 and isinstance(job.grasps[0], GraspIn)
        assert job.budget.samples == 100
    inline = build_job(shape={"sdf": SDF, "origin": [0, 0], "resolution": 0.1}, generate=5)
    assert isinstance(inline.shape, ShapeCreate) and inline.generate == GenerateSpec(count=5)
    listed = build_job(
        shape="s1", grasps=[plans[0], {"lines": plans[1]}, GraspIn(lines=plans[2].tolist())]
    )
    assert listed.num_grasps == 3


def test_keywords_override_the_base_job_and_swap_the_grasp_source() -> None:
    base = JobCreate(shape=ShapeRef(id="s1"), generate=GenerateSpec(count=5), seed=3)
    job = build_job(base, grasps=[[[[0, 1], [0, 0]], [[1, 0], [0, 0]]]], policy="lucb")
    assert job.generate is None and job.num_grasps == 1
    assert (job.seed, job.policy) == (3, "lucb")
    assert build_job(base) is base
    with pytest.raises(pydantic.ValidationError, match="exactly one"):
        build_job(shape="s1")


def test_submit_sends_json_without_nulls(client: Client, script: Script) -> None:
    script.add(httpx.Response(202, json=job_json(status="queued")))
    client.submit(shape="s1", generate=2, budget={"samples": 50})
    body = json.loads(script.requests[0].content)
    assert body["shape"] == {"id": "s1"} and body["generate"] == {"count": 2, "seed": 0}
    assert body["budget"] == {"samples": 50}
    assert "grasps" not in body and "confidence" not in body
    assert script.requests[0].headers["Content-Type"] == "application/json"


def test_base_url_must_be_absolute() -> None:
    with pytest.raises(ValueError, match="absolute"):
        Client("localhost:8000")


def test_shape_image_query_carries_the_job_and_grasps_as_json(
    client: Client, script: Script
) -> None:
    script.add(
        *[httpx.Response(200, content=b"\x89PNG...", headers={"Content-Type": "image/png"})] * 2
    )
    plans = np.array([[[[0, 1], [0, 0.1]], [[0, -1], [0, -0.1]]]])
    assert client.shape_image("s1", job=client.job("job-7"), top=3, grasps=plans) == b"\x89PNG..."
    params = script.requests[0].url.params
    assert params["job"] == "job-7" and params["top"] == "3" and "samples" not in params
    assert json.loads(params["grasps"]) == [{"lines": plans[0].tolist()}]
    client.shape_image("s1")
    assert not script.requests[1].url.params
