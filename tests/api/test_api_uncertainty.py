"""Friction, pose and finger uncertainty through the API (issue #19).

The analytic check runs against a real uvicorn server on loopback (local
sampler): the antipodal grasp through a disc's centre has Q(mu) = mu/sqrt(2 + mu²),
so under mu ~ U[a, b] its expected quality is (sqrt(2 + b²) - sqrt(2 + a²))/(b - a).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
from api_helpers import KEY, UvicornProcess, job_body

from graspbandit.workers.gpis import GPIS
from graspbandit.workers.observations import GridObservations

AUTH = {"Authorization": f"Bearer {KEY}"}
CENTRE = (0.15, 0.15)
RADIUS = 0.06
DISC_GRASP = {"lines": [[[0.28, 0.15], [0.15, 0.15]], [[0.02, 0.15], [0.15, 0.15]]]}


def disc_shape() -> dict[str, Any]:
    """A fully observed disc (1 mm noise) with its fitted gp, so the server fits nothing."""
    n = 25
    h = 0.3 / (n - 1)
    gx, gy = np.meshgrid(np.arange(n) * h, np.arange(n) * h)
    sdf = np.hypot(gx - CENTRE[0], gy - CENTRE[1]) - RADIUS
    sdf = sdf + np.random.default_rng(0).normal(0, 1e-3, sdf.shape)
    obs = GridObservations.create(sdf, [0.0, 0.0], h, noise=1e-6)
    return {
        "observations": {
            "kind": "grid",
            "sdf": sdf.tolist(),
            "origin": [0.0, 0.0],
            "resolution": h,
            "noise": 1e-6,
        },
        "gp": GPIS(seed=0).fit(obs).params_.to_dict(),
    }


def pooled_mean(job: dict[str, Any]) -> tuple[float, int]:
    """Mean reward over every arm of a job whose arms are all the same grasp."""
    arms = job["top"]
    pulls = sum(a["pulls"] for a in arms)
    return sum(a["mean"] * a["pulls"] for a in arms) / pulls, pulls


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[UvicornProcess]:
    tmp = tmp_path_factory.mktemp("uncertainty")
    env = {
        "GRASPBANDIT_DB": str(tmp / "graspbandit.db"),
        "GRASPBANDIT_API_KEYS": KEY,
        "GRASPBANDIT_SAMPLER": "local",
    }
    proc = UvicornProcess(env, tmp / "server.log").start()
    yield proc
    proc.stop()


@pytest.mark.slow
def test_uniform_friction_gives_the_analytic_expected_quality_over_http(
    server: UvicornProcess,
) -> None:
    a, b = 0.2, 1.0
    expected = (np.sqrt(2 + b * b) - np.sqrt(2 + a * a)) / (b - a)
    with httpx.Client(base_url=server.url, headers=AUTH, timeout=120) as c:
        r = c.post("/v1/shapes", json=disc_shape())
        assert r.status_code == 201, r.text
        body = {
            "shape": {"id": r.json()["id"]},
            "grasps": [DISC_GRASP] * 2,  # two equal arms: none is ever eliminated
            "friction": {"low": a, "high": b},
            "center_of_mass": list(CENTRE),
            "torque_scale": RADIUS,
            "policy": "uniform",
            "budget": {"samples": 20_000, "deadline_s": 60},
            "seed": 3,
        }
        r = c.post("/v1/plan", json=body)
        assert r.status_code == 200, r.text
        job = r.json()
    assert job["settings"]["friction"] == {"kind": "uniform", "low": a, "high": b}
    assert job["settings"]["reward_bound"] == pytest.approx(np.sqrt(1 + b * b))
    assert job["settings"]["pose_uncertainty"] is None
    mean, pulls = pooled_mean(job)
    assert pulls >= 20_000
    # The reward spread under U[0.2, 1] is about 0.16: 4 standard errors are 0.005.
    assert abs(mean - expected) < 4 * 0.17 / np.sqrt(pulls) + 5e-3, (mean, expected)
    # Distinct from the fixed-friction answer at the midpoint, 0.6/sqrt(2.36) = 0.391.
    assert abs(mean - 0.6 / np.sqrt(2.36)) > 0.003


async def test_job_settings_report_the_resolved_distributions(api, shape) -> None:
    body = job_body(
        {"id": shape["id"]},
        friction={"mean": 0.5, "std": 0.2, "max": 1.2},
        pose_uncertainty={"translation_std": 0.002, "rotation_std": 0.05},
        finger_noise={"lateral_std": 0.001},
        perturbation_draws=4,
        budget={"samples": 300},
    )
    r = await api.post("/v1/plan", json=body)
    assert r.status_code == 200, r.text
    s = r.json()["settings"]
    assert s["friction"] == {
        "kind": "truncated_normal",
        "mean": 0.5,
        "std": 0.2,
        "low": 0.0,
        "max": 1.2,
    }
    assert s["pose_uncertainty"] == {"translation_std": 0.002, "rotation_std": 0.05}
    assert s["finger_noise"] == {"lateral_std": 0.001, "approach_std": 0.0}
    assert s["perturbation_draws"] == 4
    assert s["reward_bound"] == pytest.approx(np.sqrt(1 + 1.2**2))
    assert r.json()["samples"] >= 300


async def test_default_settings_are_unchanged(api, shape) -> None:
    r = await api.post("/v1/plan", json=job_body({"id": shape["id"]}, budget={"samples": 60}))
    assert r.status_code == 200, r.text
    s = r.json()["settings"]
    assert s["friction"] == 0.5 and s["reward_bound"] == pytest.approx(np.sqrt(1.25))
    assert s["pose_uncertainty"] is None and s["finger_noise"] is None
    assert s["perturbation_draws"] is None


@pytest.mark.parametrize(
    ("fields", "field"),
    [
        ({"friction": {"low": 0.9, "high": 0.1}}, "body.friction.high"),
        ({"friction": {"low": 0.1, "high": -0.1}}, "body.friction.high"),
        ({"friction": {"mean": 0.5, "std": -0.1, "max": 1.0}}, "body.friction.std"),
        ({"friction": {"mean": 0.5, "std": 0.1}}, "body.friction.max"),
        ({"friction": {"mean": 0.5, "std": 0.1, "max": 0.2}}, "body.friction.max"),
        ({"friction": -0.5}, "body.friction"),
        ({"pose_uncertainty": {"translation_std": -0.01}}, "body.pose_uncertainty.translation_std"),
        ({"pose_uncertainty": {"rotation_std": -1}}, "body.pose_uncertainty.rotation_std"),
        ({"finger_noise": {"lateral_std": -0.001}}, "body.finger_noise.lateral_std"),
        ({"finger_noise": {"approach_std": "far"}}, "body.finger_noise.approach_std"),
        ({"perturbation_draws": 0}, "body.perturbation_draws"),
    ],
)
async def test_bad_uncertainty_is_a_422_naming_the_field(api, shape, fields, field) -> None:
    r = await api.post("/v1/jobs", json=job_body({"id": shape["id"]}, **fields))
    assert r.status_code == 422, r.text
    fields_named = [d["field"] for d in r.json()["details"]]
    assert field in fields_named, r.json()
