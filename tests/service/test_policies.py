"""Policies: batching and in-flight accounting, any-order results, checkpoint/restore, answers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graspbandit.service.policies import (
    DEFAULT_POLICY,
    Policy,
    make_policy,
    policy_names,
    restore_policy,
)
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


def _drive(
    policy: Policy,
    arms: ZeroInflatedArms,
    pulls: int,
    rng: np.random.Generator,
    batch: int = 8,
    shuffle: bool = True,
) -> list[np.ndarray]:
    """Ask for batches, keep a few outstanding, deliver results in random order."""
    outstanding: list[tuple[int, np.ndarray]] = []
    asked: list[np.ndarray] = []
    done = 0
    while done < pulls:
        acts = policy.actions(batch)
        asked.append(acts)
        for arm, count in acts.tolist():
            outstanding.append((arm, arms.pull([arm], [count], rng)[0]))
        if acts.shape[0] == 0 and not outstanding:
            break  # nothing asked and nothing to wait for
        if shuffle:
            rng.shuffle(outstanding)
        # A policy that asks for nothing is waiting for results: deliver them all.
        keep = int(rng.integers(0, 3)) if shuffle and acts.shape[0] else 0
        while len(outstanding) > keep:
            arm, r = outstanding.pop()
            policy.update(arm, r) if len(r) == 1 else policy.update_many([arm], [r])
            done += len(r)
    for arm, r in outstanding:
        policy.update(arm, r)
    return asked


def test_registry_has_the_api_names() -> None:
    assert set(ALL) <= set(policy_names())
    assert DEFAULT_POLICY in policy_names()
    with pytest.raises(ValidationError) as err:
        make_policy("greedy", 3, B)
    assert err.value.field == "policy"


@pytest.mark.parametrize(
    "kwargs",
    [
        {"delta": 0.0},
        {"delta": 1.0},
        {"epsilon": -1.0},
        {"epsilon_rel": 1.0},
        {"recommend": "best"},
        {"exponent": 1.0},
    ],
)
def test_bad_parameters_name_their_field(kwargs: dict) -> None:
    with pytest.raises(ValidationError) as err:
        make_policy("lucb", 3, B, **kwargs)
    assert err.value.field.startswith("policy.")


def test_bad_policy_specific_parameters() -> None:
    with pytest.raises(ValidationError):
        make_policy("successive_elimination", 3, B, n_init=1)
    with pytest.raises(ValidationError):
        make_policy("top_two_thompson", 3, B, beta=1.0)
    with pytest.raises(ValidationError):
        make_policy("top_two_thompson", 3, B, prior="flat")
    with pytest.raises(ValidationError):
        make_policy("sequential_halving", 3, B, budget=0)


@pytest.mark.parametrize("name", ALL)
def test_actions_respect_the_request_and_are_counted_in_flight(name: str) -> None:
    p = make_policy(name, 12, B, seed=0)
    total = 0
    for request in (1, 5, 16, 3):
        acts = p.actions(request)
        assert acts.shape[1] == 2 and acts.dtype == np.int64
        assert acts[:, 1].sum() <= request and (acts[:, 1] >= 1).all()
        assert np.unique(acts[:, 0]).size == acts.shape[0]
        total += int(acts[:, 1].sum())
    assert p.total_in_flight == total
    assert p.actions(0).shape == (0, 2)


@pytest.mark.parametrize("name", ALL)
def test_concurrent_requests_spread_over_arms(name: str) -> None:
    """Four workers asking at once, before any result, get different arms."""
    p = make_policy(name, 8, B, seed=0)
    picks = [int(p.actions(1)[0, 0]) for _ in range(8)]
    assert sorted(picks) == list(range(8))


def test_in_flight_spreads_after_initialisation(arms20: ZeroInflatedArms) -> None:
    for name in ("lucb", "top_two_thompson"):
        p = make_policy(name, arms20.num_arms, B, seed=1)
        _drive(p, arms20, 400, np.random.default_rng(0))
        picks = {int(p.actions(1)[0, 0]) for _ in range(6)}
        assert len(picks) >= 2, name


def test_release_forgets_lost_pulls() -> None:
    p = make_policy("uniform", 4, B, seed=0)
    acts = p.actions(4)
    for arm, count in acts.tolist():
        p.release(arm, count)
    assert p.total_in_flight == 0
    p.release(0, 5)  # more than in flight: clipped at zero
    assert p.in_flight_[0] == 0


def test_results_nobody_asked_for_are_accepted() -> None:
    p = make_policy("uniform", 3, B, seed=0)
    p.update(1, [0.2, 0.4])
    assert p.pulls_[1] == 2 and p.in_flight_[1] == 0


@pytest.mark.parametrize("name", ALL)
def test_out_of_order_delayed_results_are_all_recorded(name: str, arms20: ZeroInflatedArms) -> None:
    p = make_policy(name, arms20.num_arms, B, seed=3)
    asked = _drive(p, arms20, 600, np.random.default_rng(4))
    handed_out = int(sum(a[:, 1].sum() for a in asked))
    assert p.total_pulls == handed_out
    assert p.total_in_flight == 0


@pytest.mark.parametrize("name", ALL)
def test_checkpoint_restore_is_bit_for_bit(name: str, arms20: ZeroInflatedArms) -> None:
    """Run, checkpoint through JSON, restore, continue both: same pulls, same answer, same state."""
    p = make_policy(name, arms20.num_arms, B, seed=5, epsilon_rel=0.1)
    _drive(p, arms20, 700, np.random.default_rng(6))
    p.actions(5)  # pulls in flight at checkpoint time travel with it
    q = restore_policy(json.loads(json.dumps(p.checkpoint())))
    assert type(q) is type(p)
    ra, rb = np.random.default_rng(7), np.random.default_rng(7)
    for step in range(60):
        n = 1 + step % 7
        a, b = p.actions(n), q.actions(n)
        np.testing.assert_array_equal(a, b)
        for arm, count in a.tolist():
            p.update_many([arm], arms20.pull([arm], [count], ra))
            q.update_many([arm], arms20.pull([arm], [count], rb))
        assert p.recommendation() == q.recommendation()
        assert p.confidence_reached() == q.confidence_reached()
    assert p.checkpoint() == q.checkpoint()


def test_restore_rejects_malformed_checkpoints() -> None:
    ckpt = make_policy("uniform", 3, B).checkpoint()
    with pytest.raises(ValidationError):
        restore_policy({**ckpt, "version": 99})
    with pytest.raises(ValidationError):
        restore_policy({**ckpt, "policy": "nope"})
    bad = json.loads(json.dumps(ckpt))
    bad["state"]["pulls"] = [0, 0]
    with pytest.raises(ValidationError):
        restore_policy(bad)
    with pytest.raises(ValidationError):
        Policy.restore({"policy": "uniform"})


@pytest.mark.parametrize("name", ALL)
def test_seeded_policies_are_reproducible(name: str, arms20: ZeroInflatedArms) -> None:
    runs = []
    for seed in (11, 11, 12):
        p = make_policy(name, arms20.num_arms, B, seed=seed)
        asked = _drive(p, arms20, 500, np.random.default_rng(0), shuffle=False)
        runs.append(np.concatenate(asked))
    np.testing.assert_array_equal(runs[0], runs[1])
    if name != "sequential_halving":  # its pulls are deterministic until ties
        assert runs[0].shape != runs[2].shape or not np.array_equal(runs[0], runs[2])


@pytest.mark.parametrize("name", ALL)
def test_zero_inflated_instance_best_arm_is_found(name: str) -> None:
    """A known best arm (E[Q] 1.5× the runner-up, failures common) is named in most runs."""
    hits = 0
    for seed in range(6):
        arms = ZeroInflatedArms.random(15, np.random.default_rng(100 + seed), best_gap=0.5)
        p = make_policy(name, arms.num_arms, B, seed=seed)
        _drive(p, arms, 6000, np.random.default_rng(seed), batch=32)
        hits += p.recommendation() == int(np.argmax(arms.means))
    assert hits >= 5


def test_paper_elimination_discards_the_best_arm_valid_elimination_does_not() -> None:
    """Best arm fails half the time; with n_init = 2 its two first pulls are both 0 in a
    quarter of the runs, σ̂ = 0, and the paper's rule drops it on the spot."""
    success = np.array([0.5, 1.0, 1.0, 1.0])
    quality = np.array([0.8, 0.3, 0.25, 0.2])  # E[Q] = 0.4, 0.3, 0.25, 0.2
    arms = ZeroInflatedArms(success, quality, B, 200.0)
    lost = {"successive_elimination": 0, "anytime_elimination": 0}
    runs = 300
    for seed in range(runs):
        for name in lost:
            p = make_policy(name, 4, B, seed=seed)
            _drive(p, arms, 40, np.random.default_rng(seed), batch=4, shuffle=False)
            lost[name] += not p.active_[0]
    assert lost["successive_elimination"] / runs > 0.15
    assert lost["anytime_elimination"] == 0


