"""The pool builds a job's arms in the actors ahead of their pulls (#15 item 2): every block
once, on every actor at once, in the order asked for; later pulls build nothing again and
their rewards are the in-process reference's."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from graspbandit.service.coordinator import Coordinator, JobConfig, StopReason, make_job_policy
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.pool import JobSpec, PieceSampler, SamplerPool

pytestmark = pytest.mark.timeout(120)

SEED = np.random.SeedSequence(33, spawn_key=(1, 0))


def fresh_spec(evaluator: GraspEvaluator, shift: int, **kw: int) -> JobSpec:
    """The evaluator's spec with its plans rotated by ``shift``: a state of its own, so an
    earlier test's job whose state the actors still retain is not found built."""
    spec = JobSpec.from_evaluator(evaluator, **kw)
    plans = spec.plans[shift:] + spec.plans[:shift]
    return dataclasses.replace(spec, plans=plans)


async def test_prepare_builds_each_block_once_in_the_order_asked(
    pool: SamplerPool, evaluator: GraspEvaluator
) -> None:
    spec = fresh_spec(evaluator, 1, block_arms=6, piece_samples=4096)  # 8 blocks
    order = np.arange(spec.num_arms)[::-1].copy()
    seen: list[np.ndarray] = []
    with pool.open_job(spec) as sampler:
        homes = [pool.scheduler.home(sampler.job_id, b) for b in range(spec.num_blocks)]
        await sampler.prepare(order, seen.append)
        built = sampler.stats()
        arms = np.arange(spec.num_arms)
        counts = np.full(spec.num_arms, 50)
        got = await sampler.sample(arms, counts, SEED)
        after = sampler.stats()
    # Every arm reported ready once.
    ready = np.concatenate(seen)
    assert np.array_equal(np.sort(ready), arms)
    # Each actor built the arms of the blocks it is home to in the order asked, the
    # (here: descending arm index), one block's arms (at most 8) at a time.
    for home in set(homes):
        parts = [p for p in seen if homes[int(p[0]) // 6] == home]
        assert all(homes[int(a) // 6] == home for p in parts for a in p)
        mine = np.concatenate(parts)
        assert np.array_equal(mine, np.sort(mine)[::-1])
        assert all(0 < p.size <= 8 and len(set((p // 6).tolist())) == 1 for p in parts)
    assert len(set(homes)) == pool.num_actors  # and every actor had blocks to build
    assert built.arms_built == spec.num_arms and built.samples == 0
    # Sampling afterwards built nothing again, and its rewards are the reference's.
    assert after.builds == built.builds == spec.num_arms
    want = PieceSampler(spec).pull_now(arms, counts, SEED)
    for x, y in zip(got, want, strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.slow
async def test_a_coordinator_samples_while_the_actors_build(
    pool: SamplerPool, evaluator: GraspEvaluator
) -> None:
    spec = fresh_spec(evaluator, 2, block_arms=3, piece_samples=4096)  # 16 blocks
    config = JobConfig(seed=2, budget=20_000, batch_size=1024, max_in_flight=2, overlap_setup=True)
    with pool.open_job(spec) as sampler:
        policy = make_job_policy("uniform", sampler, config)
        coord = Coordinator(policy, sampler, config)
        final = await coord.run()
        stats = sampler.stats()
    assert final.stop_reason is StopReason.BUDGET and final.samples == 20_000
    assert int(coord.policy.pulls_.sum()) == 20_000 and coord.policy.total_in_flight == 0
    assert coord.setup.setup_s() is not None
    assert coord.first_batch_s < coord.setup.ended_at  # sampling began before set-up ended
    # Every actor builds its own blocks' chunks, so no actor idles and steals (and builds
    # again) the pieces of a busy actor's blocks just because two chunks queued on the
    # other one. Steals the scheduler judges faster remain: with the cheap lowrank set-up
    # their builds cost little, so the bound is on time, not on the count of builds
    # (ratio measured 1.06-1.88; repeated builds 5-7 % of the job's actor time).
    repeated_build_s = stats.build_s * (1.0 - 1.0 / stats.duplicate_build_ratio)
    assert stats.duplicate_build_ratio >= 1.0
    assert repeated_build_s <= 0.15 * (stats.build_s + stats.sample_s), stats
