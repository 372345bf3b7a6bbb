"""Betting confidence sequences: hand-computed values, grid vs exact root, coverage that fails
when the bound is weakened."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspbandit.service.policies.betting import (
    TRUNCATION,
    BettingCS,
    grapa_bets,
    log_capital,
    plugin_bets,
    running_estimates,
)
from graspbandit.service.rewards import ZeroInflatedArms

B = float(np.sqrt(1.25))


def test_plugin_bets_match_a_hand_computation() -> None:
    """WSR eq. (26)-(27) written out step by step for x = (0.2, 0, 0.9), log(1/α) = 3."""
    x = np.array([0.2, 0.0, 0.9])
    lam, sx, sv = plugin_bets(x, 3.0)
    # t = 1: σ̂²_0 = 1/4.  μ̂_1 = (0.5 + 0.2)/2 = 0.35, (0.2 - 0.35)² = 0.0225
    # t = 2: σ̂²_1 = (0.25 + 0.0225)/2.  μ̂_2 = 0.7/3, (0 - 0.7/3)² = 0.0544…
    # t = 3: σ̂²_2 = (0.25 + 0.0225 + 0.0544…)/3
    d2 = (0.7 / 3) ** 2
    expected = [
        math.sqrt(6.0 / (0.25 * 1 * math.log(2))),
        math.sqrt(6.0 / ((0.2725 / 2) * 2 * math.log(3))),
        math.sqrt(6.0 / (((0.2725 + d2) / 3) * 3 * math.log(4))),
    ]
    np.testing.assert_allclose(lam, expected, rtol=1e-12)
    assert lam[0] == pytest.approx(5.88427, abs=1e-5)  # sqrt(6 / (0.25 ln 2))
    assert sx == pytest.approx(1.1)
    d3 = (0.9 - 1.6 / 4) ** 2  # μ̂_3 = (0.5 + 1.1)/4
    assert sv == pytest.approx(0.0225 + d2 + d3)


def test_log_capital_matches_a_hand_computation() -> None:
    """Truncated bets: λ⁺ ≤ c/m = 5 and λ⁻ ≤ c/(1 - m) = 0.5/0.9 at m = 0.1."""
    x = np.array([0.2, 0.0, 0.9])
    lam, _, _ = plugin_bets(x, 3.0)
    dp, dm = log_capital(x, lam, np.array([0.1]))
    lp = np.minimum(lam, 5.0)
    kp = (1 + lp[0] * 0.1) * (1 - lp[1] * 0.1) * (1 + lp[2] * 0.8)
    c = 0.5 / 0.9
    km = (1 - c * 0.1) * (1 + c * 0.1) * (1 - c * 0.8)
    assert lp[0] == 5.0 and lam[1] < 5.0  # the first bet is truncated, the second is not
    assert dp[0] == pytest.approx(math.log(kp), rel=1e-12)
    assert dm[0] == pytest.approx(math.log(km), rel=1e-12)


def _exact_root(x: np.ndarray, lam: np.ndarray, thr: float, side: int) -> float:
    """Boundary of the rejected means of one side, by bisection on the continuous capital."""

    def log_k(m: float) -> float:
        cap = TRUNCATION / m if side > 0 else TRUNCATION / (1.0 - m)
        step = np.minimum(lam, cap)
        return float(np.log1p(side * step * (x - m)).sum())

    lo, hi = 1e-12, 1.0 - 1e-12  # log K⁺ decreases in m; log K⁻ increases
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        rejected = log_k(mid) >= thr
        if (side > 0) == rejected:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def test_grid_interval_brackets_the_exact_confidence_set() -> None:
    """The grid's lower (upper) bound lies below (above) the exact root, within one grid step."""
    rng = np.random.default_rng(3)
    arms = ZeroInflatedArms(np.array([0.3]), np.array([0.4]), B, 6.0)
    x = arms.pull(np.array([0]), np.array([400]), rng)[0]
    cs = BettingCS(10, B, 0.05, grid=400, bets="plugin", union="both")
    cs.add(0, x)
    xs = x / B
    lam, _, _ = plugin_bets(xs, cs.threshold)
    lo_exact = _exact_root(xs, lam, cs.threshold, +1) * B
    hi_exact = _exact_root(xs, lam, cs.threshold, -1) * B
    assert 0.0 < lo_exact < x.mean() < hi_exact < B
    step = np.diff(cs.m).max() * B
    assert lo_exact - step <= cs.lower_[0] <= lo_exact + 1e-12
    assert hi_exact - 1e-12 <= cs.upper_[0] <= hi_exact + step