@pytest.mark.parametrize("name", ["anytime_elimination", "lucb", "uniform"])
def test_fixed_confidence_answers_are_right(name: str, easy5: ZeroInflatedArms) -> None:
    """Stopping on the valid bounds: ε-good (relative ε = 0.5) in every run."""
    best = easy5.means.max()
    for seed in range(4):
        p = make_policy(name, 5, B, seed=seed, epsilon_rel=0.5, delta=0.1)
        rng = np.random.default_rng(seed)
        pulls = 0
        while not p.confidence_reached():
            acts = p.actions(64)
            p.update_many(acts[:, 0], easy5.pull(acts[:, 0], acts[:, 1], rng))
            pulls += int(acts[:, 1].sum())
            assert pulls < 200_000
        assert easy5.means[p.recommendation()] >= 0.5 * best


def test_certified_arm_becomes_the_recommendation() -> None:
    p = make_policy("uniform", 3, 1.0, seed=0, epsilon=0.05)
    p.update(0, np.full(4000, 0.9))
    p.update(1, np.full(4000, 0.1))
    p.update(2, np.full(4000, 0.1))
    assert p.confidence_reached()
    assert p.certified_ == 0 and p.recommendation() == 0


def test_paper_elimination_has_no_confidence_target() -> None:
    p = make_policy("successive_elimination", 3, 1.0, seed=0, epsilon=0.5)
    p.update_many([0, 1, 2], [np.full(100, 0.9), np.zeros(100), np.zeros(100)])
    assert not p.valid_bounds and not p.confidence_reached()
    assert p.num_active == 1


