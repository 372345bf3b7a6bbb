"""The coordinator core: every stop reason, out-of-order batches, retries, answers, resume."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
import pytest

from graspbandit.service.coordinator import (
    Answer,
    Coordinator,
    JobConfig,
    StopReason,
    make_job_policy,
    run_job,
)
from graspbandit.service.policies import Policy, make_policy
from graspbandit.service.rewards import ZeroInflatedArms
from graspbandit.service.sampling import LocalSampler, SamplerError, batch_seed
from graspbandit.workers.errors import ValidationError

B = float(np.sqrt(1.25))


class SlowSampler:
    """Every batch takes ``delay`` seconds (and can be made to wait on an event)."""

    def __init__(self, inner: LocalSampler, delay: float) -> None:
        self.inner, self.delay = inner, delay
        self.cancelled = 0

    num_arms = property(lambda self: self.inner.num_arms)
    reward_bound = property(lambda self: self.inner.reward_bound)
    preferred_batch_size = None  # the Sampler protocol: no preference

    async def sample(self, arms, counts, seed):
        try:
            await asyncio.sleep(self.delay)
        except asyncio.CancelledError:
            self.cancelled += 1
            raise
        return self.inner.pull_now(arms, counts, seed)


class BrokenSampler(SlowSampler):
    def __init__(self, inner: LocalSampler, result) -> None:
        super().__init__(inner, 0.0)
        self.result = result

    async def sample(self, arms, counts, seed):
        return self.result(arms, counts)


class SizingSampler(SlowSampler):
    """Has a ``preferred_batch_size`` (changeable) and records each batch's pulls."""

    def __init__(self, inner: LocalSampler, preferred: int) -> None:
        super().__init__(inner, 0.0)
        self.preferred_batch_size = preferred
        self.sizes: list[int] = []

    async def sample(self, arms, counts, seed):
        self.sizes.append(int(np.sum(counts)))
        if len(self.sizes) == 3:
            self.preferred_batch_size = 5  # the measured cost changed mid-job
        return await super().sample(arms, counts, seed)


async def test_batches_follow_the_samplers_preferred_size_within_bounds(
    arms20: ZeroInflatedArms,
) -> None:
    cfg = JobConfig(seed=1, budget=4000, batch_size=50, max_batch_size=400, max_in_flight=1)
    sampler = SizingSampler(LocalSampler(arms20), preferred=1000)
    final = await run_job(make_job_policy("uniform", sampler, cfg), sampler, cfg)
    assert final.samples == 4000
    # Capped at max_batch_size while the sampler asks for 1,000; then floored at
    # batch_size once it asks for 5; the last batch is what the budget leaves.
    assert sampler.sizes[:3] == [400, 400, 400]
    assert set(sampler.sizes[3:-1]) == {50} and sum(sampler.sizes) == 4000
    # Without max_batch_size the preferred size is ignored.
    fixed = SizingSampler(LocalSampler(arms20), preferred=1000)
    cfg = JobConfig(seed=1, budget=500, batch_size=50, max_in_flight=1)
    await run_job(make_job_policy("uniform", fixed, cfg), fixed, cfg)
    assert set(fixed.sizes) == {50}
    # A sampler with no preferred size keeps batch_size.
    plain = SlowSampler(LocalSampler(arms20), 0.0)
    cfg = JobConfig(seed=1, budget=500, batch_size=50, max_batch_size=400, max_in_flight=1)
    final = await run_job(make_job_policy("uniform", plain, cfg), plain, cfg)
    assert final.batches == 10


