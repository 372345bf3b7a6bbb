"""eb_tc and lucb_betting: certified answers on a tight instance, pulls in flight, checkpoints."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graspbandit.service.policies import make_policy, restore_policy
from graspbandit.service.rewards import ZeroInflatedArms

B = float(np.sqrt(1.25))


def _tight() -> ZeroInflatedArms:
    """8 zero-inflated arms; only arm 0 (E[Q] = 0.160) is 3 %-good: arm 1 has 0.150."""
    success = np.array([0.40, 0.375, 0.30, 0.35, 0.25, 0.30, 0.20, 0.30])
    quality = np.array([0.40, 0.40, 0.40, 0.30, 0.40, 0.25, 0.30, 0.10])
    return ZeroInflatedArms(success, quality, B, 6.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["eb_tc", "lucb_betting"])
def test_tight_epsilon_certificates_name_the_one_good_arm(name: str) -> None:
    """ε_rel = 3 %: a certificate for any arm but 0 would be wrong; 5 seeds, all must stop."""
    arms = _tight()
    assert arms.means[1] < 0.97 * arms.means[0]
    for seed in range(5):
        rng = np.random.default_rng(seed)
        p = make_policy(name, arms.num_arms, B, seed=seed, delta=0.05, epsilon_rel=0.03)
        t = 0
        while not p.confidence_reached() and t < 400_000:
            acts = p.actions(64)
            p.update_many(acts[:, 0], arms.pull(acts[:, 0], acts[:, 1], rng))
            t += int(acts[:, 1].sum())
        assert p.confidence_reached(), f"seed {seed}: no certificate after {t} pulls"
        assert p.recommendation() == 0, f"seed {seed}: certified arm {p.recommendation()}"
        assert p.lower_[0] <= arms.means[0] <= p.upper_[0]


def test_eb_tc_spreads_a_request_and_concurrent_requests() -> None:
    """Virtual pulls: a request of 64 goes to several arms; a second request differs."""
    arms = _tight()
    rng = np.random.default_rng(0)
    p = make_policy("eb_tc", 8, B, seed=0, epsilon_rel=0.1)
    for _ in range(20):
        acts = p.actions(16)
        p.update_many(acts[:, 0], arms.pull(acts[:, 0], acts[:, 1], rng))
    a1 = p.actions(64)
    assert a1.shape[0] >= 2 and int(a1[:, 1].sum()) == 64
    a2 = p.actions(8)
    assert int(a2[:, 1].sum()) == 8
    assert p.in_flight_.sum() == 72


@pytest.mark.parametrize("name", ["eb_tc", "lucb_betting"])
def test_checkpoint_resumes_bit_for_bit(name: str) -> None:
    arms = _tight()
    rng = np.random.default_rng(1)
    p = make_policy(name, 8, B, seed=3, epsilon_rel=0.05, grid=64)
    for _ in range(10):
        acts = p.actions(32)
        p.update_many(acts[:, 0], arms.pull(acts[:, 0], acts[:, 1], rng))
    out = p.actions(16)  # in flight at checkpoint time
    q = restore_policy(json.loads(json.dumps(p.checkpoint())))
    res = arms.pull(out[:, 0], out[:, 1], rng)
    for pol in (p, q):
        pol.update_many(out[:, 0], res)
    for _ in range(5):
        a, b = p.actions(16), q.actions(16)
        np.testing.assert_array_equal(a, b)
        res = arms.pull(a[:, 0], a[:, 1], rng)
        p.update_many(a[:, 0], res)
        q.update_many(b[:, 0], res)
    np.testing.assert_array_equal(p.lower_, q.lower_)
    np.testing.assert_array_equal(p.upper_, q.upper_)
    np.testing.assert_array_equal(p.cs_.log_plus, q.cs_.log_plus)


def test_one_arm_and_batch_paths_agree() -> None:
    arms = _tight()
    rng = np.random.default_rng(2)
    x = arms.pull(np.arange(8), np.full(8, 5), rng)
    p = make_policy("eb_tc", 8, B, seed=0, grid=64)
    q = make_policy("eb_tc", 8, B, seed=0, grid=64)
    p.update_many(np.arange(8), x)
    for i in range(8):
        q.update(i, x[i])
    np.testing.assert_allclose(p.lower_, q.lower_, rtol=1e-12)
    np.testing.assert_allclose(p.upper_, q.upper_, rtol=1e-12)


def test_bad_rewards_leave_the_capital_untouched() -> None:
    p = make_policy("eb_tc", 3, B, seed=0, grid=32)
    with pytest.raises(Exception, match="rewards"):
        p.update_many([0, 1], [[0.1], [5.0]])
    assert not p.cs_.log_plus.any() and p.cs_.t.sum() == 0
