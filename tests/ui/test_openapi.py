"""The OpenAPI document: valid, short stable operation ids, and a client generated from it
by a third-party generator (openapi-python-client) completes a plan on a real server."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from openapi_spec_validator import validate
from ui_helpers import KEY, Served, disk

from graspbandit.client import Client
from graspbandit.service.app import create_app
from graspbandit.service.settings import Settings

OPERATION_IDS = {
    ("post", "/v1/plan"): "plan",
    ("post", "/v1/jobs"): "submit_job",
    ("get", "/v1/jobs"): "list_jobs",
    ("get", "/v1/jobs/{job_id}"): "get_job",
    ("delete", "/v1/jobs/{job_id}"): "cancel_job",
    ("get", "/v1/jobs/{job_id}/arms"): "get_arms",
    ("get", "/v1/jobs/{job_id}/events"): "job_events",
    ("post", "/v1/shapes"): "create_shape",
    ("get", "/v1/shapes"): "list_shapes",
    ("get", "/v1/shapes/{shape_id}"): "get_shape",
    ("get", "/v1/shapes/{shape_id}/image.png"): "shape_image",
    ("get", "/v1/shapes/{shape_id}/field"): "shape_field",
    ("get", "/v1/info"): "info",
    ("get", "/healthz"): "healthz",
    ("get", "/readyz"): "readyz",
    ("get", "/metrics"): "metrics",
}


@pytest.fixture(scope="module")
def document() -> dict:
    app = create_app(Settings(db=":memory:", sampler="local", api_keys=[]))
    return app.openapi()


def _walk(value: object) -> list[str]:
    """Every key anywhere in a JSON value."""
    if isinstance(value, dict):
        return [k for k in value] + [k for v in value.values() for k in _walk(v)]
    if isinstance(value, list):
        return [k for v in value for k in _walk(v)]
    return []


def test_the_document_is_valid_openapi_3_1(document: dict) -> None:
    assert document["openapi"].startswith("3.1.")
    validate(document)  # raises on an invalid document (itemSchema made it so)
    assert "itemSchema" not in _walk(document)
    stream = document["paths"]["/v1/jobs/{job_id}/events"]["get"]["responses"]["200"]
    media = stream["content"]["text/event-stream"]
    assert media["schema"]["type"] == "string" and "properties" in media["x-item-schema"]


def test_operation_ids_are_short_and_stable(document: dict) -> None:
    ids = {
        (method, path): op["operationId"]
        for path, item in document["paths"].items()
        for method, op in item.items()
    }
    assert ids == OPERATION_IDS


def test_served_document_is_the_same(document: dict, keyed_server: Served) -> None:
    served = httpx.get(keyed_server.url + "/openapi.json").json()
    assert served["paths"].keys() == document["paths"].keys()
    validate(served)


@pytest.mark.slow
def test_a_generated_client_completes_a_plan(
    keyed_server: Served, tmp_path: Path, document: dict
) -> None:
    spec = tmp_path / "openapi.json"
    spec.write_text(json.dumps(httpx.get(keyed_server.url + "/openapi.json").json()))
    config = tmp_path / "config.yaml"
    # The generator reads bodies of unknown binary types once told they are bytes.
    config.write_text(
        "post_hooks: []\nproject_name_override: gb_generated\npackage_name_override: gb_generated\n"
        "content_type_overrides:\n  image/png: application/octet-stream\n"
    )
    exe = Path(sys.executable).with_name("openapi-python-client")
    run = subprocess.run(
        [
            *(str(exe), "generate", "--path", str(spec)),
            *("--output-path", str(tmp_path / "gb_generated")),
            *("--config", str(config), "--meta", "none"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert "warning" not in (run.stdout + run.stderr).lower(), run.stdout + run.stderr

    sys.path.insert(0, str(tmp_path))
    try:
        gen = importlib.import_module("gb_generated")
        create_shape = importlib.import_module("gb_generated.api.shapes.create_shape")
        plan = importlib.import_module("gb_generated.api.plan.plan")
        image = importlib.import_module("gb_generated.api.shapes.shape_image")
        models = importlib.import_module("gb_generated.models")
    finally:
        sys.path.remove(str(tmp_path))

    shape_body = disk(6.5)
    body = {
        "observations": shape_body["observations"].model_dump(mode="json"),
        "gp": shape_body["gp"],
    }
    with gen.AuthenticatedClient(base_url=keyed_server.url, token=KEY, timeout=120.0) as client:
        shape = create_shape.sync(client=client, body=models.ShapeCreate.from_dict(body))
        assert isinstance(shape, models.ShapeOut), shape
        job = models.JobCreate.from_dict(
            {
                "shape": {"id": shape.id},
                "generate": {"count": 8, "seed": 0},
                "budget": {"samples": 400},
            }
        )
        out = plan.sync(client=client, body=job)
        png = image.sync_detailed(shape.id, client=client, samples=0)
    assert isinstance(out, models.JobOut), out
    assert out.status.value == "done" and out.samples <= 400
    with Client(keyed_server.url, api_key=KEY) as ours:
        same = ours.get_job(out.id)
    assert out.best.index == same.best.index and out.best.mean == same.best.mean
    assert out.shape_id == shape.id
    assert png.status_code == 200 and png.content.startswith(b"\x89PNG")