async def test_batches_grow_with_the_samples_completed(arms20: ZeroInflatedArms) -> None:
    """With ``batch_growth`` g a batch holds at most max(batch_size, ceil(g · samples
    completed when it is made)) pulls: the sizes ramp geometrically up to max_batch_size."""
    cfg = JobConfig(
        seed=1, budget=20_000, batch_size=50, max_batch_size=2000, batch_growth=0.5,
        max_in_flight=2,
    )  # fmt: skip
    sampler = SizingSampler(LocalSampler(arms20), preferred=10_000)
    sampler.sample = SlowSampler.sample.__get__(sampler)  # keep the preference fixed
    sizes: list[int] = []
    completed = [0]

    async def sample(arms, counts, seed):
        sizes.append((int(np.sum(counts)), completed[0]))
        out = sampler.inner.pull_now(arms, counts, seed)
        await asyncio.sleep(0)
        completed[0] += int(np.sum(counts))
        return out

    sampler.sample = sample
    final = await run_job(make_job_policy("uniform", sampler, cfg), sampler, cfg)
    assert final.samples == 20_000
    for size, done in sizes[:-1]:  # the last batch is what the budget leaves
        assert size == min(2000, max(50, -(-done // 2))), (size, done)
    got = [s for s, _ in sizes]
    assert got[:2] == [50, 50] and 2000 in got and got.index(2000) > 4  # a ramp, not a jump
    assert np.all(np.diff(got[:-1]) >= 0)  # the last batch is what the budget leaves
    # A growth is a positive factor (None: no limit).
    with pytest.raises(ValidationError) as err:
        JobConfig(batch_growth=0.0)
    assert err.value.field == "job.batch_growth"


def test_max_batch_size_below_batch_size_is_refused() -> None:
    with pytest.raises(ValidationError) as err:
        JobConfig(batch_size=64, max_batch_size=32)
    assert err.value.field == "job.max_batch_size" and ">= 64" in str(err.value)


async def test_budget_is_spent_exactly(arms20: ZeroInflatedArms) -> None:
    sampler = LocalSampler(arms20)
    cfg = JobConfig(seed=1, budget=1000, batch_size=7, max_in_flight=3)
    final = await run_job(make_job_policy("top_two_thompson", sampler, cfg), sampler, cfg)
    assert final.stop_reason is StopReason.BUDGET and final.done
    assert final.samples == 1000 and final.in_flight == 0


async def test_deadline_stops_and_abandons_batches(arms20: ZeroInflatedArms) -> None:
    # Batches take 0.12 s: the first two are back by 0.12, the next two are still out
    # at the 0.2-s deadline (with 0.03-s batches one could land just at it, nothing out).
    sampler = SlowSampler(LocalSampler(arms20), delay=0.12)
    cfg = JobConfig(seed=1, deadline_s=0.2, batch_size=4, max_in_flight=2)
    coord = Coordinator(make_job_policy("uniform", sampler, cfg), sampler, cfg)
    final = await coord.run()
    assert final.stop_reason is StopReason.DEADLINE
    assert 0.2 <= final.elapsed_s < 3.0  # generous: the test machine is shared
    assert 0 < final.samples < 200
    assert final.in_flight > 0 and sampler.cancelled > 0  # abandoned, kept for a resume
    assert len(coord.checkpoint()["unfinished"]) > 0


async def test_confidence_target_stops_with_a_right_answer(easy5: ZeroInflatedArms) -> None:
    sampler = LocalSampler(easy5)
    cfg = JobConfig(seed=2, batch_size=32, max_in_flight=4)
    policy = make_job_policy("lucb", sampler, cfg, epsilon_rel=0.5, delta=0.1)
    final = await run_job(policy, sampler, cfg)
    assert final.stop_reason is StopReason.CONFIDENCE
    assert easy5.means[final.recommendation.arm] >= 0.5 * easy5.means.max()
    assert final.recommendation.lower >= 0.5 * max(
        s.upper for s in final.top_k if s.arm != final.recommendation.arm
    )


async def test_single_arm_left_stops() -> None:
    arms = ZeroInflatedArms(np.ones(6), np.array([0.7, 0.2, 0.2, 0.1, 0.1, 0.1]), B, 300.0)
    sampler = LocalSampler(arms)
    cfg = JobConfig(seed=3, budget=100_000)
    final = await run_job(make_job_policy("successive_elimination", sampler, cfg), sampler, cfg)
    assert final.stop_reason is StopReason.SINGLE_ARM
    assert final.active == 1 and final.recommendation.arm == 0
    assert final.samples < 1000


async def test_cancel_stops_the_job(arms20: ZeroInflatedArms) -> None:
    sampler = SlowSampler(LocalSampler(arms20), delay=0.005)
    cfg = JobConfig(seed=4, budget=10**9)
    coord = Coordinator(make_job_policy("uniform", sampler, cfg), sampler, cfg)
    asyncio.get_running_loop().call_later(0.1, coord.cancel)
    final = await coord.run()
    assert final.stop_reason is StopReason.CANCELLED
    assert final.elapsed_s < 3.0


async def test_cancelling_the_task_publishes_a_final_answer(arms20) -> None:
    sampler = SlowSampler(LocalSampler(arms20), delay=0.005)
    cfg = JobConfig(seed=4, budget=10**9)
    coord = Coordinator(make_job_policy("uniform", sampler, cfg), sampler, cfg)
    task = asyncio.create_task(coord.run())
    await asyncio.sleep(0.05)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert coord.final is not None and coord.final.stop_reason is StopReason.CANCELLED


class _Stingy(Policy):
    """Asks for ten pulls in all, then nothing."""

    name = ""

    def _select(self, max_pulls):
        left = 10 - self.total_pulls - self.total_in_flight
        return self._spread(np.arange(self.num_arms), min(max_pulls, max(left, 0)))


async def test_exhausted_when_the_policy_has_nothing_to_pull(arms20) -> None:
    sampler = LocalSampler(arms20)
    cfg = JobConfig(seed=0, budget=100, batch_size=3)
    final = await run_job(_Stingy(arms20.num_arms, B), sampler, cfg)
    assert final.stop_reason is StopReason.EXHAUSTED and final.samples == 10


async def test_failing_batches_are_retried_then_fail_the_job(arms20, flaky_sampler) -> None:
    sampler = flaky_sampler(LocalSampler(arms20), failures=10)
    cfg = JobConfig(seed=0, budget=100, max_retries=2, max_in_flight=1)
    coord = Coordinator(make_job_policy("uniform", sampler, cfg), sampler, cfg)
    with pytest.raises(SamplerError, match="failed 3 time"):
        await coord.run()
    assert coord.final.stop_reason is StopReason.FAILED
    assert "worker lost" in coord.final.error
    assert coord.final.retries == 2


def _one_bad(value: float):
    """Good rewards but for one entry (the batch's third) holding ``value``."""

    def result(arms, counts):
        out = [np.zeros(c) for c in counts]
        out[2] = np.full(counts[2], value)
        return out

    return result


@pytest.mark.parametrize(
    ("result", "message"),
    [
        (lambda arms, counts: [np.full(c, np.nan) for c in counts], r"arm \d+: rewards outside"),
        (lambda arms, counts: [np.full(c, 5.0) for c in counts], r"arm \d+: rewards outside"),
        (_one_bad(np.inf), r"arm \d+: rewards outside"),
        (_one_bad(-1.0), r"arm \d+: rewards outside"),
        (lambda arms, counts: [np.zeros(c + 1) for c in counts], r"arm \d+: \d+ rewards for \d+"),
        (lambda arms, counts: [np.zeros(1)], r"1 reward arrays for \d+ arms"),
    ],
)
async def test_malformed_rewards_fail_the_job(arms20, result, message) -> None:
    sampler = BrokenSampler(LocalSampler(arms20), result)
    cfg = JobConfig(seed=0, budget=100, max_retries=0, batch_size=8)
    with pytest.raises(SamplerError, match=message):
        await run_job(make_job_policy("uniform", sampler, cfg), sampler, cfg)


async def test_a_retried_batch_returns_the_same_rewards(arms20, flaky_sampler) -> None:
    """Every batch fails once and is re-sent with its seed: the job is unchanged."""
    cfg = JobConfig(seed=9, budget=600, batch_size=8, max_in_flight=1)
    clean = LocalSampler(arms20)
    flaky = flaky_sampler(LocalSampler(arms20), failures=1)
    a = make_job_policy("top_two_thompson", clean, cfg)
    b = make_job_policy("top_two_thompson", flaky, cfg)
    fa = await run_job(a, clean, cfg)
    fb = await run_job(b, flaky, cfg)
    assert all(len(s) == 2 and s[0] == s[1] for s in flaky.attempts.values())
    assert fb.retries == len(flaky.attempts)
    assert a.checkpoint() == b.checkpoint()
    assert fa.recommendation == fb.recommendation


async def test_out_of_order_delayed_batches(arms20, delayed_sampler) -> None:
    sampler = delayed_sampler(LocalSampler(arms20))
    cfg = JobConfig(seed=5, budget=2000, batch_size=8, max_in_flight=8)
    policy = make_job_policy("top_two_thompson", sampler, cfg)
    final = await run_job(policy, sampler, cfg)
    assert sampler.finished != sorted(sampler.finished)  # they did come back out of order
    assert final.samples == 2000 == policy.total_pulls
    assert policy.total_in_flight == 0


async def test_same_seed_same_job_different_seed_different_job(arms20) -> None:
    async def once(seed: int) -> dict:
        sampler = LocalSampler(arms20)
        cfg = JobConfig(seed=seed, budget=500, batch_size=5, max_in_flight=1)
        policy = make_job_policy("top_two_thompson", sampler, cfg)
        await run_job(policy, sampler, cfg)
        return policy.checkpoint()

    first, again, other = await once(1), await once(1), await once(2)
    assert first == again and first != other


async def test_subscribers_get_latest_answers_and_never_block(arms20) -> None:
    sampler = LocalSampler(arms20)
    cfg = JobConfig(seed=6, budget=3000, batch_size=4, max_in_flight=2, snapshot_interval_s=0.0)
    coord = Coordinator(make_job_policy("top_two_thompson", sampler, cfg), sampler, cfg)
    fast, slow = coord.subscribe(), coord.subscribe()
    seen: list[Answer] = []

    async def read_fast() -> None:
        async for snap in fast:
            seen.append(snap)

    reader = asyncio.create_task(read_fast())
    final = await coord.run()  # nobody reads `slow`: the job must not wait for it
    await reader
    assert seen[-1] is final and final.done
    assert [s.seq for s in seen] == sorted({s.seq for s in seen})
    assert slow.dropped > 100
    late = [s async for s in slow]
    assert late == [final]
    for s in seen:
        assert s.top_k[0].mean >= s.top_k[-1].mean or s.top_k[0].arm == s.recommendation.arm
        assert s.recommendation.lower <= s.recommendation.mean <= s.recommendation.upper
    json.dumps(final.to_dict())
    assert final.to_dict()["stop_reason"] == "budget"


async def test_resume_from_checkpoint_is_bit_for_bit(arms20) -> None:
    """Cancel mid-run (a batch out), checkpoint through JSON, resume: same job as uncut."""
    cfg = JobConfig(seed=7, budget=1500, batch_size=6, max_in_flight=1, snapshot_interval_s=0.0)
    ref_sampler = LocalSampler(arms20)
    ref = make_job_policy("top_two_thompson", ref_sampler, cfg)
    ref_final = await run_job(ref, ref_sampler, cfg)

    slow = SlowSampler(LocalSampler(arms20), delay=0.001)
    first = Coordinator(make_job_policy("top_two_thompson", slow, cfg), slow, cfg)
    sub = first.subscribe()

    async def stop_midway() -> None:
        async for snap in sub:
            if snap.samples >= 500:
                first.cancel()
                return

    watcher = asyncio.create_task(stop_midway())
    cut = await first.run()
    await watcher
    assert cut.stop_reason is StopReason.CANCELLED and cut.samples < 1500
    ckpt = json.loads(json.dumps(first.checkpoint()))
    assert ckpt["unfinished"]
    resumed = Coordinator.from_checkpoint(ckpt, LocalSampler(arms20))
    final = await resumed.run()
    assert final.stop_reason is StopReason.BUDGET and final.samples == 1500
    assert resumed.policy.checkpoint() == ref.checkpoint()
    assert final.recommendation == ref_final.recommendation


async def test_resume_with_a_larger_budget(arms20) -> None:
    sampler = LocalSampler(arms20)
    cfg = JobConfig(seed=8, budget=300)
    coord = Coordinator(make_job_policy("uniform", sampler, cfg), sampler, cfg)
    await coord.run()
    more = Coordinator.from_checkpoint(coord.checkpoint(), sampler, JobConfig(seed=8, budget=900))
    final = await more.run()
    assert final.samples == 900 and final.elapsed_s >= coord.final.elapsed_s
    with pytest.raises(ValidationError):
        Coordinator.from_checkpoint(coord.checkpoint(), sampler, JobConfig(seed=9, budget=9))
    with pytest.raises(RuntimeError):
        await more.run()


def test_job_config_is_validated() -> None:
    for kwargs in (
        {"budget": 0},
        {"deadline_s": -1.0},
        {"batch_size": 0},
        {"max_in_flight": 0},
        {"seed": -1},
        {"max_retries": -1},
        {"deadline_s": float("nan")},
    ):
        with pytest.raises(ValidationError):
            JobConfig(**kwargs)


def test_a_job_needs_a_stop_rule_and_matching_arms(arms20) -> None:
    sampler = LocalSampler(arms20)
    with pytest.raises(ValidationError, match="budget, a deadline or a confidence"):
        Coordinator(make_policy("uniform", arms20.num_arms, B), sampler, JobConfig())
    with pytest.raises(ValidationError):
        Coordinator(
            make_policy("successive_elimination", arms20.num_arms, B, epsilon=0.1),
            sampler,
            JobConfig(),
        )
    Coordinator(make_policy("lucb", arms20.num_arms, B, epsilon=0.1), sampler, JobConfig())
    with pytest.raises(ValidationError):
        Coordinator(make_policy("uniform", 3, B), sampler, JobConfig(budget=10))


async def test_sequential_halving_gets_the_job_budget(arms20) -> None:
    sampler = LocalSampler(arms20)
    cfg = JobConfig(seed=0, budget=800, batch_size=16, max_in_flight=4)
    policy = make_job_policy("sequential_halving", sampler, cfg)
    assert policy.budget == 800
    final = await run_job(policy, sampler, cfg)
    assert final.stop_reason in (StopReason.SINGLE_ARM, StopReason.BUDGET)
    assert final.samples <= 800


class _Broken(Policy):
    name = ""

    def _select(self, max_pulls):
        if self.total_pulls >= 5:
            raise ZeroDivisionError("policy bug")
        return self._spread(np.arange(self.num_arms), max_pulls)


async def test_a_policy_bug_is_reported_not_swallowed(arms20) -> None:
    sampler = LocalSampler(arms20)
    coord = Coordinator(_Broken(arms20.num_arms, B), sampler, JobConfig(budget=100, batch_size=5))
    with pytest.raises(ZeroDivisionError):
        await coord.run()
    assert coord.final.stop_reason is StopReason.FAILED and "policy bug" in coord.final.error


async def test_a_sampler_can_serve_several_event_loops(arms20) -> None:
    sampler = LocalSampler(arms20)

    def other_loop() -> list:
        return asyncio.run(sampler.sample(np.array([0]), np.array([2]), batch_seed(0, 0)))

    first = await sampler.sample(np.array([0]), np.array([2]), batch_seed(0, 0))
    second = await asyncio.to_thread(other_loop)
    np.testing.assert_array_equal(first[0], second[0])


V1_CHECKPOINTS = json.loads(
    (Path(__file__).parent / "data" / "checkpoints_v1.json").read_text(encoding="utf-8")
)


NEW_PARAMS = {"batch_share"}  # policy parameters added since (#15), absent from v1 checkpoints
# Batch allocations changed in #15: the in-flight caps (its own, and Policy.in_flight_share),
# halving's speculation on the rounds ahead, the paper elimination's wait for its n_init pulls.
CHANGED_RULES = {
    "top_two_thompson",
    "lucb",
    "lucb_betting",
    "eb_tc",
    "sequential_halving",
    "successive_elimination",
}


@pytest.mark.parametrize("name", sorted(V1_CHECKPOINTS))
async def test_a_job_checkpointed_by_the_previous_release_resumes(name: str) -> None:
    """Checkpoints written by the release before #13 (version 1: pulls under ``counts``;
    made by ``data/capture_checkpoints_v1.py``) resume to the state that release reached."""
    case = V1_CHECKPOINTS[name]
    ckpt, want = case["checkpoint"], case["final"]
    assert ckpt["version"] == 1 and ckpt["policy"]["version"] == 1
    arms = ZeroInflatedArms.random(12, np.random.default_rng(3), best_gap=0.3)
    coord = Coordinator.from_checkpoint(ckpt, LocalSampler(arms))
    params = coord.policy.params()  # read from the constructors now
    assert {k: params[k] for k in ckpt["policy"]["params"]} == ckpt["policy"]["params"]
    assert set(params) - set(ckpt["policy"]["params"]) <= NEW_PARAMS  # at their defaults
    final = await coord.run()
    got = coord.policy.checkpoint()
    st, old = got["state"], want["policy"]["state"]
    if name in CHANGED_RULES:  # resumes under the new allocation rule: same budget, not bits
        assert sum(st["pulls"]) == sum(old["counts"]) and final.samples == want["answer"]["samples"]
        return
    assert st["pulls"] == old["counts"]
    for key in set(old) - {"counts"}:
        assert st[key] == old[key], key
    assert {k: got["params"][k] for k in want["policy"]["params"]} == want["policy"]["params"]
    answer = json.loads(json.dumps(final.to_dict()))
    for key in ("samples", "in_flight", "active", "stop_reason"):
        assert answer[key] == want["answer"][key], key
    # Arms as that release summarised them (#15 added the force-closure count).
    arms = [answer["recommendation"], *answer["top_k"]]
    old_arms = [want["answer"]["recommendation"], *want["answer"]["top_k"]]
    assert [{k: a[k] for k in b} for a, b in zip(arms, old_arms, strict=True)] == old_arms
    assert coord.checkpoint()["version"] == 2 and got["version"] == 2


async def test_answer_is_the_anytime_answer_before_during_and_after(arms20) -> None:
    sampler = LocalSampler(arms20)
    cfg = JobConfig(seed=3, budget=400, batch_size=8)
    coord = Coordinator(make_job_policy("lucb", sampler, cfg), sampler, cfg)
    before = coord.answer()
    assert before.samples == 0 and before.seq == 0 and not before.done
    assert before.recommendation.pulls == 0
    final = await coord.run()
    assert coord.answer() is final and final.samples == 400
    p = coord.policy
    rec = p.recommendation()
    assert final.recommendation.arm == rec
    assert final.recommendation.pulls == int(p.pulls_[rec])
    assert final.recommendation.mean == pytest.approx(float(p.means_[rec]))
