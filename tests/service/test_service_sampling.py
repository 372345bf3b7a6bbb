"""Samplers and reward models: batch seeds, the in-process sampler, known-answer rewards."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from graspbandit.service.rewards import RewardTable, ZeroInflatedArms
from graspbandit.service.sampling import (
    Evaluator,
    LocalSampler,
    Sampler,
    batch_seed,
    policy_seed,
)
from graspbandit.workers.errors import ValidationError

B = float(np.sqrt(1.25))


def test_batch_seeds_are_the_spawned_children_of_the_job_seed() -> None:
    children = np.random.SeedSequence(42).spawn(2)
    grandchildren = children[1].spawn(5)
    for i in range(5):
        np.testing.assert_array_equal(
            batch_seed(42, i).generate_state(4), grandchildren[i].generate_state(4)
        )
    np.testing.assert_array_equal(policy_seed(42).generate_state(4), children[0].generate_state(4))
    assert not np.array_equal(
        batch_seed(42, 0).generate_state(4), batch_seed(43, 0).generate_state(4)
    )


async def test_local_sampler_is_deterministic_in_the_seed(arms20: ZeroInflatedArms) -> None:
    sampler = LocalSampler(arms20)
    assert isinstance(sampler, Sampler) and isinstance(arms20, Evaluator)
    arms, counts = np.array([3, 1, 7]), np.array([5, 0, 2])
    a = await sampler.sample(arms, counts, batch_seed(1, 4))
    b = await sampler.sample(arms, counts, batch_seed(1, 4))
    c = await sampler.sample(arms, counts, batch_seed(1, 5))
    assert [x.shape for x in a] == [(5,), (0,), (2,)]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])


class _SlowEvaluator:
    num_arms, reward_bound = 2, 1.0

    def pull(self, arms, counts, rng):
        time.sleep(0.2)  # numpy-heavy work stands in here
        return [np.zeros(c) for c in counts]


async def test_local_sampler_does_not_block_the_event_loop() -> None:
    sampler = LocalSampler(_SlowEvaluator())
    ticks = 0

    async def ticker() -> None:
        nonlocal ticks
        while True:
            await asyncio.sleep(0.01)
            ticks += 1

    t = asyncio.create_task(ticker())
    await sampler.sample(np.array([0]), np.array([1]), batch_seed(0, 0))
    t.cancel()
    assert ticks >= 3  # about 20 if the loop ran freely; 0 if the thread held it


def test_zero_inflated_means_are_exact() -> None:
    arms = ZeroInflatedArms(np.array([0.2, 0.7, 1.0]), np.array([0.5, 0.1, 0.3]), B, 5.0)
    x = np.stack(arms.pull(np.arange(3), np.full(3, 40_000), np.random.default_rng(0)))
    assert (x >= 0).all() and (x <= B).all()
    se = x.std(axis=1) / np.sqrt(x.shape[1])
    assert np.all(np.abs(x.mean(axis=1) - arms.means) < 4 * se)
    np.testing.assert_allclose((x == 0).mean(axis=1), [0.8, 0.3, 0.0], atol=0.01)


def test_random_zero_inflated_instance_has_the_promised_gap() -> None:
    arms = ZeroInflatedArms.random(50, np.random.default_rng(3), best_gap=0.25)
    top = np.sort(arms.means)[::-1]
    assert top[0] == pytest.approx(1.25 * top[1])
    assert (arms.success < 1).sum() > 40  # most grasps fail sometimes


def test_zero_inflated_is_validated() -> None:
    with pytest.raises(ValidationError):
        ZeroInflatedArms(np.array([1.2]), np.array([0.3]))
    with pytest.raises(ValidationError):
        ZeroInflatedArms(np.array([0.5]), np.array([2.0]))
    with pytest.raises(ValidationError):
        ZeroInflatedArms(np.array([0.5]), np.array([0.3])).pull([1], [1], np.random.default_rng())


def test_reward_table_replays_stored_samples(tmp_path) -> None:
    rng = np.random.default_rng(0)
    samples = (rng.random((4, 50)) * (rng.random((4, 50)) < 0.4)).astype(np.float32)
    path = tmp_path / "t.npz"
    np.savez(path, samples=samples, reward_bound=np.float64(B), meta=np.array('{"object": "x"}'))
    table = RewardTable.load(path)
    assert table.num_arms == 4 and table.meta["object"] == "x"
    np.testing.assert_allclose(table.means, samples.mean(axis=1, dtype=np.float64))
    out = table.pull([2, 0], [500, 3], rng)
    assert out[0].dtype == np.float64 and out[0].shape == (500,)
    assert set(out[0].astype(np.float32)) <= set(samples[2])
    with pytest.raises(ValidationError):
        RewardTable(np.zeros(3), B)


@pytest.fixture(scope="module")
def grasp_evaluator():
    """A small real evaluator over the numerical core (GPIS + Ferrari–Canny)."""
    from graspbandit.api.grasps import random_grasps
    from graspbandit.workers.evaluator import GraspEvaluator, validate_plans
    from graspbandit.workers.gpis import GPIS
    from graspbandit.workers.mass import mass_properties
    from graspbandit.workers.objects import make_object

    obj = make_object("tape_roll", n=15)
    gpis = GPIS(seed=0).fit(obj.observations)
    mp = mass_properties(gpis)
    plans = random_grasps(mp.center_of_mass, mp.torque_scale, 6, np.random.default_rng(0))
    return GraspEvaluator(gpis, validate_plans(plans), line_points=20)


async def test_local_sampler_over_the_numerical_core(grasp_evaluator) -> None:
    sampler = LocalSampler(grasp_evaluator)
    assert sampler.num_arms == 6 and sampler.reward_bound == pytest.approx(B)
    arms, counts = np.arange(6), np.full(6, 30)
    a = await sampler.sample(arms, counts, batch_seed(3, 0))
    b = await sampler.sample(arms, counts, batch_seed(3, 0))
    for x, y in zip(a, b, strict=True):
        assert x.shape == (30,) and (x >= 0).all() and (x <= B).all()
        np.testing.assert_array_equal(x, y)


async def test_the_local_backend_fixes_its_heap_thresholds_unless_told_not_to() -> None:
    import ctypes.util

    from graspbandit.service.backends import LocalBackend
    from graspbandit.service.settings import Settings
    from graspbandit.workers.pool.settings import PoolSettings

    libc = ctypes.util.find_library("c")
    glibc = libc is not None and hasattr(ctypes.CDLL(libc), "gnu_get_libc_version")
    backend = LocalBackend(Settings(db=":memory:"))
    assert backend.heap_mb == (64.0, 32.0)
    await backend.start()
    try:
        assert backend.heap_kept is glibc
    finally:
        await backend.close()
    off = LocalBackend(Settings(db=":memory:", pool=PoolSettings(heap_trim_mb=0)))
    await off.start()
    try:
        assert off.heap_mb is None and off.heap_kept is False
    finally:
        await off.close()
