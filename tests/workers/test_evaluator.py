"""Arms: expected quality by the fast route against a brute-force qhull Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest
from builders import ellipse_observations
from scipy.spatial import ConvexHull, QhullError

from graspbandit.api.grasps import random_grasps
from graspbandit.workers.errors import ValidationError
from graspbandit.workers.evaluator import GraspEvaluator, build_evaluator, validate_plans
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.lines import sample_contacts_joint


def _qhull_quality(c: np.ndarray, n: np.ndarray, z: np.ndarray, rho: float, mu: float) -> float:
    t = np.stack([-n[:, 1], n[:, 0]], axis=1)
    W = []
    for sign in (1.0, -1.0):
        f = n + sign * mu * t
        tau = ((c - z)[:, 0] * f[:, 1] - (c - z)[:, 1] * f[:, 0]) / rho
        W.append(np.column_stack([f, tau]))
    try:
        hull = ConvexHull(np.vstack(W))
    except QhullError:
        return 0.0
    offsets = hull.equations[:, 3]
    return float(-offsets.max()) if np.all(offsets < 0) else 0.0


@pytest.fixture(scope="module")
def evaluator(ellipse_gpis: GPIS) -> GraspEvaluator:
    mp_center = np.array([0.15, 0.15])
    plans = random_grasps(mp_center, 0.09, 40, np.random.default_rng(0))
    return GraspEvaluator(ellipse_gpis, validate_plans(plans))


def test_expected_quality_matches_brute_force_monte_carlo(evaluator: GraspEvaluator) -> None:
    arms = np.argsort(evaluator.expected_quality(np.arange(40), 200, np.random.default_rng(0)))[-3:]
    n = 1500
    fast = evaluator.pull(arms, np.full(3, n), np.random.default_rng(1))
    rng = np.random.default_rng(2)
    for arm, q_fast in zip(arms.tolist(), fast, strict=True):
        lines = evaluator.plans[arm]
        c, nn, v = sample_contacts_joint(evaluator.gpis, lines, n, rng)
        q_ref = np.array(
            [
                _qhull_quality(
                    c[:, s],
                    nn[:, s],
                    evaluator.center_of_mass,
                    evaluator.torque_scale,
                    evaluator.friction,
                )
                if v[:, s].all()
                else 0.0
                for s in range(n)
            ]
        )
        se = np.sqrt(q_fast.var() / n + q_ref.var() / n)
        assert abs(q_fast.mean() - q_ref.mean()) < 4 * se + 1e-9
        assert q_ref.mean() > 0.02  # arms that actually grasp, so the check has teeth


def test_pull_shapes_bounds_and_reproducibility(evaluator: GraspEvaluator) -> None:
    arms, counts = np.array([3, 0, 3, 7]), np.array([5, 0, 12, 5])
    a = evaluator.pull(arms, counts, np.random.default_rng(9))
    b = evaluator.pull(arms, counts, np.random.default_rng(9))
    assert [x.shape for x in a] == [(5,), (0,), (12,), (5,)]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    allq = np.concatenate(a)
    assert np.all((allq >= 0) & (allq <= evaluator.reward_bound))


def test_prepare_builds_each_line_once(evaluator: GraspEvaluator) -> None:
    fresh = GraspEvaluator(
        evaluator.gpis,
        evaluator.plans[:20],
        center_of_mass=evaluator.center_of_mass,
        torque_scale=evaluator.torque_scale,
    )
    assert fresh.prepare(np.array([11, 12])) == 4
    assert fresh.prepare(np.array([11, 12, 11])) == 0
    assert fresh.prepare(np.array([13])) == 2
    assert fresh.cache.nbytes > 0


def test_overrides_and_mixed_line_counts() -> None:
    obs = ellipse_observations(n=15, occlude=False)
    three = [
        [[0.15, 0.29], [0.15, 0.15]],
        [[0.02, 0.05], [0.15, 0.15]],
        [[0.28, 0.05], [0.15, 0.15]],
    ]
    two = [[[0.0, 0.15], [0.15, 0.15]], [[0.3, 0.15], [0.15, 0.15]]]
    ev = build_evaluator(
        obs, [three, two], center_of_mass=[0.15, 0.15], torque_scale=0.1, gp={"lengthscale": 0.08}
    )
    assert ev.torque_scale == 0.1 and ev.gpis.params_.lengthscale == 0.08
    q = ev.pull([0, 1], [50, 50], np.random.default_rng(0))
    assert q[0].mean() > 0 and q[1].mean() > 0


@pytest.mark.parametrize(
    ("plans", "field"),
    [
        ([], "grasps"),
        ([[[[0, 0], [1, 1]]]], "grasps[0].lines"),
        ([[[[0, 0], [1, 1]], [[0, 0], [np.nan, 1]]]], "grasps[0].lines"),
        ([[[[0, 0], [1, 1]], [[0, 0], [1]]]], "grasps[0].lines"),
        (
            [[[[0, 0], [1, 1]], [[2, 2], [1, 1]]], [[[0, 0], [0, 0]], [[1, 0], [0, 1]]]],
            "grasps[1].lines",
        ),
    ],
)
def test_bad_grasp_plans_name_the_field(plans: list, field: str) -> None:
    with pytest.raises(ValidationError) as err:
        validate_plans(plans)
    assert err.value.field == field


def test_regular_plans_validate_at_once_to_the_same_arrays_and_errors() -> None:
    # 1,000 plans of two lines: one conversion (the robot's moonshot body), and the same
    # arrays as plan-by-plan validation of a mixed list (which takes the slow path).
    plans = random_grasps(np.array([0.1, 0.2]), 0.05, 1000, np.random.default_rng(1))
    fast = validate_plans(plans.tolist())
    three = [[[0.0, 0.0], [1.0, 1.0]]] * 3
    slow = validate_plans([*plans.tolist(), three])
    assert len(fast) == 1000 and len(slow) == 1001
    assert all(a.base is fast[0].base for a in fast)  # views of one conversion
    for a, b in zip(fast, slow, strict=False):
        assert a.shape == (2, 2, 2) and a.dtype == float and np.array_equal(a, b)
    # A bad plan in a regular array is still named: the regular path falls back.
    bad = plans.copy()
    bad[417, 1, 1] = bad[417, 1, 0]
    with pytest.raises(ValidationError) as err:
        validate_plans(bad.tolist(), "body.grasps")
    assert err.value.field == "body.grasps[417].lines"
    bad = plans.copy()
    bad[3, 0, 0, 0] = np.inf
    with pytest.raises(ValidationError) as err:
        validate_plans(bad.tolist(), "body.grasps")
    assert err.value.field == "body.grasps[3].lines"


def test_candidates_start_outside_and_approach_from_opposite_sides() -> None:
    center = np.array([0.1, 0.2])
    plans = random_grasps(center, 0.05, 500, np.random.default_rng(0))
    assert plans.shape == (500, 2, 2, 2)
    start = np.linalg.norm(plans[:, :, 0] - center, axis=-1)
    assert np.all(start >= 0.05)
    d = plans[:, :, 1] - plans[:, :, 0]
    cos = np.sum(d[:, 0] * d[:, 1], -1) / np.prod(np.linalg.norm(d, axis=-1), -1)
    assert np.all(cos < -np.cos(np.pi / 6) + 1e-9)
    again = random_grasps(center, 0.05, 500, np.random.default_rng(0))
    np.testing.assert_array_equal(plans, again)
