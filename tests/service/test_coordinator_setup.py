"""Arms that become available while a job samples (#15 item 2): the coordinator sends pulls
only for arms whose set-up is done, parks the rest, and loses none of them."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from graspbandit.service.coordinator import Coordinator, JobConfig, StopReason, make_job_policy
from graspbandit.service.rewards import ZeroInflatedArms
from graspbandit.service.sampling import LocalSampler
from graspbandit.workers.errors import ValidationError


class StagedSampler:
    """Rewards of ``inner``; its arms become ready ``chunk`` at a time, ``step`` s apart.

    Records each batch (and whether every arm of it was ready when it was sent) and
    counts the pulls it served per arm, independently of the policy."""

    def __init__(
        self, inner: LocalSampler, chunk: int, step: float, fail: bool = False, pull_s=0.002
    ):
        self.inner, self.chunk, self.step, self.fail = inner, chunk, step, fail
        self.pull_s = pull_s  # each batch's time
        self.ready_arms = np.zeros(inner.num_arms, dtype=bool)
        self.served = np.zeros(inner.num_arms, dtype=np.int64)
        self.batches: list[tuple[np.ndarray, bool, bool]] = []  # arms, all ready, set-up done
        self.orders: list[np.ndarray] = []
        self.setup_done = False

    num_arms = property(lambda self: self.inner.num_arms)
    reward_bound = property(lambda self: self.inner.reward_bound)
    preferred_batch_size = None

    async def prepare(self, order, ready) -> None:
        self.orders.append(np.asarray(order).copy())
        for i in range(0, len(order), self.chunk):
            await asyncio.sleep(self.step)
            if self.fail and i > 0:
                raise RuntimeError("set-up broke")
            part = np.asarray(order[i : i + self.chunk])
            self.ready_arms[part] = True
            ready(part)
        self.setup_done = True

    async def sample(self, arms, counts, seed):
        arms = np.asarray(arms)
        self.batches.append((arms.copy(), bool(self.ready_arms[arms].all()), self.setup_done))
        await asyncio.sleep(self.pull_s)
        out = self.inner.pull_now(arms, counts, seed)
        np.add.at(self.served, arms, np.asarray(counts))
        return out


@pytest.fixture
def arms40() -> ZeroInflatedArms:
    return ZeroInflatedArms.random(40, np.random.default_rng(3), best_gap=0.3)


def job(sampler, policy: str = "top_two_thompson", interface: bool = True, **cfg) -> Coordinator:
    """A job; ``interface=False``: a policy without ``withhold``/``make_available`` (an older
    or third-party one), whose pulls of arms not built yet the coordinator parks."""
    config = JobConfig(seed=5, batch_size=32, max_in_flight=3, overlap_setup=True, **cfg)
    p = make_job_policy(policy, sampler, config)
    if not interface:
        p.withhold = p.make_available = None  # type: ignore[assignment,method-assign]
    return Coordinator(p, sampler, config)


@pytest.mark.parametrize("interface", [True, False])
@pytest.mark.parametrize(
    "policy", ["top_two_thompson", "uniform", "lucb", "successive_elimination"]
)
async def test_pulls_wait_for_their_arms_and_none_is_lost(arms40, policy, interface) -> None:
    # The budget must outlast the 0.1-s set-up: 63 batches of 0.01 s, 3 in flight, take
    # 0.2 s at least (with 0.002-s batches a fast host spent it before the set-up ended).
    s = StagedSampler(LocalSampler(arms40), chunk=8, step=0.02, pull_s=0.01)
    coord = job(s, policy, interface, budget=2000, stop_on_confidence=False)
    final = await coord.run()
    assert final.stop_reason in (StopReason.BUDGET, StopReason.SINGLE_ARM)
    # No batch asked for an arm before its set-up was done.
    assert all(ok for _, ok, _ in s.batches)
    # Sampling ran during the set-up, not after it.
    assert any(not done for _, _, done in s.batches)
    # The policy's pulls are exactly what the sampler served: nothing parked is lost.
    assert np.array_equal(coord.policy.pulls_, s.served)
    assert coord.policy.total_in_flight == 0 or final.stop_reason is StopReason.SINGLE_ARM
    if final.stop_reason is StopReason.BUDGET:
        assert final.samples == 2000 == int(s.served.sum())
    assert np.array_equal(s.orders[0], np.arange(40))  # no policy preference: index order
    assert coord.setup.setup_s() is not None and coord.first_batch_s is not None
    assert coord.first_batch_s < coord.setup.ended_at


@pytest.mark.parametrize("interface", [True, False])
async def test_a_deadline_shorter_than_the_setup_answers_from_the_ready_arms(
    arms40, interface
) -> None:
    s = StagedSampler(LocalSampler(arms40), chunk=4, step=0.1)  # 1 s of set-up in all
    coord = job(s, interface=interface, deadline_s=0.35)
    final = await coord.run()
    assert final.stop_reason is StopReason.DEADLINE
    ready = np.flatnonzero(s.ready_arms)
    assert 0 < ready.size < 40
    assert final.samples > 0 and final.samples == int(s.served.sum())
    assert set(np.flatnonzero(coord.policy.pulls_)) <= set(ready.tolist())
    assert final.recommendation.arm in set(ready.tolist())  # a sampled arm, not arm 0 by default
    assert final.recommendation.pulls > 0
    # Pulls out or parked at the stop are unfinished: a resume sends them.
    ckpt = coord.checkpoint()
    unfinished = sum(sum(b["pulls"]) for b in ckpt["unfinished"])
    assert unfinished == coord.policy.total_in_flight
    if not interface:  # pulls of the arms still being built were parked
        assert unfinished > 0


async def test_a_resumed_job_sends_its_parked_pulls_and_spends_the_budget_exactly(arms40) -> None:
    s = StagedSampler(LocalSampler(arms40), chunk=4, step=0.05)
    config = JobConfig(seed=5, batch_size=32, max_in_flight=3, budget=3000, overlap_setup=True)
    policy = make_job_policy("uniform", s, config)
    policy.withhold = policy.make_available = None  # parks: the checkpoint holds parked pulls
    coord = Coordinator(policy, s, config)
    task = asyncio.ensure_future(coord.run())
    await asyncio.sleep(0.12)
    ckpt = coord.checkpoint()
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    assert ckpt["unfinished"]
    s2 = StagedSampler(LocalSampler(arms40), chunk=40, step=0.0)
    resumed = Coordinator.from_checkpoint(ckpt, s2, config)
    final = await resumed.run()
    assert final.stop_reason is StopReason.BUDGET
    assert final.samples == 3000
    assert resumed.policy.total_in_flight == 0
    assert int(resumed.policy.pulls_.sum()) == 3000


async def test_a_failed_setup_leaves_the_arms_to_their_pulls(arms40) -> None:
    s = StagedSampler(LocalSampler(arms40), chunk=8, step=0.01, fail=True)
    coord = job(s, "uniform", budget=800)
    final = await coord.run()
    assert final.stop_reason is StopReason.BUDGET and final.samples == 800
    assert np.all(coord.policy.pulls_ > 0)  # the arms never built were pulled all the same


async def test_time_spent_before_the_coordinator_counts_against_the_deadline(arms40) -> None:
    s = StagedSampler(LocalSampler(arms40), chunk=40, step=0.0)
    config = JobConfig(seed=5, batch_size=32, deadline_s=1.0, overlap_setup=True)
    policy = make_job_policy("uniform", s, config)
    coord = Coordinator(policy, s, config, elapsed_s=1.25)  # a fit that took longer
    final = await coord.run()
    assert final.stop_reason is StopReason.DEADLINE
    assert final.samples == 0 and not s.batches
    assert final.elapsed_s >= 1.25


async def test_the_setup_follows_the_policys_order(arms40) -> None:
    s = StagedSampler(LocalSampler(arms40), chunk=5, step=0.01)
    config = JobConfig(seed=1, batch_size=16, budget=400, overlap_setup=True)
    policy = make_job_policy("uniform", s, config)
    order = np.arange(40)[::-1].copy()
    told: list[np.ndarray] = []
    policy.setup_order = lambda: order  # type: ignore[attr-defined]
    tell = policy.make_available

    def make_available(arms):
        told.append(np.asarray(arms))
        tell(arms)

    policy.make_available = make_available  # type: ignore[method-assign]
    coord = Coordinator(policy, s, config)
    await coord.run()
    assert np.array_equal(s.orders[0], order)
    got = np.concatenate(told)  # told once per arm, in order (up to the budget's stop)
    assert got.size >= 5 and np.array_equal(got, order[: got.size])
    first = s.batches[0][0]
    assert set(first.tolist()) <= set(order[:5].tolist())


async def test_the_setup_follows_the_jobs_order_and_refuses_a_wrong_one(arms40) -> None:
    # JobConfig.setup_order (the service's nominal-quality order) where the policy has none.
    order = tuple(np.random.default_rng(2).permutation(40).tolist())
    s = StagedSampler(LocalSampler(arms40), chunk=5, step=0.01)
    config = JobConfig(seed=1, batch_size=16, budget=400, overlap_setup=True, setup_order=order)
    coord = Coordinator(make_job_policy("uniform", s, config), s, config)
    await coord.run()
    assert s.orders[0].tolist() == list(order)
    assert set(s.batches[0][0].tolist()) <= set(order[:5])
    bad = JobConfig(seed=1, budget=400, overlap_setup=True, setup_order=(0, 1, 1))
    s = StagedSampler(LocalSampler(arms40), chunk=5, step=0.01)
    with pytest.raises(ValidationError, match=r"job\.setup_order"):
        await Coordinator(make_job_policy("uniform", s, bad), s, bad).run()


async def test_with_no_pull_yet_the_answer_is_the_setup_orders_first_arm(arms40) -> None:
    # The deadline ends before any arm is built: the set-up order is the only evidence.
    order = tuple(np.random.default_rng(4).permutation(40).tolist())
    s = StagedSampler(LocalSampler(arms40), chunk=5, step=1.0)
    config = JobConfig(seed=1, deadline_s=0.2, overlap_setup=True, setup_order=order, top_k=3)
    final = await Coordinator(make_job_policy("top_two_thompson", s, config), s, config).run()
    assert final.samples == 0
    assert final.recommendation.arm == order[0]
    assert [a.arm for a in final.top_k] == list(order[:3])
