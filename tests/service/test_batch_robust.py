"""Batch-robust answers (SPEC §6 "Batching", issue #15 item 1): the real Coordinator at the
service's batch sizes, two batches in flight, 300 zero-inflated arms, 30 pulls per arm; and
the per-arm force-closure count (item 4) against a brute-force count of what the job drew."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest

from graspbandit.service.coordinator import JobConfig, make_job_policy, run_job
from graspbandit.service.policies import (
    Policy,
    arm_table,
    make_policy,
    policy_names,
    restore_policy,
)
from graspbandit.service.policies.stats import force_closure
from graspbandit.service.rewards import ZeroInflatedArms
from graspbandit.service.sampling import LocalSampler

K = 300
BUDGET = 30 * K


def _instance(seed: int) -> ZeroInflatedArms:
    return ZeroInflatedArms.random(K, np.random.default_rng(100 + seed), best_gap=0.3)


class InlineSampler:
    """The Sampler protocol over synthetic arms, evaluated inline (no thread hop), so that a
    9,000-batch job at batch size 1 runs in seconds; rewards depend only on the batch seed."""

    preferred_batch_size = None

    def __init__(self, arms: ZeroInflatedArms) -> None:
        self.arms = arms
        self.num_arms = arms.num_arms
        self.reward_bound = arms.reward_bound

    async def sample(self, arms: np.ndarray, pulls: np.ndarray, seed: int) -> list[np.ndarray]:
        await asyncio.sleep(0)
        return self.arms.pull(arms, pulls, np.random.default_rng(seed))


def _run(arms: ZeroInflatedArms, batch: int, seed: int, policy: str = "top_two_thompson"):
    cfg = JobConfig(seed=seed, budget=BUDGET, batch_size=batch, max_in_flight=2)
    sampler = InlineSampler(arms) if batch < 64 else LocalSampler(arms)
    return asyncio.run(run_job(make_job_policy(policy, sampler, cfg), sampler, cfg))


@pytest.mark.slow
@pytest.mark.parametrize("batch", [1, 256, 1024, 4096])
def test_default_policy_names_a_near_best_well_pulled_arm(batch: int) -> None:
    regrets, pulls = [], []
    for seed in range(3 if batch == 1 else 6):  # batch 1 is 9,000 coordinator round trips
        arms = _instance(seed)
        final = _run(arms, batch, seed)
        assert final.samples == BUDGET
        best = float(arms.means.max())
        rec = final.recommendation
        regrets.append((best - float(arms.means[rec.arm])) / best)
        pulls.append(rec.pulls)
    # Never a barely pulled arm (before #15, batch 1,024 and 4,096 named arms with 1-43 pulls).
    assert min(pulls) >= 10, pulls
    # Near-best: mean simple regret within 10 % of the best E[Q] (uniform: 0-4 % here).
    assert float(np.mean(regrets)) <= 0.10, regrets


def test_a_batch_does_not_pile_onto_the_leader() -> None:
    arms = _instance(0)
    rng = np.random.default_rng(0)
    p = make_policy("top_two_thompson", K, arms.reward_bound, seed=0)
    acts = p.actions(K)  # the initial pulls
    p.update_many(acts[:, 0], arms.pull(acts[:, 0], acts[:, 1], rng))
    first = p.actions(1024)
    second = p.actions(1024)  # a second batch in flight, nothing back yet
    assert int(first[:, 1].sum()) == 1024 and int(second[:, 1].sum()) == 1024
    # Past its cap (in flight <= max(1, batch_share · completed pulls), batch_share = 16)
    # an arm only gets the even water-filled remainder, so no arm takes more than a few
    # dozen pulls of the 2,048, not ~half.
    over = p.in_flight_ - _cap(p)
    assert int(over.max()) <= 2048 // K + 1
    assert int(p.in_flight_.max()) <= 16 + 2048 // K + 1


def _cap(p: Policy) -> np.ndarray:
    """Each arm's in-flight cap: max(1, share · completed pulls)."""
    share = getattr(p, "batch_share", None) or p.in_flight_share or 1.0
    return np.maximum(1, np.floor(share * p.pulls_).astype(np.int64))


BATCHES = (256, 1024, 4096, 65536)  # local, Ray plans, and the largest Ray long-job size


