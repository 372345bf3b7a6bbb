"""The pool on a real (one-node) Ray cluster: rewards, batching, affinity, job state."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from graspbandit.service.coordinator import Coordinator, JobConfig, make_job_policy
from graspbandit.workers.errors import ValidationError
from graspbandit.workers.pool import JobSpec, PieceSampler, PoolError, PoolSettings, SamplerPool

pytestmark = pytest.mark.timeout(120)

SEED = np.random.SeedSequence(21, spawn_key=(1, 0))


async def test_batch_rewards_equal_the_in_process_reference(
    pool: SamplerPool, spec: JobSpec
) -> None:
    arms = np.arange(spec.num_arms)
    counts = np.arange(spec.num_arms) * 37 + 1
    with pool.open_job(spec) as sampler:
        got = await sampler.sample(arms, counts, SEED)
    want = PieceSampler(spec).pull_now(arms, counts, SEED)
    for x, y, c in zip(got, want, counts, strict=True):
        assert x.shape == (c,)
        np.testing.assert_array_equal(x, y)


@pytest.mark.slow
async def test_job_result_equals_the_in_process_job(pool: SamplerPool, spec: JobSpec) -> None:
    # One batch in flight: the policy sees the same rewards in the same order.
    config = JobConfig(
        seed=5, budget=240_000, batch_size=30_000, max_in_flight=1, stop_on_single_arm=False
    )

    async def run(sampler: object) -> object:
        policy = make_job_policy("successive_elimination", sampler, config)
        return await Coordinator(policy, sampler, config).run()

    with pool.open_job(spec) as sampler:
        remote = await run(sampler)
        stats = sampler.stats()
    local = await run(PieceSampler(spec))
    assert remote.samples == local.samples == stats.samples == 240_000
    assert remote.recommendation == local.recommendation
    assert remote.top_k == local.top_k
    assert stats.duplicate_pieces == 0


@pytest.mark.slow
async def test_calls_are_sized_by_measured_cost_and_load_is_spread(
    pool: SamplerPool, spec: JobSpec
) -> None:
    before = pool.stats()
    config = JobConfig(
        seed=1, budget=800_000, batch_size=50_000, max_in_flight=4, stop_on_single_arm=False
    )
    with pool.open_job(spec) as sampler:
        policy = make_job_policy("uniform", sampler, config)
        final = await Coordinator(policy, sampler, config).run()
        stats = sampler.stats()
        preferred = sampler.preferred_batch_size
    after = pool.stats()
    assert final.samples == stats.samples == 800_000
    # Every actor worked, none had more than two calls out.
    assert all(a.max_in_flight <= 2 for a in after.actors)
    busy = [stats.busy_by_actor.get(a.aid, 0.0) for a in after.actors]
    assert min(busy) > 0.25 * max(busy)
    # Calls carried tens of milliseconds of work once the cost was measured.
    calls = sum(a.calls - b.calls for a, b in zip(after.actors, before.actors, strict=True))
    per_call = (stats.sample_s + stats.build_s) / calls
    assert 0.01 < per_call < 0.15
    # Each arm's lines were built in the cluster, and the builds an actor repeats (a
    # piece stolen by an idle actor builds its arms there too) cost little of the
    # job: their count is a poor measure now that a build is cheap (1.67 seen on a
    # quiet host), their time is the one that matters (as in test_pool_prepare.py).
    assert stats.arms_built == spec.num_arms
    repeated_build_s = stats.build_s * (1.0 - 1.0 / stats.duplicate_build_ratio)
    assert repeated_build_s <= 0.15 * (stats.build_s + stats.sample_s), stats
    assert preferred > 1000
    assert 0 < stats.utilisation(pool.num_actors) <= 1.0


async def test_ending_a_job_drops_its_state_in_the_actors(pool: SamplerPool, spec: JobSpec) -> None:
    sampler = pool.open_job(spec, job_id="to-drop")
    await sampler.sample(np.arange(8), np.full(8, 100), SEED)
    key = sampler.stats().state_key
    held = await pool.memory()
    assert sum(m.cache_bytes.get(key, 0) for m in held) > 0
    final = sampler.close()
    assert final is not None and final.samples == 800
    await asyncio.sleep(0.1)
    assert all(key not in m.cache_bytes for m in await pool.memory())
    with pytest.raises(PoolError):
        await sampler.sample(np.arange(2), np.ones(2), SEED)


async def test_jobs_with_the_same_spec_share_the_actors_state(
    pool: SamplerPool, spec: JobSpec
) -> None:
    arms, counts = np.arange(spec.num_arms), np.full(spec.num_arms, 200)
    with pool.open_job(spec, retain_s=30.0) as first:
        await first.sample(arms, counts, SEED)
        built_first = first.stats().builds
    # The next plan of the same grasps, after the first ended: nothing to build.
    with pool.open_job(spec, retain_s=30.0) as again, pool.open_job(spec) as beside:
        got = await again.sample(arms, counts, SEED)
        await beside.sample(arms, counts, SEED)
        assert again.stats().state_key == beside.stats().state_key
        assert again.stats().builds == beside.stats().builds == 0
    assert built_first >= spec.num_arms
    want = PieceSampler(spec).pull_now(arms, counts, SEED)
    for x, y in zip(got, want, strict=True):
        np.testing.assert_array_equal(x, y)
    assert pool.release_idle(older_than_s=0.0) == 1  # dropped on demand
    assert pool.release_idle(older_than_s=0.0) == 0


async def test_an_abandoned_batch_leaves_nothing_behind(pool: SamplerPool, spec: JobSpec) -> None:
    with pool.open_job(spec) as sampler:
        task = asyncio.ensure_future(sampler.sample(np.arange(48), np.full(48, 5000), SEED))
        await asyncio.sleep(0.05)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        assert pool.scheduler.pending_samples(sampler.job_id) == 0
        got = await sampler.sample(np.arange(3), np.full(3, 10), SEED)
        assert [g.size for g in got] == [10, 10, 10]


async def test_bad_batches_are_rejected(pool: SamplerPool, spec: JobSpec) -> None:
    with pool.open_job(spec) as sampler:
        with pytest.raises(ValidationError):
            await sampler.sample(np.array([spec.num_arms]), np.array([1]), SEED)
        assert await sampler.sample(np.array([1]), np.array([0]), SEED) == [pytest.approx([])]
    with pytest.raises(ValidationError):
        pool.open_job(spec, job_id="twice")
        pool.open_job(spec, job_id="twice")
    pool.end_job("twice")


@pytest.mark.slow
async def test_a_small_job_behind_a_large_one_finishes_first(
    pool: SamplerPool, spec: JobSpec
) -> None:
    big_cfg = JobConfig(
        seed=2, budget=1_500_000, batch_size=50_000, max_in_flight=4, stop_on_single_arm=False
    )
    small_cfg = JobConfig(
        seed=3, budget=100_000, batch_size=50_000, max_in_flight=2, stop_on_single_arm=False
    )
    with pool.open_job(spec) as big, pool.open_job(spec) as small:
        big_job = Coordinator(make_job_policy("uniform", big, big_cfg), big, big_cfg)
        big_task = asyncio.ensure_future(big_job.run())
        while big_job.samples < 200_000:
            await asyncio.sleep(0.01)
        small_job = Coordinator(make_job_policy("uniform", small, small_cfg), small, small_cfg)
        small_final = await small_job.run()
        assert not big_task.done()
        big_final = await big_task
        big_stats, small_stats = big.stats(), small.stats()
    assert small_final.samples == 100_000
    assert big_final.samples == 1_500_000
    # Fair share: the small job ran at about half the pool, not behind the big one.
    assert small_stats.wall_s < 0.5 * big_stats.wall_s


def test_a_pool_that_cannot_be_placed_fails_fast(ray_cluster: object) -> None:
    settings = PoolSettings(
        num_actors=1, actor_resources={"no_such_node": 1.0}, start_timeout_s=1.5
    )
    with pytest.raises(PoolError, match="did not start"):
        SamplerPool(settings)


def test_sample_calls_are_not_recorded_as_task_events(pool: SamplerPool) -> None:
    # The GCS keeps every reported task: at a steady plan load that grew gcs_server by
    # 5-15 MiB a minute (docs/reliability.md, F5). The actors are made with task events off.
    assert pool.settings.task_events is False
    assert all(s.handle._ray_enable_task_events is False for s in pool._slots)


async def test_warm_actors_reuse_their_buffers_instead_of_faulting_them_in(
    pool: SamplerPool, spec: JobSpec
) -> None:
    # With glibc's adaptive heap thresholds one of two actors handed every piece's
    # temporaries back to the kernel and faulted them in again: 150,000-320,000 page
    # faults per million samples and 45 % of its rate (bench/bench_pool.py). The
    # actors fix the thresholds at start-up (workers/heap.py).
    infos = await pool.actor_info()
    assert all(i.heap_kept for i in infos)

    def config(seed: int, budget: int) -> JobConfig:
        return JobConfig(
            seed=seed,
            budget=budget,
            batch_size=20_000,
            max_in_flight=4,
            stop_on_single_arm=False,
            stop_on_confidence=False,
        )

    with pool.open_job(spec) as sampler:
        warm = config(1, 100_000)  # builds every arm's lines (new memory, faulted in once)
        await Coordinator(make_job_policy("uniform", sampler, warm), sampler, warm).run()
        before = pool.stats()
        run = config(2, 600_000)
        final = await Coordinator(make_job_policy("uniform", sampler, run), sampler, run).run()
        after = pool.stats()
    pairs = list(zip(after.actors, before.actors, strict=True))
    faults = [a.minor_faults - b.minor_faults for a, b in pairs]
    samples = [a.samples - b.samples for a, b in pairs]
    assert sum(samples) == final.samples == 600_000
    for f, n in zip(faults, samples, strict=True):
        # Measured here: 27-325 per actor alone (also with both cores busy, when calls
        # are five times as many) and up to 678 for 258k samples late in the full suite,
        # whose earlier jobs leave their states and freed pages in the same actors;
        # 1,512-3,463 without the fix. The fixed term covers the first, not the last.
        assert f < 1_000 * n / 1e6 + 600, (faults, samples)
