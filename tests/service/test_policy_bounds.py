"""Confidence bounds: the anytime intervals hold over all arms and times; the normal ones do not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspbandit.service.policies.bounds import EmpiricalBernstein, NormalBound
from graspbandit.service.rewards import ZeroInflatedArms

B = float(np.sqrt(1.25))


def _running_stats(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Counts, means and m2 after each sample along the last axis (two-pass per prefix)."""
    T = x.shape[-1]
    n = np.arange(1, T + 1, dtype=np.float64)
    s = np.cumsum(x, axis=-1)
    mean = s / n
    m2 = np.maximum(np.cumsum(x * x, axis=-1) - n * mean * mean, 0.0)  # x in [0, 1.2]: fine
    return np.broadcast_to(n, x.shape), mean, m2


def test_normal_interval_is_the_papers_formula() -> None:
    counts = np.array([0, 1, 2, 10])
    means = np.array([0.0, 0.3, 0.2, 0.1])
    m2 = np.array([0.0, 0.0, 0.02, 0.09])
    lo, hi = NormalBound(B).intervals(counts, means, m2)
    assert lo[0] == 0 and hi[0] == B and lo[1] == 0 and hi[1] == B
    r = 1.96 * np.sqrt(0.02 / 1) / np.sqrt(2)
    assert hi[2] == pytest.approx(0.2 + r)
    assert lo[3] == pytest.approx(0.1 - 1.96 * np.sqrt(0.01 / 10))


def test_two_zeros_give_a_zero_width_normal_interval() -> None:
    lo, hi = NormalBound(B).intervals([2], [0.0], [0.0])
    assert lo[0] == hi[0] == 0.0


@pytest.mark.parametrize("bound", [EmpiricalBernstein(1000, B, 0.05), NormalBound(B, 1.96)])
def test_scalar_radius_and_interval_match_vectorised(bound) -> None:
    """The one-arm update path uses the scalar forms: they must agree with the batch path."""
    n = np.array([0, 1, 2, 3, 10, 1000, 123456])
    var = np.array([0.0, 0.0, 0.0, 0.01, 0.02, 0.003, 0.1])
    vec = bound.radius(n, var)
    one = [bound.radius_one(float(a), float(v)) for a, v in zip(n, var, strict=True)]
    np.testing.assert_allclose(vec, one, rtol=1e-12)
    assert np.isinf(vec[:2]).all()
    mu = np.array([0.0, 0.3, 0.0, 0.1, 0.2, 0.5, 1.0])
    m2 = var * np.maximum(n - 1, 0)
    lo, hi = bound.intervals(n, mu, m2)
    for i in range(n.size):
        lo1, hi1 = bound.interval_one(int(n[i]), float(mu[i]), float(m2[i]))
        assert lo1 == pytest.approx(lo[i], rel=1e-12, abs=1e-15)
        assert hi1 == pytest.approx(hi[i], rel=1e-12, abs=1e-15)


def test_anytime_intervals_are_mean_plus_minus_the_maurer_pontil_radius() -> None:
    """Against the formula of the module docstring, written out independently."""
    n = np.array([5, 50, 500])
    mu = np.array([0.1, 0.2, 0.3])
    m2 = np.array([0.1, 0.5, 2.0])
    K, delta, s = 10, 0.1, 1.1
    lo, hi = EmpiricalBernstein(K, B, delta, s).intervals(n, mu, m2)
    zeta = sum(k**-s for k in range(1, 2_000_000)) + (2_000_000 ** (1 - s)) / (s - 1)
    L = np.log(4 * K * zeta * (n - 1) ** s / delta)
    r = np.sqrt(2 * (m2 / (n - 1)) * L / n) + 7 * B * L / (3 * (n - 1))
    np.testing.assert_allclose(hi, np.minimum(mu + r, B), rtol=1e-6)
    np.testing.assert_allclose(lo, np.maximum(mu - r, 0), rtol=1e-6)