@pytest.mark.parametrize("name", [n for n in policy_names() if n != "sequential_halving"])
def test_no_policy_piles_a_frozen_batch_onto_one_arm(name: str) -> None:
    """Two 1,024-pull batches out and nothing back: no arm gets more in flight than its cap
    (max(1, share · completed pulls): share 1, top_two_thompson's batch_share 16) plus an
    even share of the active set's top half. Before the generalised cap, eb_tc gave its
    leader (2 pulls) about 1,000 of them. (sequential_halving follows its own schedule:
    the next test.)"""
    arms = _instance(0)
    rng = np.random.default_rng(0)
    p = make_policy(name, K, arms.reward_bound, seed=0)
    every = np.arange(K)
    p.update_many(every, arms.pull(every, np.full(K, 2), rng))  # prior data: 2 pulls each
    first, second = p.actions(1024), p.actions(1024)
    assert int(first[:, 1].sum()) + int(second[:, 1].sum()) == 2048, name
    # Elimination and halving may have shrunk the active set, and halving speculates on its
    # top half: an even share of the top half of the active set is no pile.
    over = p.in_flight_ - _cap(p)
    limit = 2048 // max(1, p.num_active // 2) + 1
    assert int(over.max()) <= limit, (name, int(p.in_flight_.max()))


