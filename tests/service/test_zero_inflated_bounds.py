"""The zero-inflated CS (P(Q > 0) × the positive part): hand-computed composition, the policy
option, and a coverage test that fails when the bound is weakened."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspbandit.service.policies import make_policy
from graspbandit.service.policies.betting import BettingCS
from graspbandit.service.policies.zero_inflated import ZeroInflatedCS
from graspbandit.service.rewards import ZeroInflatedArms
from graspbandit.workers.errors import ValidationError

B = float(np.sqrt(1.25))


def test_product_of_the_two_confidence_sequences_by_hand() -> None:
    """Rewards (0, 0.5, 0, 0.3, 0.9, 0): the indicator CS sees (0, 1, 0, 1, 1, 0) in [0, 1],
    the positive CS sees (0.5, 0.3, 0.9) in [0, b], each at δ/2; lower = p_lo·q_lo."""
    x = np.array([0.0, 0.5, 0.0, 0.3, 0.9, 0.0])
    z = ZeroInflatedCS(4, B, 0.1, grid=200)
    z.add(2, x[:3])
    z.add_many(np.array([0, 2]), np.array([2, 3]), np.array([0.7, 0.0, 0.3, 0.9, 0.0]))
    p = BettingCS(4, 1.0, 0.05, grid=200)
    p.add(2, [0.0, 1.0, 0.0, 1.0, 1.0, 0.0])
    q = BettingCS(4, B, 0.05, grid=200)
    q.add(2, [0.5, 0.3, 0.9])
    assert z.success.threshold == pytest.approx(math.log(2 * 4 / 0.05))  # δ/2, union over 4
    np.testing.assert_allclose(z.success.log_plus[2], p.log_plus[2], rtol=1e-12)
    np.testing.assert_allclose(z.positive.log_minus[2], q.log_minus[2], rtol=1e-12)
    assert z.lower_[2] == pytest.approx(p.lower_[2] * q.lower_[2], rel=1e-15)
    assert z.upper_[2] == pytest.approx(min(B, p.upper_[2] * q.upper_[2]), rel=1e-15)
    assert z.positive.t.tolist() == [1, 0, 3, 0]  # arm 0: one positive (0.7) of two
    assert z.success.t.tolist() == [2, 0, 6, 0]
    assert z.lower_[1] == 0.0 and z.upper_[1] == B  # untouched arms: trivial interval


def test_intervals_only_shrink_and_state_round_trips() -> None:
    rng = np.random.default_rng(1)
    arms = ZeroInflatedArms(np.array([0.3, 0.2]), np.array([0.4, 0.6]), B, 6.0)
    z = ZeroInflatedCS(2, B, 0.05, grid=100)
    lo_prev, hi_prev = z.lower_.copy(), z.upper_.copy()
    for _ in range(20):
        r = arms.pull(np.array([0, 1]), np.array([16, 16]), rng)
        z.add_many(np.array([0, 1]), np.array([16, 16]), np.concatenate(r))
        assert np.all(z.lower_ >= lo_prev) and np.all(z.upper_ <= hi_prev)
        lo_prev, hi_prev = z.lower_.copy(), z.upper_.copy()
    assert np.all(z.lower_ > 0) and np.all(z.upper_ < B)
    w = ZeroInflatedCS(2, B, 0.05, grid=100)
    w.load_state(z.state())
    np.testing.assert_array_equal(w.success.log_plus, z.success.log_plus)
    np.testing.assert_array_equal(w.lower_, z.lower_)


def test_policy_option_uses_it_and_checkpoints() -> None:
    p = make_policy("lucb_betting", 5, B, seed=0, delta=0.05, zero_inflated=True, grid=64)
    assert isinstance(p.cs_, ZeroInflatedCS) and p.params()["zero_inflated"] is True
    p.update_many(np.array([0, 1]), [np.array([0.0, 0.4, 0.0]), np.array([0.2, 0.0])])
    q = type(p).restore(p.checkpoint())
    np.testing.assert_array_equal(q.lower_, p.lower_)
    assert isinstance(q.cs_, ZeroInflatedCS)
    assert not isinstance(make_policy("eb_tc", 5, B, seed=0).cs_, ZeroInflatedCS)
    with pytest.raises(ValidationError, match="zero_inflated"):
        make_policy("eb_tc", 5, B, seed=0, zero_inflated="yes")


DELTA = 0.1


def _miss_rate(scale: float = 1.0, plugin_success: bool = False) -> float:
    """Fraction of runs whose certificate event fails, through :class:`ZeroInflatedCS`.

    30 runs × 60 zero-inflated arms × 200 pulls (δ = 0.1, grid 32), refreshed
    every 10 pulls. Event: every arm's lower bound and the best arm's upper bound
    hold at every refresh. ``scale`` multiplies all four thresholds (a quarter
    halves each width); ``plugin_success`` combines the positive part's lower
    bound with the observed success rate instead of its lower bound.
    """
    runs, K, T, step = 30, 60, 200, 10
    rng = np.random.default_rng(21)
    arms = ZeroInflatedArms(rng.uniform(0.15, 0.45, K), rng.uniform(0.2, 0.8, K), B, 6.0)
    mu = np.tile(arms.means, runs)
    best = np.tile(np.arange(K) == int(np.argmax(arms.means)), runs)
    z = ZeroInflatedCS(runs * K, B, DELTA, grid=32)
    for cs in (z.success, z.positive):  # each at δ/2, the union over the K arms of a run
        cs.threshold = scale * math.log(2 * K / (DELTA / 2))
        cs.threshold_hi = scale * math.log(2 / (DELTA / 2))
    bad = np.zeros(runs * K, dtype=bool)
    every = np.arange(runs * K)
    for _ in range(T // step):
        x = np.concatenate(arms.pull(np.tile(np.arange(K), runs), np.full(runs * K, step), rng))
        z.add_many(every, np.full(runs * K, step), x)
        lo = z.lower_
        if plugin_success:
            lo = z.success.sx / np.maximum(z.success.t, 1) * z.positive.lower_
        bad |= (lo > mu) | ((z.upper_ < mu) & best)
    return float(bad.reshape(runs, K).any(axis=1).mean())


_WEAK = pytest.mark.xfail(strict=True, reason="weakened bound must miss")


@pytest.mark.parametrize(
    "kwargs",
    [
        pytest.param({}, id="valid"),
        pytest.param({"scale": 0.25}, id="halved", marks=_WEAK),
        pytest.param({"plugin_success": True}, id="plug-in-success-rate", marks=_WEAK),
    ],
)
def test_zero_inflated_cs_holds_where_the_certificate_needs_it(kwargs: dict) -> None:
    """The shipped bound's event fails in ≤ δ of runs; each weakened variant fails it."""
    assert _miss_rate(**kwargs) <= DELTA