def test_anytime_bounds_cover_all_arms_at_all_times_normal_bounds_do_not() -> None:
    """Over 200 runs × 8 zero-inflated arms × 400 samples, the anytime intervals never miss
    (at most delta of runs may); the paper's normal intervals miss in most runs."""
    rng = np.random.default_rng(0)
    arms = ZeroInflatedArms(
        np.array([0.3, 0.5, 0.1, 0.9, 0.05, 0.6, 0.2, 0.4]),
        np.array([0.3, 0.2, 0.5, 0.1, 0.4, 0.25, 0.15, 0.35]),
        B,
        6.0,
    )
    runs, T, delta = 200, 400, 0.1
    K = arms.num_arms
    x = np.stack([np.stack(arms.pull(np.arange(K), np.full(K, T), rng)) for _ in range(runs)])
    n, mean, m2 = _running_stats(x)  # (runs, K, T)
    mu = arms.means[None, :, None]
    lo, hi = EmpiricalBernstein(K, B, delta).intervals(n, mean, m2)
    anytime_miss = np.any((lo > mu) | (hi < mu), axis=(1, 2))
    nlo, nhi = NormalBound(B).intervals(n, mean, m2)
    normal_miss = np.any((nlo > mu) | (nhi < mu), axis=(1, 2))
    assert anytime_miss.mean() <= delta
    assert normal_miss.mean() > 0.9


class _Scaled(EmpiricalBernstein):
    """A deliberately weakened bound: the radius times ``factor``."""

    def __init__(self, num_arms: int, factor: float) -> None:
        super().__init__(num_arms, B, 0.1)
        self.factor = factor

    def radius(self, counts, variance):  # type: ignore[no-untyped-def]
        return self.factor * super().radius(counts, variance)


def _eb_miss_rate(bound: EmpiricalBernstein, runs: int = 60, K: int = 200, T: int = 300) -> float:
    """Fraction of runs where some arm's interval misses its mean at some count ≤ T."""
    rng = np.random.default_rng(5)
    arms = ZeroInflatedArms(rng.uniform(0.15, 0.45, K), rng.uniform(0.2, 0.8, K), B, 6.0)
    x = np.stack([np.stack(arms.pull(np.arange(K), np.full(K, T), rng)) for _ in range(runs)])
    n, mean, m2 = _running_stats(x)
    lo, hi = bound.intervals(n, mean, m2)
    mu = arms.means[None, :, None]
    return float(np.any((lo > mu) | (hi < mu), axis=(1, 2)).mean())


@pytest.mark.parametrize(
    "bound",
    [
        pytest.param(EmpiricalBernstein(200, B, 0.1), id="valid"),
        pytest.param(
            _Scaled(200, 0.2),
            id="radius-0.2x",
            marks=pytest.mark.xfail(strict=True, reason="weakened bound must miss"),
        ),
        pytest.param(
            _Scaled(1, 0.3),
            id="radius-0.3x-no-union-over-arms",
            marks=pytest.mark.xfail(strict=True, reason="weakened bound must miss"),
        ),
    ],
)
def test_empirical_bernstein_coverage_test_can_fail(bound) -> None:
    """60 runs × 200 zero-inflated arms × 300 counts: misses in ≤ δ = 0.1 of runs.

    The empirical-Bernstein radius is more than twice what coverage needs here
    (0.3× with the union over arms still never missed in 30 runs), so a halved
    radius cannot be caught by coverage; the weakened variants that are caught
    are 0.2×, and 0.3× without the union over arms. The hand-computed value
    test below catches any change of the constants.
    """
    assert _eb_miss_rate(bound) <= 0.1


def test_empirical_bernstein_radius_hand_computed() -> None:
    """n = 10, V = 0.04, K = 100, δ = 0.05, s = 1.1, b = 1.118034:
    ζ(1.1) = 10.58444846, L = ln(4·100·10.58444846·9^1.1 / 0.05) = 13.7635,
    radius = sqrt(2·0.04·L/10) + 7·b·L/27 = 0.33183 + 3.98950 = 4.32133"""
    r = EmpiricalBernstein(100, B, 0.05, 1.1).radius_one(10.0, 0.04)
    L = math.log(4 * 100 * 10.58444846 * 9**1.1 / 0.05)
    assert L == pytest.approx(13.7635, abs=1e-4)
    assert r == pytest.approx(4.32133, abs=1e-5)