def _halving_schedule(p: Policy, means: np.ndarray) -> np.ndarray:
    """Each active arm's target if the ranking by ``means`` held for the rest of the phase:
    the top half to the next round's target, the top quarter to the one after, ..."""
    act = np.flatnonzero(p.active_)
    order = act[np.argsort(-means[act], kind="stable")]
    target = np.zeros(p.num_arms, dtype=np.int64)
    size, t = act.size, p.target_
    target[act] = t
    while size > 1:
        size = -(-size // 2)
        t += p._increment(size)
        target[order[:size]] = t
    return target


@pytest.mark.parametrize("batch", [1024, 4096])
def test_halving_speculates_its_own_schedule_on_the_likely_survivors(batch: int) -> None:
    """Sequential halving, two batches out past a closed round: the pulls go to the rounds
    ahead, by current mean (the top half to the next round's target, the top quarter to the
    one after, ...), so no arm is pulled past the target its rank would reach and a better
    ranked arm never gets fewer. Before #15 it spread them evenly over the top half, so a
    round closed only one batch cycle after the last, and stapler needed 2.1x the samples
    at 4,096 (docs/benchmarks.md)."""
    arms = _instance(0)
    rng = np.random.default_rng(0)
    p = make_policy("sequential_halving", K, arms.reward_bound, seed=0)
    every = np.arange(K)
    p.update_many(every, arms.pull(every, np.full(K, 2), rng))  # round 0 closed
    means = p.means_.copy()
    first, second = p.actions(batch), p.actions(batch)
    assert int(first[:, 1].sum()) + int(second[:, 1].sum()) == 2 * batch
    virtual = p.pulls_ + p.in_flight_
    cap = _halving_schedule(p, means)
    act = np.flatnonzero(p.active_)
    # Ties in the mean are broken at random, so the cap is checked against the best arm
    # of each tie: no arm past the deepest target any arm of its mean may reach.
    tie_cap = {m: int(cap[act][means[act] == m].max()) for m in np.unique(means[act])}
    deep = np.array([tie_cap[m] for m in means[act]])
    spare = 2 * batch - int(np.clip(cap - p.pulls_, 0, None)[act].sum())
    if spare <= 0:  # the schedule takes the whole request: nothing past it
        assert (virtual[act] <= deep).all()
    assert int(np.flatnonzero(~p.active_).size) == 0 or int(p.in_flight_[~p.active_].sum()) == 0
    # Better ranked, never fewer (up to one pull of water-filling and random tie-breaks).
    top = act[np.argsort(-means[act], kind="stable")]
    strict = np.diff(means[top]) < 0  # a strictly lower mean follows
    assert (virtual[top][:-1][strict] + 1 >= virtual[top][1:][strict]).all()
    # And deeper than an even spread over the top half: the leaders reach later rounds.
    assert int(virtual.max()) > 2 * batch // (act.size // 2) + 2


def _budget(batch: int) -> int:
    return max(BUDGET, 4 * batch)  # long-job batches: four of them, two informed


@pytest.mark.slow
@pytest.mark.parametrize("batch", BATCHES)
@pytest.mark.parametrize("name", policy_names())
def test_every_policy_names_a_near_best_well_pulled_arm_at_the_service_batch_sizes(
    name: str, batch: int
) -> None:
    """The real Coordinator, two batches in flight, every policy at each service batch size.
    Before the cap and the heap, lucb and lucb_betting named arms with 2 pulls at 1,024 and
    4,096 (regret up to 0.79 of the best E[Q]) and eb_tc one with 15."""
    regrets, pulls = [], []
    for seed in range(3 if batch <= 4096 else 1):
        arms = _instance(seed)
        budget = _budget(batch)
        cfg = JobConfig(seed=seed, budget=budget, batch_size=batch, max_in_flight=2)
        sampler = LocalSampler(arms)
        policy = make_job_policy(name, sampler, cfg)
        final = asyncio.run(run_job(policy, sampler, cfg))
        assert final.samples == budget or policy.num_active == 1, (name, final.samples)
        best = float(arms.means.max())
        rec = final.recommendation
        regrets.append((best - float(arms.means[rec.arm])) / best)
        pulls.append(rec.pulls)
    assert min(pulls) >= 10, (name, pulls)
    if name != "successive_elimination":  # the paper's normal intervals: wrong at batch 1 too
        assert float(np.mean(regrets)) <= 0.10, (name, regrets)


def test_the_cap_leaves_one_pull_at_a_time_unchanged() -> None:
    """A rule asked for one pull at a time chooses exactly as without the cap."""
    arms = _instance(1)
    seqs = []
    for share in (None, 1.0):
        Policy.in_flight_share = share
        try:
            rng = np.random.default_rng(2)
            p = make_policy("eb_tc", K, arms.reward_bound, seed=3)
            picks = []
            for _ in range(600):
                a = int(p.actions(1)[0, 0])
                picks.append(a)
                p.update(a, arms.pull(np.array([a]), np.array([1]), rng)[0])
            seqs.append(picks)
        finally:
            Policy.in_flight_share = 1.0
    assert seqs[0] == seqs[1]


@pytest.mark.parametrize("name", ["top_two_thompson", "lucb", "lucb_betting", "eb_tc"])
def test_shrunk_rule_prefers_the_supported_arm(name: str) -> None:
    """The adaptive policies (uneven pulls) name their arm by ``shrunk``: one lucky pull does
    not outrank 400 good ones (under ``mean``, their default before, it did)."""
    p = make_policy(name, 3, float(np.sqrt(1.25)), seed=0)
    rng = np.random.default_rng(1)
    p.update(0, np.where(rng.random(400) < 0.5, 0.6, 0.0))  # E ≈ 0.30 over 400 pulls
    p.update(1, [0.9])  # one lucky pull
    p.update(2, np.where(rng.random(400) < 0.3, 0.5, 0.0))  # E ≈ 0.15
    assert p.recommendation("mean") == 1  # the old default names the lucky arm
    assert p.recommendation() == 0  # the default (shrunk) does not
    s = p.shrunk_means()
    assert abs(s[0] - p.means_[0]) < 0.03  # a well-pulled arm keeps (nearly) its own mean


class RecordingSampler(InlineSampler):
    """Keeps every reward it returns, for a brute-force count."""

    def __init__(self, arms: ZeroInflatedArms) -> None:
        super().__init__(arms)
        self.seen: list[tuple[np.ndarray, list[np.ndarray]]] = []

    async def sample(self, arms: np.ndarray, pulls: np.ndarray, seed: int) -> list[np.ndarray]:
        out = await super().sample(arms, pulls, seed)
        self.seen.append((np.asarray(arms).copy(), out))
        return out


def test_force_closure_count_is_the_brute_force_count_and_survives_restore() -> None:
    arms = ZeroInflatedArms.random(12, np.random.default_rng(3))
    sampler = RecordingSampler(arms)
    cfg = JobConfig(seed=4, budget=600, batch_size=37, max_in_flight=2)
    policy = make_job_policy("top_two_thompson", sampler, cfg)
    final = asyncio.run(run_job(policy, sampler, cfg))
    positives = np.zeros(12, dtype=np.int64)
    for batch_arms, rewards in sampler.seen:
        for a, r in zip(batch_arms.tolist(), rewards, strict=True):
            positives[a] += int(np.count_nonzero(r > 0))
    table = policy.arm_table()
    assert table["positives"] == positives.tolist()
    assert table["fc_pulls"] == table["pulls"]
    rec = final.recommendation
    assert (rec.positives, rec.fc_pulls) == (int(positives[rec.arm]), rec.pulls)
    ck = json.loads(json.dumps(policy.checkpoint()))
    again = restore_policy(ck)
    assert again.stats_.positives.tolist() == positives.tolist()
    # A checkpoint from before the count: restored as unknown (0 of 0 counted), then counted
    # afresh from the pulls that follow; the reward statistics are untouched.
    for key in ("positives", "fc_pulls"):
        del ck["state"][key]
    assert arm_table(ck)["fc_pulls"] == [0] * 12
    old = restore_policy(ck)
    assert old.stats_.fc_pulls.sum() == 0 and old.pulls_.tolist() == policy.pulls_.tolist()
    old.update(0, [0.0, 0.3, 0.2])
    assert (old.stats_.positives[0], old.stats_.fc_pulls[0]) == (2, 3)
    assert force_closure(0, 0) == (None, None)
    p, (lo, hi) = force_closure(2, 3)
    assert p == 2 / 3 and lo < p < hi


class SendLog(InlineSampler):
    """Records each batch as it is sent, with the policy's state at that moment."""

    def __init__(self, arms: ZeroInflatedArms) -> None:
        super().__init__(arms)
        self.policy: Policy | None = None
        self.sent: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]] = []

    async def sample(self, arms: np.ndarray, pulls: np.ndarray, seed: int) -> list[np.ndarray]:
        p = self.policy
        assert p is not None
        state = (p.pulls_.copy(), p.means_.copy(), bool(getattr(p, "initialised_", True)))
        self.sent.append((np.asarray(arms).copy(), np.asarray(pulls).copy(), *state))
        # Every other batch is slow, so a batch is sent while the one before is still out.
        await asyncio.sleep(0.02 if len(self.sent) % 2 == 0 else 0.002)
        return self.arms.pull(arms, pulls, np.random.default_rng(seed))


