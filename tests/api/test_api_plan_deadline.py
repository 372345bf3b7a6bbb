"""One round trip, one deadline (#15 item 3), through a real uvicorn server: ``POST /v1/plan``
with the observations inline answers within its deadline counted from the request's
arrival (the fit and the set-up included), with samples drawn during the set-up."""

from __future__ import annotations

import re
import time
from collections.abc import Iterator

import httpx
import pytest
from api_helpers import KEY, UvicornProcess, shape_body, two_finger_grasps

pytestmark = pytest.mark.slow

AUTH = {"Authorization": f"Bearer {KEY}"}
MARGIN_S = 0.75  # generous: two shared cores, the connection, the response's encoding


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[UvicornProcess]:
    tmp = tmp_path_factory.mktemp("plan-deadline")
    env = {
        "GRASPBANDIT_DB": str(tmp / "graspbandit.db"),
        "GRASPBANDIT_API_KEYS": KEY,
        "GRASPBANDIT_SAMPLER": "local",
    }
    proc = UvicornProcess(env, tmp / "server.log").start()
    yield proc
    proc.stop()


def plan(server: UvicornProcess, body: dict) -> tuple[dict, float]:
    t0 = time.monotonic()
    r = httpx.post(f"{server.url}/v1/plan", json=body, headers=AUTH, timeout=60.0)
    took = time.monotonic() - t0
    assert r.status_code == 200, r.text
    return r.json(), took


def shape_hits(server: UvicornProcess) -> float:
    text = httpx.get(f"{server.url}/metrics", headers=AUTH, timeout=10.0).text
    m = re.search(r'^graspbandit_shape_cache_total\{result="hit"\} (\S+)$', text, re.M)
    return 0.0 if m is None else float(m.group(1))


def test_inline_shape_plan_answers_within_its_deadline_with_samples(
    server: UvicornProcess,
) -> None:
    deadline = 2.0
    shape = shape_body(16, fit=True, seed=3)  # the GPIS is fitted in the call
    body = {
        "shape": shape,
        "grasps": two_finger_grasps(100, seed=1),
        "budget": {"deadline_s": deadline},
    }
    job, took = plan(server, body)
    assert took < deadline + MARGIN_S, (took, job["timings"])
    assert job["status"] == "done"
    assert job["stop_reason"] == "deadline"
    assert job["samples"] > 0 and job["best"]["pulls"] > 0
    t = job["timings"]
    assert t["fit_s"] > 0 and t["sampling_s"] > 0
    # The whole call is inside the deadline: the job's elapsed time counts from arrival.
    # (before #15 it counted sampling only: the call took the fit longer than this)
    assert deadline <= job["elapsed_s"] < deadline + 0.3
    assert t["fit_s"] + t["sampling_s"] <= job["elapsed_s"] + 1e-6

    # Identical observations, new grasps: the fit is found, not redone.
    hits = shape_hits(server)
    body2 = {
        "shape": shape,
        "grasps": two_finger_grasps(100, seed=2),
        "budget": {"deadline_s": 1.0},
    }
    job2, took2 = plan(server, body2)
    assert shape_hits(server) >= hits + 1
    assert job2["shape_id"] == job["shape_id"]
    assert took2 < 1.0 + MARGIN_S
    assert job2["samples"] > 0 and job2["best"]["pulls"] > 0
    assert job2["timings"]["fit_s"] < t["fit_s"]


def test_many_new_grasps_get_samples_within_the_deadline(server: UvicornProcess) -> None:
    # gp given: nothing to fit, the set-up of 1,000 new grasps would take the deadline
    shape = shape_body(12, seed=4)
    body = {
        "shape": shape,
        "grasps": two_finger_grasps(1000, seed=5),
        "budget": {"deadline_s": 2.0},
    }
    job, took = plan(server, body)
    assert took < 2.0 + MARGIN_S, (took, job["timings"])
    assert job["samples"] > 0
    assert job["best"]["pulls"] > 0  # an arm with evidence, not arm 0 by default
    assert job["timings"]["sampling_s"] > 0.5 * 2.0  # most of the deadline sampled
