"""A job's deadline bounds its shape's fit (#15 item 3, #14 item 3), through a real HTTP
server (uvicorn in a thread, ``graspbandit.service.cli.background_server``).

``POST /v1/plan`` with new observations inline: the hyperparameter fit gets
``FIT_DEADLINE_SHARE`` of the deadline, the job answers within its deadline counted
from arrival, and a fit the budget cut short is not stored as the shape's fit: a
second call with the same observations reuses it (provisional) and starts the full
fit in the background, which identical observations then find. Assertions are
on the job's own record (``settings.fit``, ``timings``, ``elapsed_s``), not on how
fast this machine is.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from graspbandit.service import jobs, shapes
from graspbandit.service.cli import background_server
from graspbandit.service.settings import Settings
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.objects import make_object

pytestmark = pytest.mark.slow

SHARE = shapes.FIT_DEADLINE_SHARE


@pytest.fixture(scope="module")
def url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    db = Path(tmp_path_factory.mktemp("fit-deadline")) / "graspbandit.db"
    settings = Settings(db=str(db), sampler="local", api_keys=[], snapshot_interval_s=0.05)
    with background_server(settings) as base:
        end = time.monotonic() + 30
        while httpx.get(f"{base}/readyz", timeout=5).status_code != 200:
            assert time.monotonic() < end, "server not ready"
            time.sleep(0.05)
        yield base


def plan(url: str, name: str, n: int, deadline: float, seed: int = 0) -> dict[str, Any]:
    body = {
        "shape": {"observations": make_object(name, n).observations.to_dict()},
        "generate": {"count": 50, "seed": seed},
        "budget": {"deadline_s": deadline},
    }
    r = httpx.post(f"{url}/v1/plan", json=body, timeout=120.0)
    assert r.status_code == 200, r.text
    job = r.json()
    assert job["status"] == "done" and job["stop_reason"] == "deadline"
    return job


def shape_hits(url: str) -> float:
    text = httpx.get(f"{url}/metrics", timeout=10.0).text
    m = re.search(r'^graspbandit_shape_cache_total\{result="hit"\} (\S+)$', text, re.M)
    return 0.0 if m is None else float(m.group(1))


def test_a_new_64x64_shape_is_fitted_within_its_share_of_the_deadline(url: str) -> None:
    deadline = 2.0
    job = plan(url, "stapler", 64, deadline)
    fit = job["settings"]["fit"]
    assert fit["source"] == "fitted"
    # The fit's budget is its share of the deadline, less the wait for a slot.
    assert 0 < fit["time_budget_s"] <= SHARE * deadline
    # The budget is checked before every likelihood evaluation: it overruns by at most
    # one evaluation on the 800-point fitting set (~0.05 s of CPU; slack for sharing).
    assert fit["seconds"] <= fit["time_budget_s"] + 0.25
    if fit["cut_short"]:
        assert "polish" not in fit["stages"]
    t = job["timings"]
    # The whole call, fit and conditioning included, within the deadline from arrival.
    assert deadline <= job["elapsed_s"] < deadline + 0.3
    assert t["fit_s"] + t["sampling_s"] <= job["elapsed_s"] + 1e-6
    assert job["samples"] > 0 and job["best"]["pulls"] > 0


def test_a_cut_short_fit_is_not_cached_as_the_full_fit(
    url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # No time for the fit: it stops after its coarse stage, whatever the machine.
    monkeypatch.setattr(shapes, "FIT_DEADLINE_SHARE", 0.0)
    obs = make_object("glyph:G", 25).observations
    job = plan(url, "glyph:G", 25, 1.0)
    fit = job["settings"]["fit"]
    assert fit == {**fit, "source": "fitted", "cut_short": True, "stages": ["ladder", "coarse"]}
    assert job["samples"] > 0  # the job still answers, on the cut fit

    # Nothing stored: a second call with these observations reuses the cut fit
    # (provisional) and starts the full fit in the background.
    sid = job["shape_id"]
    assert httpx.get(f"{url}/v1/shapes/{sid}", timeout=10).status_code == 404
    second = plan(url, "glyph:G", 25, 1.0, seed=1)
    assert second["shape_id"] == sid
    assert second["settings"]["fit"] == {"source": "provisional", "cut_short": True}

    # The full fit is what is stored.
    end = time.monotonic() + 60
    while (r := httpx.get(f"{url}/v1/shapes/{sid}", timeout=10)).status_code == 404:
        assert time.monotonic() < end, "the full fit was never stored"
        time.sleep(0.05)
    assert r.status_code == 200, r.text
    stored = r.json()["gp"]
    full = GPIS(seed=0).fit(obs).params_  # the server's fit, reproduced here
    cut = GPIS(seed=0).fit(obs, time_budget_s=0.0).params_
    assert stored["lengthscale"] == pytest.approx(full.lengthscale, rel=1e-9)
    assert stored["variance"] == pytest.approx(full.variance, rel=1e-9)
    assert abs(stored["lengthscale"] / cut.lengthscale - 1) > 1e-3  # the test has power

    # Identical observations now find the full fit; the budget is not spent again.
    hits = shape_hits(url)
    again = plan(url, "glyph:G", 25, 1.0, seed=2)
    assert again["shape_id"] == sid
    assert again["settings"]["fit"] == {"source": "found", "cut_short": False}
    assert shape_hits(url) == hits + 1


def test_a_half_second_plan_on_a_new_25x25_shape_samples_for_the_rest_of_it(url: str) -> None:
    # How much of the deadline is left for sampling depends on the machine: measured by
    # bench/bench_fit.py. Here: the fit keeps to its share, and all the time it and the
    # queue leave is spent sampling.
    deadline = 0.5
    job = plan(url, "marker", 25, deadline)
    fit = job["settings"]["fit"]
    assert fit["source"] == "fitted" and fit["time_budget_s"] <= SHARE * deadline
    assert fit["seconds"] <= fit["time_budget_s"] + 0.15  # one evaluation, a shared host
    t = job["timings"]
    assert t["fit_s"] + t["sampling_s"] <= job["elapsed_s"] + 1e-6
    assert t["sampling_s"] >= deadline - t["queued_s"] - t["fit_s"] - 0.2, t
    assert job["samples"] > 0 and job["best"]["pulls"] > 0


def test_a_slow_admission_leaves_the_fit_its_share_of_the_time_left(
    url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A 1,000-grasp body takes 0.1-0.4 s to parse, validate and store on a loaded host.
    # Counted from the arrival, a share of the deadline left the fit nothing after that
    # (cut to its fixed stages, a worse model); the share is of the time left.
    slow = 0.6
    real = jobs.validate_plans

    def slow_validation(*args: Any, **kwargs: Any) -> Any:
        time.sleep(slow)
        return real(*args, **kwargs)

    monkeypatch.setattr(jobs, "validate_plans", slow_validation)
    deadline = 2.0
    grasps = [{"lines": [[[0.05, 0.12], [0.25, 0.12]], [[0.25, 0.18], [0.05, 0.18]]]}]
    body = {
        "shape": {"observations": make_object("loofa", 25).observations.to_dict()},
        "grasps": grasps * 3,
        "budget": {"deadline_s": deadline},
    }
    r = httpx.post(f"{url}/v1/plan", json=body, timeout=120.0)
    assert r.status_code == 200, r.text
    job = r.json()
    fit, t = job["settings"]["fit"], job["timings"]
    assert t["queued_s"] >= slow
    left = deadline - t["queued_s"]
    optimisation = shapes.FIT_OPTIMISATION_SHARE * SHARE * left
    assert fit["time_budget_s"] <= optimisation + 1e-6
    # At 25x25 the conditioning's estimate (a few hundredths of a second) leaves the
    # optimisation its share (0.15 s of slack for the thread's start, a shared host).
    assert fit["time_budget_s"] >= optimisation - 0.15, (fit, t)
    assert deadline <= job["elapsed_s"] < deadline + 0.3
