"""Arms not yet available (issue #15 item 2): withheld arms are never handed out or named."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graspbandit.service.policies import make_policy, restore_policy
from graspbandit.service.rewards import ZeroInflatedArms
from graspbandit.workers.errors import ValidationError

B = float(np.sqrt(1.25))
ALL = [
    "uniform",
    "successive_elimination",
    "anytime_elimination",
    "lucb",
    "top_two_thompson",
    "sequential_halving",
]


def _feed(policy, arms: ZeroInflatedArms, acts: np.ndarray, rng: np.random.Generator) -> None:
    if acts.shape[0]:
        rewards = arms.pull(acts[:, 0], acts[:, 1], rng)
        policy.update_many(acts[:, 0], rewards)


@pytest.mark.parametrize("name", ALL)
def test_withheld_arms_are_never_pulled_or_named(name: str, arms20: ZeroInflatedArms) -> None:
    rng = np.random.default_rng(3)
    p = make_policy(name, 20, B, seed=1)
    assert p.available_.all()  # the default: nothing changes for existing callers
    p.withhold(range(20))
    assert p.actions(64).shape == (0, 2)  # nothing pullable yet: wait, pull nothing
    ready = [3, 7, 11]
    p.make_available(ready)
    for _ in range(30):
        acts = p.actions(64)
        assert set(acts[:, 0].tolist()) <= set(ready)
        _feed(p, arms20, acts, rng)
        assert p.recommendation() in ready
        assert set(p.top_k(5).tolist()[:3]) <= set(ready)
    assert p.pulls_[ready].min() > 0
    assert p.pulls_.sum() == p.pulls_[ready].sum()
    p.make_available(range(20))  # the rest arrive: every arm gets pulled
    for _ in range(40):
        _feed(p, arms20, p.actions(64), rng)
    assert p.pulls_.min() > 0


@pytest.mark.parametrize("name", ALL)
def test_results_of_withheld_arms_are_kept(name: str) -> None:
    p = make_policy(name, 6, B, seed=0)
    acts = p.actions(6)
    p.withhold([int(acts[0, 0])])  # withheld while its pulls are out
    p.update_many(acts[:, 0], [np.full(c, 0.5) for c in acts[:, 1]])
    assert p.pulls_[acts[0, 0]] == acts[0, 1]
    assert p.total_in_flight == 0
    assert p.recommendation() != int(acts[0, 0]) or p.available_[acts[0, 0]]


def test_recommendation_is_an_available_pulled_arm() -> None:
    p = make_policy("top_two_thompson", 5, B, seed=0)
    p.withhold([0, 1, 2, 3])
    p.update(0, [1.0])  # prior data for a withheld arm: not named while withheld
    p.make_available([4])
    acts = p.actions(3)
    assert acts[:, 0].tolist() == [4]
    p.update_many(acts[:, 0], [np.full(int(acts[0, 1]), 0.1)])
    assert p.recommendation() == 4
    p.make_available([0])
    assert p.recommendation() == 0


@pytest.mark.parametrize("name", ALL)
def test_availability_survives_checkpoint_restore(name: str, arms20: ZeroInflatedArms) -> None:
    rng = np.random.default_rng(5)
    p = make_policy(name, 20, B, seed=2)
    p.withhold(range(10, 20))
    for _ in range(5):
        _feed(p, arms20, p.actions(16), rng)
    q = restore_policy(json.loads(json.dumps(p.checkpoint())))
    assert q.available_.tolist() == p.available_.tolist()
    for _ in range(5):
        a, b = p.actions(16), q.actions(16)
        assert a.tolist() == b.tolist()
        assert (a[:, 0] < 10).all()
        r = arms20.pull(a[:, 0], a[:, 1], rng)
        p.update_many(a[:, 0], r)
        q.update_many(a[:, 0], r)
    old = p.checkpoint()
    del old["state"]["available"]  # a checkpoint from before availability: all available
    assert restore_policy(old).available_.all()


def test_bad_arm_indices_name_the_field() -> None:
    p = make_policy("uniform", 4, B)
    with pytest.raises(ValidationError, match="arms"):
        p.make_available([4])
    with pytest.raises(ValidationError, match="arms"):
        p.withhold([-1])
    with pytest.raises(ValidationError, match="arms"):
        p.withhold([0.5])