def _logged_job(name: str, batch: int, budget: int, seed: int = 0, **params) -> SendLog:
    arms = _instance(seed)
    log = SendLog(arms)
    cfg = JobConfig(seed=seed, budget=budget, batch_size=batch, max_in_flight=2)
    log.policy = make_job_policy(name, log, cfg, **params)
    asyncio.run(run_job(log.policy, log, cfg))
    return log


@pytest.mark.parametrize("share, concentrated", [(1.0, False), (None, True)])
def test_the_first_informed_batch_follows_the_posterior(share, concentrated) -> None:
    """The batch sent when the first results are back (the third: two leave blind) is the
    first that can use them. With the old cap (batch_share = 1: in flight ≤ completed
    pulls) the second, blind, batch had already used every arm's room, so the third was
    water-filled evenly and batch 1,024 needed 5.4× batch 1's samples in the Fig. 8 table;
    the default share lets it follow the posterior."""
    params = {} if share is None else {"batch_share": share}
    log = _logged_job("top_two_thompson", 600, 1800, **params)
    arms, pulls, done, means, _ = log.sent[2]
    assert int(done.sum()) == 600  # sent on the first batch's results, the second still out
    top = np.argsort(means)[::-1][:30]  # the arms leading on what came back
    counts = np.zeros(K, dtype=np.int64)
    counts[arms] = pulls
    share_top = counts[top].sum() / counts.sum()
    # An even batch gives the 10 % leading arms 10 % of it.
    assert bool(share_top >= 0.25) is concentrated, share_top


def test_a_batch_drawn_in_parts_spreads_over_more_arms(monkeypatch) -> None:
    """The first informed batch drawn in 64 parts, each counting the parts before it as
    virtual pulls, reaches more arms than one draw set from the frozen posterior, which
    sends an uncertain arm's repeated wins to the same arm (stapler, batch 1,024: 5,120
    samples to P(1 %-good) ≥ 0.95 against 6,144 with 16 parts and 11,264 before)."""
    from graspbandit.service.policies import top_two

    default, reached = top_two._FANTASY_ROUNDS, {}
    for parts in (1, default):
        monkeypatch.setattr(top_two, "_FANTASY_ROUNDS", parts)
        total = 0
        for seed in range(3):
            pulls = _logged_job("top_two_thompson", 600, 1800, seed=seed).sent[2][1]
            total += int(np.count_nonzero(pulls))
        reached[parts] = total
    assert reached[default] >= 1.1 * reached[1], reached


def test_paper_elimination_sends_nothing_past_its_initial_pulls_before_eliminating() -> None:
    """successive_elimination with the initial pulls in flight asks for nothing more (one
    pull at a time the paper pulls no arm past n_init before it eliminates; the batch sent
    past them went mostly to arms that elimination drops, and cost it a batch at 1,024 on
    water_bottle), then eliminates and pulls only the survivors. While arms are withheld
    (set-up not done) it keeps the workers on the available ones instead."""
    arms = _instance(0)
    rng = np.random.default_rng(0)
    p = make_policy("successive_elimination", K, arms.reward_bound, seed=0)
    first = p.actions(1024)
    assert int(first[:, 1].sum()) == 2 * K  # the n_init = 2 pulls, no more
    assert p.actions(1024).shape[0] == 0  # waiting for them
    p.update_many(first[:, 0], arms.pull(first[:, 0], first[:, 1], rng))
    assert p.initialised_ and 1 < p.num_active < K
    after = p.actions(1024)
    assert int(after[:, 1].sum()) == 1024 and p.active_[after[:, 0]].all()

    q = make_policy("successive_elimination", K, arms.reward_bound, seed=0)
    q.withhold(np.arange(K // 2, K))
    asked = q.actions(1024)
    assert int(asked[:, 1].sum()) == 1024 and (asked[:, 0] < K // 2).all()