def test_batches_and_single_rewards_give_the_same_capital() -> None:
    """Bets are predictable in the arm's own order, however the rewards are grouped."""
    rng = np.random.default_rng(4)
    x = rng.uniform(0, B, 50) * (rng.random(50) < 0.4)
    for bets in ("grapa", "plugin"):
        a, b = BettingCS(3, B, 0.1, grid=64, bets=bets), BettingCS(3, B, 0.1, grid=64, bets=bets)
        a.add(1, x)
        for chunk in np.split(x, [1, 7, 8, 30]):
            b.add(1, chunk)
        np.testing.assert_allclose(a.log_plus, b.log_plus, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(a.log_minus, b.log_minus, rtol=1e-10, atol=1e-12)


def test_a_mixed_batch_equals_each_arm_on_its_own() -> None:
    """``add_many`` with arms interleaved and repeated = one ``add`` per arm, in order."""
    rng = np.random.default_rng(5)
    arms = np.array([2, 0, 2, 1, 0, 2])
    lengths = np.array([3, 1, 0, 4, 2, 5])
    flat = rng.uniform(0, B, lengths.sum()) * (rng.random(lengths.sum()) < 0.5)
    a, b = BettingCS(3, B, 0.1, grid=50), BettingCS(3, B, 0.1, grid=50)
    a.add_many(arms, lengths, flat)
    parts = np.split(flat, np.cumsum(lengths)[:-1])
    for arm in range(3):
        b.add(arm, np.concatenate([p for p, k in zip(parts, arms, strict=True) if k == arm]))
    np.testing.assert_allclose(a.log_plus, b.log_plus, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(a.log_minus, b.log_minus, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(a.t, [3, 4, 8])
    np.testing.assert_array_equal(a.lower_, b.lower_)
    np.testing.assert_array_equal(a.upper_, b.upper_)


def test_grapa_capital_matches_a_hand_computation() -> None:
    """aGRAPA bets of the module docstring for x = (0.2, 0, 0.9) at m = 0.1 and m = 0.6."""
    x = np.array([0.2, 0.0, 0.9])
    _, mu_prev, var_prev, _, _ = running_estimates(x)
    # μ̂_0 = 1/2, σ̂²_0 = 1/4; μ̂_1 = 0.7/2; σ̂²_1 = (0.25 + (0.2 - 0.35)²)/2; μ̂_2 = 0.7/3.
    np.testing.assert_allclose(mu_prev, [0.5, 0.35, 0.7 / 3], rtol=1e-12)
    np.testing.assert_allclose(var_prev[:2], [0.25, 0.2725 / 2], rtol=1e-12)
    m = np.array([0.1, 0.6])
    lp, lm = grapa_bets(mu_prev, var_prev, m)
    kp = km = 1.0
    for i in range(3):
        g = mu_prev[i] - 0.1  # lower side at m = 0.1: bet on x > m, cap c/m = 5
        kp *= 1 + min(max(g / (var_prev[i] + g * g), 0.0), 5.0) * (x[i] - 0.1)
        g = 0.6 - mu_prev[i]  # upper side at m = 0.6: bet on x < m, cap c/(1 - m) = 1.25
        km *= 1 - min(max(g / (var_prev[i] + g * g), 0.0), 1.25) * (x[i] - 0.6)
    assert lp[0, 1] == 0.0 and lm[0, 0] == 0.0  # no bet on the wrong side of μ̂
    assert lm[0, 1] == pytest.approx(0.1 / 0.26)  # g = 0.6 - 0.5, σ̂² + g² = 0.26
    assert lp[0, 0] == pytest.approx(0.4 / 0.41)  # g = 0.5 - 0.1
    cs = BettingCS(1, B, 0.05, grid=2, bets="grapa")  # check the class on the grid m too
    cs.m = m
    cs.log_plus = np.zeros((1, 2))
    cs.log_minus = np.zeros((1, 2))
    cs.add(0, x * B)
    assert cs.log_plus[0, 0] == pytest.approx(math.log(kp), rel=1e-12)
    assert cs.log_minus[0, 1] == pytest.approx(math.log(km), rel=1e-12)
    # hybrid: per reward, the larger of the aGRAPA bet and the plug-in bet of that side
    hy = BettingCS(1, B, 0.05, grid=2)
    hy.m = m
    hy.log_plus = np.zeros((1, 2))
    hy.log_minus = np.zeros((1, 2))
    hy.add(0, x * B)
    lam_lo, _, _ = plugin_bets(x, hy.threshold)
    lam_hi, _, _ = plugin_bets(x, hy.threshold_hi)
    kp = km = 1.0
    for i in range(3):
        g = mu_prev[i] - 0.1
        bet = max(min(max(g / (var_prev[i] + g * g), 0.0), 5.0), min(lam_lo[i], 5.0))
        kp *= 1 + bet * (x[i] - 0.1)
        g = 0.6 - mu_prev[i]
        if g > 0:
            bet = max(min(g / (var_prev[i] + g * g), 1.25), min(lam_hi[i], 1.25))
            km *= 1 - bet * (x[i] - 0.6)
    assert hy.log_plus[0, 0] == pytest.approx(math.log(kp), rel=1e-12)
    assert hy.log_minus[0, 1] == pytest.approx(math.log(km), rel=1e-12)


def test_thresholds_are_the_documented_unions() -> None:
    """``union="lower"``: δ/(2K) for each lower bound, δ/2 for each upper; "both": δ/(2K)."""
    cs = BettingCS(300, B, 0.05)
    assert cs.threshold == pytest.approx(math.log(2 * 300 / 0.05))
    assert cs.threshold_hi == pytest.approx(math.log(2 / 0.05))
    both = BettingCS(300, B, 0.05, union="both")
    assert both.threshold_hi == both.threshold == cs.threshold


def _miss_rate(log_inv_alpha: float, runs: int = 60, K: int = 200, T: int = 300) -> float:
    """Fraction of runs in which some arm's CS excludes its mean at some time (capital at μ)."""
    rng = np.random.default_rng(11)
    success = rng.uniform(0.15, 0.45, K)
    quality = rng.uniform(0.2, 0.8, K)
    arms = ZeroInflatedArms(success, quality, B, 6.0)
    mu = (arms.means / B)[None, :, None]
    x = np.stack([np.stack(arms.pull(np.arange(K), np.full(K, T), rng)) for _ in range(runs)])
    x = x / B  # (runs, K, T)
    lam, _, _ = plugin_bets(x, log_inv_alpha)
    d = x - mu
    kp = np.cumsum(np.log1p(np.minimum(lam, TRUNCATION / mu) * d), axis=-1)
    km = np.cumsum(np.log1p(-np.minimum(lam, TRUNCATION / (1 - mu)) * d), axis=-1)
    miss = (kp.max(axis=-1) >= log_inv_alpha) | (km.max(axis=-1) >= log_inv_alpha)
    return float(miss.any(axis=1).mean())


DELTA = 0.1
K_ARMS = 200


@pytest.mark.parametrize(
    "log_inv_alpha",
    [
        pytest.param(math.log(2 * K_ARMS / DELTA), id="valid"),
        pytest.param(
            math.log(2 / DELTA),
            id="no-union-over-arms",
            marks=pytest.mark.xfail(strict=True, reason="weakened bound must miss"),
        ),
        pytest.param(
            math.log(2 * K_ARMS / DELTA) / 4,
            id="radius-halved",
            marks=pytest.mark.xfail(strict=True, reason="weakened bound must miss"),
        ),
    ],
)
def test_betting_cs_covers_every_arm_at_every_time(log_inv_alpha: float) -> None:
    """60 runs × 200 zero-inflated arms × 300 pulls: some arm's CS misses in ≤ δ of runs.

    The weakened variants (no union over the 200 arms; the threshold cut to a
    quarter, which halves the width ∝ sqrt(log 1/α)) must fail it.
    """
    assert _miss_rate(log_inv_alpha) <= DELTA


def _certificate_miss_rate(
    union: str,
    scale_lo: float = 1.0,
    scale_hi: float = 1.0,
    lo_union: bool = True,
    runs: int = 60,
) -> float:
    """Fraction of runs in which the certificate's event fails, through :class:`BettingCS`.

    60 runs × 200 zero-inflated arms × 300 pulls (δ = 0.1, grid 64), refreshed
    every 5 pulls. The event: every arm's lower bound and the best arm's upper
    bound hold at every refresh (``union="lower"``), or every bound of every
    arm (``"both"``). ``scale_*`` multiply the thresholds (a quarter halves the
    width); ``lo_union=False`` drops the union over arms from the lower bounds.
    """
    K, T, step = K_ARMS, 300, 5
    rng = np.random.default_rng(12)
    arms = ZeroInflatedArms(rng.uniform(0.15, 0.45, K), rng.uniform(0.2, 0.8, K), B, 6.0)
    mu = np.tile(arms.means, runs)
    best = np.tile(np.arange(K) == int(np.argmax(arms.means)), runs)
    cs = BettingCS(runs * K, B, DELTA, grid=64, union=union)
    cs.threshold = scale_lo * (math.log(2 * K / DELTA) if lo_union else math.log(2 / DELTA))
    cs.threshold_hi = scale_hi * (
        math.log(2 * K / DELTA) if union == "both" else math.log(2 / DELTA)
    )
    bad = np.zeros(runs * K, dtype=bool)
    every = np.arange(runs * K)
    for _ in range(T // step):
        x = np.concatenate(arms.pull(np.tile(np.arange(K), runs), np.full(runs * K, step), rng))
        cs.add_many(every, np.full(runs * K, step), x)
        bad |= cs.lower_ > mu
        hi_bad = cs.upper_ < mu
        bad |= hi_bad if union == "both" else hi_bad & best
    return float(bad.reshape(runs, K).any(axis=1).mean())


_WEAK = pytest.mark.xfail(strict=True, reason="weakened bound must miss")


@pytest.mark.parametrize(
    ("union", "kwargs"),
    [
        pytest.param("lower", {}, id="certificate"),  # ("both" is checked per bound above)
        # These two miss in 97 % and 100 % of 60 runs: 12 runs show it at a fifth of the
        # time. The upper bound's halving misses in 22 %, so it keeps all 60.
        pytest.param("lower", {"lo_union": False, "runs": 12}, id="no-union-on-lower", marks=_WEAK),
        pytest.param("lower", {"scale_lo": 0.25, "runs": 12}, id="lower-halved", marks=_WEAK),
        pytest.param("lower", {"scale_hi": 0.25}, id="upper-halved", marks=_WEAK),
    ],
)
@pytest.mark.slow
def test_grapa_cs_holds_where_the_certificate_needs_it(union: str, kwargs: dict) -> None:
    """The shipped aGRAPA CS, end to end through ``add_many``: its event fails in ≤ δ of
    runs; each weakened variant (the union over arms dropped, a width halved) fails it."""
    assert _certificate_miss_rate(union, **kwargs) <= DELTA
