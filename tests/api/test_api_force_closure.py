"""P(force closure) per arm (issue #15 item 4) through the API: ``p_force_closure`` and its
95 % Wilson interval in ``best``, ``top`` and ``/v1/jobs/{id}/arms``, against a brute-force
count of Q > 0 over an independent Monte-Carlo run and scipy's Wilson interval."""

from __future__ import annotations

import httpx
import numpy as np
from api_helpers import fitted_gp, shape_body, two_finger_grasps, wait_for
from builders import ellipse_observations
from scipy.stats import binomtest

from graspbandit.service.sampling import LocalSampler
from graspbandit.service.shapes import FIT_SEED
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.gpis import GPIS

REF_PULLS = 1500


async def _ref_async(settings: dict, grasps: list[dict]) -> np.ndarray:
    """P(Q > 0) of every arm from an independent run, counted by brute force."""
    gpis = GPIS.from_params(fitted_gp(12), seed=FIT_SEED).fit(ellipse_observations(12))
    ev = GraspEvaluator(
        gpis,
        [np.asarray(g["lines"]) for g in grasps],
        friction=settings["friction"],
        line_points=settings["line_points"],
        center_of_mass=np.asarray(settings["center_of_mass"]),
        torque_scale=settings["torque_scale"],
    )
    k = len(grasps)
    rewards = await LocalSampler(ev).sample(np.arange(k), np.full(k, REF_PULLS), 987654321)
    return np.array([np.count_nonzero(r > 0) for r in rewards]) / REF_PULLS


def _check_arm(arm: dict, ref: float) -> None:
    p, ci, n = arm["p_force_closure"], arm["p_force_closure_ci"], arm["pulls"]
    assert n > 0 and p is not None and ci is not None
    k = round(p * n)
    assert abs(k - p * n) < 1e-6  # a share of whole pulls
    w = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert abs(ci[0] - w.low) < 1e-9 and abs(ci[1] - w.high) < 1e-9
    assert ci[0] <= p <= ci[1]
    # The job's share agrees with the brute-force count (both binomial; 5 sd).
    sd = np.sqrt(max(ref * (1 - ref), 1e-3) * (1 / n + 1 / REF_PULLS))
    assert abs(p - ref) <= 5 * sd + 1e-9, (p, ref, n)


async def test_p_force_closure_matches_a_brute_force_count(api: httpx.AsyncClient) -> None:
    grasps = two_finger_grasps(6, seed=4)
    body = {
        "shape": shape_body(),
        "grasps": grasps,
        "policy": "uniform",
        "budget": {"samples": 1800},
        "top_k": 6,
    }
    r = await api.post("/v1/jobs", json=body)
    assert r.status_code == 202, r.text
    done = await wait_for(api, r.json()["id"])
    assert done["status"] == "done" and done["samples"] == 1800
    ref = await _ref_async(done["settings"], grasps)
    assert 0.0 < ref.max() and ref.min() < 1.0  # the grasps are not all sure or hopeless
    arms = (await api.get(f"/v1/jobs/{done['id']}/arms")).json()["arms"]
    for a in arms:
        _check_arm(a, float(ref[a["index"]]))
    by_index = {a["index"]: a for a in arms}
    for a in [done["best"], *done["top"]]:
        _check_arm(a, float(ref[a["index"]]))
        assert a["p_force_closure"] == by_index[a["index"]]["p_force_closure"]


async def test_p_force_closure_is_null_before_any_pull(api: httpx.AsyncClient) -> None:
    body = {"shape": shape_body(), "grasps": two_finger_grasps(3), "budget": {"samples": 30}}
    job = (await api.post("/v1/jobs", json=body)).json()
    await wait_for(api, job["id"])
    arms = (await api.get(f"/v1/jobs/{job['id']}/arms")).json()["arms"]
    for a in arms:
        if a["pulls"] == 0:
            assert a["p_force_closure"] is None and a["p_force_closure_ci"] is None
        else:
            assert 0.0 <= a["p_force_closure"] <= 1.0