def test_recommendation_rules() -> None:
    p = make_policy("uniform", 3, 1.0, seed=0)
    p.update(0, [1.0])  # one lucky pull
    p.update(1, np.full(400, 0.6))  # well measured
    p.update(2, np.full(800, 0.5))  # most pulled
    assert p.recommendation("mean") == 0
    assert p.recommendation("lcb") == 1
    assert p.recommendation("most_pulled") == 2
    assert p.top_k(2, "mean").tolist() == [0, 1]
    assert p.recommendation() == 0  # uniform's default rule is "mean"


def test_lcb_ties_fall_back_to_the_mean() -> None:
    p = make_policy("uniform", 3, 1.0, seed=0, recommend="lcb")
    p.update_many([0, 1, 2], [[0.1, 0.2], [0.5, 0.6], [0.3, 0.2]])
    assert (p.lower_ == 0).all()
    assert p.recommendation() == 1


def test_sequential_halving_keeps_its_budget_and_halves() -> None:
    arms = ZeroInflatedArms(np.ones(8), np.linspace(0.1, 0.8, 8), B, 400.0)
    p = make_policy("sequential_halving", 8, B, seed=0, budget=240)
    rng = np.random.default_rng(0)
    sizes = []
    while p.num_active > 1:
        acts = p.actions(7)
        p.update_many(acts[:, 0], arms.pull(acts[:, 0], acts[:, 1], rng))
        sizes.append(p.num_active)
        assert p.total_pulls + p.total_in_flight <= 240
    assert {4, 2, 1} <= set(sizes) and sizes == sorted(sizes, reverse=True)
    assert p.recommendation() == 7


def test_sequential_halving_doubling_restarts_from_all_arms() -> None:
    arms = ZeroInflatedArms(np.ones(4), np.array([0.1, 0.2, 0.3, 0.4]), B, 400.0)
    p = make_policy("sequential_halving", 4, B, seed=0, initial_budget=16)
    rng = np.random.default_rng(0)
    for _ in range(30):
        acts = p.actions(4)
        p.update_many(acts[:, 0], arms.pull(acts[:, 0], acts[:, 1], rng))
    assert p.phase_ >= 2 and p.num_active >= 1
    assert p.recommendation() == 3


def test_thompson_candidates_hold_every_arm_that_can_win() -> None:
    arms = ZeroInflatedArms(np.full(10, 0.6), np.linspace(0.1, 0.3, 10), B, 10.0)
    p = make_policy("top_two_thompson", 10, B, seed=2)
    rng = np.random.default_rng(3)
    for arm in range(10):
        p.update(arm, arms.pull([arm], [400 if arm < 7 else 4000], rng)[0])
    cand = p.candidates()
    assert 9 in cand and cand.size < 10
    act = np.flatnonzero(p.active_)
    m, sd = p.posterior(act)
    theta = m + sd * np.random.default_rng(4).standard_normal((20_000, act.size))
    assert set(act[np.argmax(theta, axis=1)].tolist()) <= set(cand.tolist())


def test_thompson_without_candidates_is_exhaustive(arms20: ZeroInflatedArms) -> None:
    p = make_policy("top_two_thompson", arms20.num_arms, B, seed=2, candidate_refresh=0)
    _drive(p, arms20, 800, np.random.default_rng(3))
    np.testing.assert_array_equal(p.candidates(), np.flatnonzero(p.active_))
    assert p.recommendation() == int(np.argmax(arms20.means))
