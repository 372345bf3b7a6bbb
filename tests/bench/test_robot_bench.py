"""The robot benchmark's pieces: cases, ground truth against brute force, the regret arithmetic."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from coldcalls import (
    Truth,
    TruthCache,
    grade,
    ground_truth,
    make_case,
    plan_body,
    quality_summary,
    reference_gpis,
)
from scipy.spatial import ConvexHull, QhullError

from graspbandit.api.models import JobCreate
from graspbandit.workers.lines import sample_contacts_joint

REPO = Path(__file__).resolve().parents[2]


def _qhull_quality(c: np.ndarray, n: np.ndarray, com: np.ndarray, rho: float, mu: float) -> float:
    """SPEC §5 by hand: the wrenches of m contacts, qhull, the nearest facet."""
    t = np.stack([-n[:, 1], n[:, 0]], axis=1)
    w = []
    for sign in (1.0, -1.0):
        f = n + sign * mu * t
        r = c - com
        tau = (r[:, 0] * f[:, 1] - r[:, 1] * f[:, 0]) / rho
        w.append(np.column_stack([f, tau]))
    try:
        hull = ConvexHull(np.concatenate(w))
    except QhullError:
        return 0.0  # degenerate: no interior
    offsets = hull.equations[:, 3]  # normal·x + offset <= 0 inside
    return float(-offsets.max()) if np.all(offsets < 0) else 0.0


def test_ground_truth_agrees_with_brute_force_monte_carlo() -> None:
    case = make_case(3, "test", 1, grasps=5, n=16)
    samples = 2000
    truth = ground_truth(case, samples=samples, seed=1)
    # Reference: every line's 3L values and gradients drawn jointly (no conditional
    # shortcut), the contact rule, and qhull for the quality.
    gpis = reference_gpis(case)
    rng = np.random.default_rng(99)
    for arm, plan in enumerate(case.plans):
        c, nrm, v = sample_contacts_joint(gpis, plan, samples, rng)  # (2, S, ...)
        q = np.array(
            [
                _qhull_quality(c[:, s], nrm[:, s], truth.center_of_mass, truth.torque_scale, 0.5)
                if v[:, s].all()
                else 0.0
                for s in range(samples)
            ]
        )
        se = math.hypot(truth.se[arm], q.std(ddof=1) / math.sqrt(samples))
        assert abs(truth.eq[arm] - q.mean()) <= 4.5 * se + 1e-12, (arm, truth.eq[arm], q.mean())
    assert truth.eq.max() > 0.01, "a case with no force closure would test nothing"


def test_regret_is_a_share_of_the_best_expected_quality() -> None:
    truth = Truth(
        eq=np.array([0.2, 0.1, 0.194, 0.0]),
        se=np.zeros(4),
        samples=1,
        center_of_mass=np.zeros(2),
        torque_scale=1.0,
    )
    g = grade(truth, 2)
    assert g["regret"] == pytest.approx(0.006) and g["regret_rel"] == pytest.approx(0.03)
    assert g["good"]
    g = grade(truth, 1)
    assert g["regret_rel"] == pytest.approx(0.5) and not g["good"]
    assert grade(truth, 0)["regret"] == 0.0
    assert grade(truth, None)["regret_rel"] == pytest.approx(1.0)  # no answer: the worst arm
    flat = Truth(np.zeros(3), np.zeros(3), 1, np.zeros(2), 1.0)
    assert grade(flat, 1) == {"regret": 0.0, "regret_rel": 0.0, "good": True}
    s = quality_summary([grade(truth, i) for i in (0, 1, 2, 2, 3)])
    rel = np.array([0.0, 0.5, 0.03, 0.03, 1.0])
    assert s["regret_mean"] == pytest.approx(rel.mean())
    assert s["regret_p90"] == pytest.approx(np.percentile(rel, 90))
    assert s["p_good"] == pytest.approx(0.6) and s["graded"] == 5


def test_a_case_is_seeded_and_its_body_is_a_valid_plan_request() -> None:
    a, b = make_case(0, "test", 4, grasps=7, n=14), make_case(0, "test", 4, grasps=7, n=14)
    assert a.fingerprint == b.fingerprint and a.key == "test/4/n14/g7"
    assert make_case(0, "test", 5, grasps=7, n=14).fingerprint != a.fingerprint
    assert make_case(1, "test", 4, grasps=7, n=14).fingerprint != a.fingerprint
    body = JobCreate.model_validate(json.loads(plan_body(a, 0.5, job_seed=3)))
    assert body.num_grasps == 7 and body.budget.deadline_s == 0.5
    assert np.array_equal(np.asarray([g.lines for g in body.grasps]), a.plans)


def test_the_truth_cache_reuses_only_matching_entries(tmp_path: Path) -> None:
    case = make_case(0, "test", 2, grasps=3, n=12)
    cache = TruthCache(tmp_path, seed=0, samples=200)
    first = cache.get(case)
    cache.save()
    again = TruthCache(tmp_path, seed=0, samples=200)
    np.testing.assert_allclose(again.get(case).eq, first.eq, rtol=1e-5)
    assert (again.hits, again.misses) == (1, 0)
    more = TruthCache(tmp_path, seed=0, samples=300)  # another pull count: computed anew
    more.get(case)
    assert more.misses == 1
    again.entries[f"{case.key}/s200"]["fingerprint"] = "stale"
    again.get(case)
    assert again.misses == 1
    again.entries[f"{case.key}/s200"]["fit"] = "another model"  # the fit changed: recompute
    again.get(case)
    assert again.misses == 2


@pytest.mark.slow
def test_quick_robot_bench_runs_end_to_end(tmp_path: Path) -> None:
    """One call per cell on the local backend through a real ``graspbandit serve``."""
    cmd = [
        sys.executable,
        str(REPO / "bench" / "bench_robot.py"),
        "--quick",
        "--backends",
        "local",
        "--calls",
        "1",
        "--moon-calls",
        "0",
        "--truth-samples",
        "300",
        "--out",
        str(tmp_path),
    ]
    subprocess.run(cmd, check=True, cwd=REPO, timeout=600, capture_output=True)
    res = json.loads((tmp_path / "robot_quick.json").read_text())
    assert [s["deadline_s"] for s in res["summary"]] == [0.5, 1.0]
    for s in res["summary"]:
        assert s["calls"] == 1 and s["errors"] == 0 and s["graded"] == 1
        assert 0.0 <= s["regret_mean"] <= 1.0
    assert (tmp_path / "robot_quick.png").stat().st_size > 0
