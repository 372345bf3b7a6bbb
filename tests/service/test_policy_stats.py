"""Per-arm statistics: numerically stable, order-independent, validated (the Dex-Net trap)."""

from __future__ import annotations

import numpy as np
import pytest

from graspbandit.service.policies import make_policy
from graspbandit.service.rewards import ZeroInflatedArms
from graspbandit.workers.errors import ValidationError

B = float(np.sqrt(1.25))


def _feed_in_batches(policy, arm: int, x: np.ndarray, rng: np.random.Generator, many: bool) -> None:
    cuts = np.sort(rng.choice(np.arange(1, x.size), size=min(20, x.size - 1), replace=False))
    for part in np.split(x, cuts):
        if many:
            policy.update_many([arm], [part])
        else:
            policy.update(arm, part)


def test_variance_is_stable_with_a_large_offset() -> None:
    """Rewards 1e8 + U(0, 1): the naive sum-of-squares formula loses every digit."""
    rng = np.random.default_rng(1)
    x = 1e8 + rng.random(5000)
    p = make_policy("uniform", 2, 2e8, seed=0)
    _feed_in_batches(p, 0, x, rng, many=True)
    var = p.m2_[0] / (p.pulls_[0] - 1)
    assert var == pytest.approx(np.var(x, ddof=1), rel=1e-7)
    assert p.means_[0] == pytest.approx(x.mean(), rel=1e-15)
    naive = (np.sum(x * x) - x.size * x.mean() ** 2) / (x.size - 1)
    assert abs(naive / np.var(x, ddof=1) - 1) > 0.5  # what the stable update avoids


@pytest.mark.parametrize("many", [False, True])
def test_statistics_do_not_depend_on_order_or_batching(many: bool) -> None:
    rng = np.random.default_rng(2)
    x = rng.random(3000) * B
    ref_mean, ref_var = x.mean(), np.var(x, ddof=1)
    for trial in range(5):
        p = make_policy("uniform", 3, B, seed=0)
        _feed_in_batches(p, 1, rng.permutation(x), np.random.default_rng(trial), many)
        assert p.pulls_[1] == x.size
        assert p.means_[1] == pytest.approx(ref_mean, rel=1e-12)
        assert p.m2_[1] / (x.size - 1) == pytest.approx(ref_var, rel=1e-12)


def test_update_many_with_repeated_arms_equals_separate_updates() -> None:
    rng = np.random.default_rng(3)
    a = make_policy("uniform", 4, B, seed=0)
    b = make_policy("uniform", 4, B, seed=0)
    arms = [2, 0, 2, 3, 0]
    rewards = [rng.random(k) for k in (3, 1, 4, 2, 5)]
    a.update_many(arms, rewards)
    for arm, r in zip(arms, rewards, strict=True):
        b.update(arm, r)
    np.testing.assert_array_equal(a.pulls_, b.pulls_)
    np.testing.assert_allclose(a.means_, b.means_, rtol=1e-13)
    np.testing.assert_allclose(a.m2_, b.m2_, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("bad", [[np.nan], [np.inf], [-0.1], [B * 1.01]])
def test_bad_rewards_are_rejected(bad: list[float]) -> None:
    p = make_policy("uniform", 2, B, seed=0)
    with pytest.raises(ValidationError) as err:
        p.update(0, bad)
    assert err.value.field == "rewards"
    with pytest.raises(ValidationError):
        p.update_many([0], [bad])
    assert p.pulls_[0] == 0


def test_float32_rounding_above_the_bound_is_clipped() -> None:
    p = make_policy("uniform", 2, B, seed=0)
    p.update(0, [np.float32(B) * (1 + 1e-7)])
    assert p.means_[0] == pytest.approx(B)
    assert p.means_[0] <= B


def test_bad_arm_is_rejected() -> None:
    p = make_policy("uniform", 2, B, seed=0)
    with pytest.raises(ValidationError):
        p.update(2, [0.1])
    with pytest.raises(ValidationError):
        p.update_many([0, -1], [[0.1], [0.2]])
    with pytest.raises(ValidationError):
        p.update_many([0], [[0.1], [0.2]])


ALL = [
    "uniform",
    "successive_elimination",
    "anytime_elimination",
    "lucb",
    "top_two_thompson",
    "sequential_halving",
]


@pytest.mark.parametrize("name", ALL)
def test_update_and_update_many_agree_for_every_policy(name: str) -> None:
    """The same rewards through update() and through update_many() give the same
    statistics, intervals, active set and recommendation, pull after pull."""
    arms = ZeroInflatedArms.random(6, np.random.default_rng(4), best_gap=0.3)
    one = make_policy(name, arms.num_arms, B, seed=5)
    many = make_policy(name, arms.num_arms, B, seed=5)
    rng = np.random.default_rng(6)
    for _ in range(40):
        acts = one.actions(5)
        np.testing.assert_array_equal(acts, many.actions(5))
        for arm, count in acts.tolist():
            r = arms.pull([arm], [count], rng)[0]
            one.update(arm, r)
            many.update_many([arm], [r])
        np.testing.assert_array_equal(one.pulls_, many.pulls_)
        np.testing.assert_allclose(one.means_, many.means_, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(one.m2_, many.m2_, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(one.lower_, many.lower_, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(one.upper_, many.upper_, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(one.active_, many.active_)
        for rule in ("mean", "lcb", "most_pulled"):
            assert one.recommendation(rule) == many.recommendation(rule)
    assert one.total_pulls == many.total_pulls > 100


@pytest.mark.parametrize("many", [False, True])
def test_successive_elimination_reports_the_papers_normal_interval(many: bool) -> None:
    """SPEC §6: C = z·σ̂/√n (σ̂ with ddof = 1), z = 1.96, through either update path.

    Before #13 the one-arm path reported the empirical-Bernstein interval
    ([0, 1.118] for these four rewards) and only update_many the normal one.
    """
    x = np.array([0.5, 0.2, 0.0, 0.4])
    p = make_policy("successive_elimination", 3, B, seed=0)
    if many:
        p.update_many([1], [x])
    else:
        p.update(1, x)
    c = 1.96 * np.std(x, ddof=1) / np.sqrt(x.size)
    assert p.lower_[1] == pytest.approx(x.mean() - c, rel=1e-12)
    assert p.upper_[1] == pytest.approx(x.mean() + c, rel=1e-12)
    assert 0 < p.lower_[1] < p.upper_[1] < B
