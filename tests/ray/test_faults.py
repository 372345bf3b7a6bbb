"""kill -9 a sampler actor mid-job: same answer, every sample counted exactly once."""

from __future__ import annotations

import asyncio
import os
import signal
import time

import numpy as np
import pytest
import ray

from graspbandit.service.coordinator import Answer, Coordinator, JobConfig, make_job_policy
from graspbandit.workers.pool import JobSpec, PieceSampler, SamplerPool

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

# One batch in flight, so the adaptive policy's path depends only on the rewards.
CONFIG = JobConfig(
    seed=9, budget=360_000, batch_size=30_000, max_in_flight=1, stop_on_single_arm=False
)


async def _run(sampler: object) -> Coordinator:
    policy = make_job_policy("successive_elimination", sampler, CONFIG)
    return Coordinator(policy, sampler, CONFIG)


@pytest.fixture(scope="module")
def reference(spec: JobSpec) -> Answer:
    """The fault-free answer, computed in-process with the same pieces and seeds."""

    async def go() -> Answer:
        return await (await _run(PieceSampler(spec))).run()

    return asyncio.run(go())


async def _wait_busy(
    pool: SamplerPool, aid: int, job: Coordinator, samples: int, task: asyncio.Future[Answer]
) -> None:
    """Until the job has ``samples`` and actor ``aid`` has a call out."""
    while job.samples < samples or pool.scheduler.actors[aid].in_flight == 0:
        assert not task.done(), "the job ended before the actor could be killed mid-call"
        await asyncio.sleep(0.001)


async def _wait_healthy(pool: SamplerPool, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not all(a.healthy for a in pool.stats().actors):
        assert time.monotonic() < deadline, "the pool did not recover its actors"
        await asyncio.sleep(0.05)


def _same_answer(got: Answer, want: Answer) -> None:
    assert got.samples == want.samples == CONFIG.budget
    assert got.batches == want.batches
    assert got.recommendation == want.recommendation
    assert got.top_k == want.top_k
    assert got.retries == 0  # the coordinator never saw the fault


async def test_sigkill_of_an_actor_mid_job_changes_nothing_but_time(
    pool: SamplerPool, spec: JobSpec, reference: Answer
) -> None:
    before = pool.stats()
    victim = before.actors[0]
    with pool.open_job(spec) as sampler:
        job = await _run(sampler)
        task = asyncio.ensure_future(job.run())
        await _wait_busy(pool, victim.aid, job, 90_000, task)
        os.kill(victim.pid, signal.SIGKILL)
        final = await asyncio.wait_for(task, 90)
        stats = sampler.stats()
    after = pool.stats()
    _same_answer(final, reference)
    assert stats.samples == CONFIG.budget  # delivered once each: none lost, none twice
    assert stats.batches == final.batches
    assert after.lost_calls > before.lost_calls
    assert stats.resent_pieces >= 1
    await _wait_healthy(pool)
    restarted = pool.stats().actors[0]
    assert restarted.pid != victim.pid
    assert restarted.restarts == victim.restarts + 1


async def test_an_actor_dead_for_good_is_replaced(
    pool: SamplerPool, spec: JobSpec, reference: Answer
) -> None:
    victim = pool.stats().actors[1]
    with pool.open_job(spec) as sampler:
        job = await _run(sampler)
        task = asyncio.ensure_future(job.run())
        await _wait_busy(pool, victim.aid, job, 90_000, task)
        ray.kill(pool._slots[victim.aid].handle, no_restart=True)
        final = await asyncio.wait_for(task, 90)
        stats = sampler.stats()
    _same_answer(final, reference)
    assert stats.samples == CONFIG.budget
    await _wait_healthy(pool)
    assert pool.stats().actors[1].pid != victim.pid
    # The replacement works.
    with pool.open_job(spec) as sampler:
        got = await sampler.sample(
            np.arange(48), np.full(48, 200), np.random.SeedSequence(1, spawn_key=(1, 0))
        )
        assert sum(g.size for g in got) == 48 * 200
