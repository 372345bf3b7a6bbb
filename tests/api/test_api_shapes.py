"""POST/GET /v1/shapes and the GPIS picture."""

from __future__ import annotations

import json
import math

import httpx
import pytest
from api_helpers import fitted_gp, grid_observations, serve, settings, shape_body


async def test_fit_reports_the_full_model(api: httpx.AsyncClient) -> None:
    r = await api.post("/v1/shapes", json=shape_body(fit=True))
    assert r.status_code == 201, r.text
    shape = r.json()
    gp = shape["gp"]
    assert gp["mean"]["kind"] == "radial"
    assert len(gp["mean"]["center"]) == 2 and gp["mean"]["radius"] > 0
    assert gp["variance"] > 0 and gp["lengthscale"] > 0 and gp["noise_floor"] >= 0
    assert len(shape["center_of_mass"]) == 2 and shape["torque_scale"] > 0
    assert shape["workspace"]["size"] == [12, 12]
    assert shape["cached"] is False
    assert r.headers["location"] == f"/v1/shapes/{shape['id']}"


async def test_identical_observations_return_the_cached_fit(api: httpx.AsyncClient) -> None:
    body = shape_body(fit=True)
    first = (await api.post("/v1/shapes", json=body)).json()
    r = await api.post("/v1/shapes", json=body)
    assert r.status_code == 200
    again = r.json()
    assert again["id"] == first["id"] and again["cached"] is True
    assert again["gp"] == first["gp"]
    metrics = (await api.get("/metrics")).text
    assert 'graspbandit_shape_cache_total{result="miss"} 1.0' in metrics
    assert 'graspbandit_shape_cache_total{result="hit"} 1.0' in metrics
    other = shape_body(fit=True, seed=1)
    assert (await api.post("/v1/shapes", json=other)).json()["id"] != first["id"]


async def test_given_parameters_are_kept(api: httpx.AsyncClient) -> None:
    gp = fitted_gp()
    shape = (await api.post("/v1/shapes", json=shape_body())).json()
    assert shape["gp"]["variance"] == gp["variance"]
    assert shape["gp"]["lengthscale"] == gp["lengthscale"]
    assert shape["gp"]["mean"]["center"] == gp["mean"]["center"]


async def test_point_observations(api: httpx.AsyncClient) -> None:
    pts, vals = [], []
    for i in range(24):
        t = 2 * math.pi * i / 24
        for r, v in ((0.06, 0.0), (0.09, 0.03), (0.03, -0.03)):
            pts.append([0.15 + r * math.cos(t), 0.15 + r * math.sin(t)])
            vals.append(v)
    body = {
        "observations": {
            "kind": "points",
            "points": pts,
            "values": vals,
            "noise": 1e-6,
            "workspace": {"origin": [0, 0], "resolution": 0.025, "size": [13, 13]},
        },
        "gp": {"mean": {"kind": "zero"}, "variance": 0.01, "lengthscale": 0.05, "noise_floor": 0.0},
    }
    r = await api.post("/v1/shapes", json=body)
    assert r.status_code == 201, r.text
    com = r.json()["center_of_mass"]
    assert abs(com[0] - 0.15) < 0.01 and abs(com[1] - 0.15) < 0.01


async def test_get_shape_and_unknown_id(api: httpx.AsyncClient, shape: dict) -> None:
    r = await api.get(f"/v1/shapes/{shape['id']}")
    assert r.status_code == 200 and r.json()["id"] == shape["id"]
    r = await api.get("/v1/shapes/shp_nope")
    assert r.status_code == 404
    assert r.json()["code"] == "shape_not_found"


async def test_picture_with_grasps(api: httpx.AsyncClient, shape: dict) -> None:
    grasps = [{"lines": [[[0.02, 0.15], [0.15, 0.15]], [[0.28, 0.15], [0.15, 0.15]]]}]
    r = await api.get(
        f"/v1/shapes/{shape['id']}/image.png", params={"grasps": json.dumps(grasps), "samples": 4}
    )
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png"
    assert r.content[:8] == b"\x89PNG\r\n\x1a\n"
    assert r.headers["x-shape-samples"] == "4"
    r = await api.get(f"/v1/shapes/{shape['id']}/image.png", params={"grasps": "[{]"})
    assert r.status_code == 422 and r.json()["details"][0]["field"].startswith("query.grasps")


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda o: o["sdf"][3].pop(), "body.observations"),
        (lambda o: o["sdf"][0].__setitem__(1, float("nan")), "body.observations.sdf[0][1]"),
        (lambda o: o.__setitem__("noise", -1.0), "body.observations"),
        (lambda o: o.__setitem__("resolution", 0.0), "body.observations.resolution"),
        (
            lambda o: o.__setitem__("observed", [[False] * 12 for _ in range(12)]),
            "body.observations.observed",
        ),
    ],
)
async def test_bad_observations_name_the_field(api: httpx.AsyncClient, mutate, field) -> None:
    obs = grid_observations()
    mutate(obs)
    r = await api.post(
        "/v1/shapes",
        content=json.dumps({"observations": obs}),
        headers={"content-type": "application/json"},
    )
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["details"], body
    assert body["details"][0]["field"] == field, body
    assert body["details"][0]["reason"]


async def test_bad_gp_parameter_names_the_field(api: httpx.AsyncClient) -> None:
    body = shape_body()
    body["gp"]["lengthscale"] = -1.0
    r = await api.post("/v1/shapes", json=body)
    assert r.status_code == 422
    assert r.json()["details"][0]["field"] == "body.gp.lengthscale"


async def test_shape_size_limits(tmp_path) -> None:
    s = settings(tmp_path, max_grid_cells=100, max_training_points=50)
    async with serve(s) as api:
        r = await api.post("/v1/shapes", json=shape_body(n=12))
        assert r.status_code == 413
        assert r.json()["details"][0]["field"] == "body.observations.sdf"
        assert "100" in r.json()["message"]
    s = settings(tmp_path, max_training_points=50)
    async with serve(s) as api:
        r = await api.post("/v1/shapes", json=shape_body(n=12))
        assert r.status_code == 413
        assert r.json()["details"][0]["field"] == "body.observations.observed"


async def test_body_size_limit(tmp_path) -> None:
    async with serve(settings(tmp_path, max_body_bytes=2048)) as api:
        r = await api.post("/v1/shapes", json=shape_body(n=12))
        assert r.status_code == 413
        assert r.json()["code"] == "limit_exceeded"
        assert r.json()["details"][0]["field"] == "body"

        async def chunks():  # no Content-Length: counted while streaming
            data = json.dumps(shape_body(n=12)).encode()
            for i in range(0, len(data), 1024):
                yield data[i : i + 1024]

        r = await api.post(
            "/v1/shapes", content=chunks(), headers={"content-type": "application/json"}
        )
        assert r.status_code == 413
        assert r.json()["details"][0]["field"] == "body"
