"""The local backend's set-up (#15 item 2): a worker thread builds the job's line
distributions in chunks while the other threads sample the arms already built, and the
rewards are those of an evaluator that built everything first."""

from __future__ import annotations

import numpy as np

from graspbandit.api.grasps import random_grasps
from graspbandit.service.backends import LocalBackend
from graspbandit.service.coordinator import Coordinator, JobConfig, StopReason, make_job_policy
from graspbandit.service.settings import Settings
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.mass import mass_properties


class Recording:
    """A job sampler that records each batch it was sent (arms, pulls, seed)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.sent: list[tuple[np.ndarray, np.ndarray, np.random.SeedSequence]] = []

    num_arms = property(lambda self: self.inner.num_arms)
    reward_bound = property(lambda self: self.inner.reward_bound)
    preferred_batch_size = property(lambda self: self.inner.preferred_batch_size)
    prepare = property(lambda self: self.inner.prepare)

    async def sample(self, arms, counts, seed):
        self.sent.append((np.asarray(arms).copy(), np.asarray(counts).copy(), seed))
        return await self.inner.sample(arms, counts, seed)


def evaluator(gpis, n: int) -> GraspEvaluator:
    mp = mass_properties(gpis)
    plans = list(random_grasps(mp.center_of_mass, mp.torque_scale, n, np.random.default_rng(4)))
    return GraspEvaluator(
        gpis, plans, center_of_mass=mp.center_of_mass, torque_scale=mp.torque_scale
    )


async def test_local_setup_overlaps_sampling_and_rewards_match_a_built_evaluator(
    ellipse_gpis, tmp_path
) -> None:
    backend = LocalBackend(Settings(db=str(tmp_path / "db.sqlite"), sampler="local"))
    await backend.start()
    try:
        ev = evaluator(ellipse_gpis, 60)
        sampler = Recording(backend.sampler(ev, job_id="j", shared=True))
        config = JobConfig(seed=9, batch_size=64, max_in_flight=2, budget=1500, overlap_setup=True)
        policy = make_job_policy("uniform", sampler, config)
        coord = Coordinator(policy, sampler, config)
        final = await coord.run()
    finally:
        await backend.close()
    assert final.stop_reason is StopReason.BUDGET and final.samples == 1500
    # The first batch went out before the set-up ended (or the budget was spent first),
    # and only built arms were pulled.
    assert coord.first_batch_s is not None
    assert coord.setup.ended_at is None or coord.first_batch_s < coord.setup.ended_at
    for arm in np.flatnonzero(coord.policy.pulls_).tolist():
        start = int(ev.line_start[arm])
        assert all(line in ev.cache for line in range(start, start + ev.arm_lines[arm]))
    # The first batch asked only for arms built by then: not all of them (set-up was
    # still running). Which chunk had ended is a race since set-up got ~3x faster
    # (branch s7setup): "only the first chunk's arms" failed 2 runs in 6.
    first_arms = sampler.sent[0][0]
    assert np.unique(first_arms).size < 60
    # Rewards do not depend on what was built when: replay every batch on a fresh
    # evaluator that builds all arms first, and the policy's statistics come out equal.
    ref = evaluator(ellipse_gpis, 60)
    ref.prepare(np.arange(60))
    total = np.zeros(60)
    pulls = np.zeros(60, dtype=np.int64)
    for arms, counts, seed in sampler.sent:
        rewards = ref.pull(arms, counts, np.random.default_rng(seed))
        for a, r in zip(arms.tolist(), rewards, strict=True):
            total[a] += r.sum()
            pulls[a] += r.size
    assert np.array_equal(pulls, coord.policy.pulls_)
    sampled = pulls > 0
    np.testing.assert_allclose(coord.policy.means_[sampled], total[sampled] / pulls[sampled])
