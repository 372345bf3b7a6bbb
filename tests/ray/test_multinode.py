"""A real multi-node cluster on this machine: pulls spread over raylets, a node is lost.

Two worker nodes (extra raylets, each with its own object store) join the
session's cluster with a custom resource, so this test's pool lands on them
and nowhere else. One node is removed in the middle of a job.
"""

from __future__ import annotations

import asyncio

import pytest

from graspbandit.service.coordinator import Coordinator, JobConfig, make_job_policy
from graspbandit.workers.pool import JobSpec, PieceSampler, PoolSettings, SamplerPool

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

NODE_RESOURCE = "graspbandit_test_node"
CONFIG = JobConfig(
    seed=4, budget=360_000, batch_size=30_000, max_in_flight=1, stop_on_single_arm=False
)


async def _job(sampler: object) -> Coordinator:
    policy = make_job_policy("successive_elimination", sampler, CONFIG)
    return Coordinator(policy, sampler, CONFIG)


async def test_pulls_spread_over_nodes_and_a_lost_node_costs_only_time(
    ray_cluster: object, spec: JobSpec
) -> None:
    nodes = [
        ray_cluster.add_node(
            num_cpus=1, resources={NODE_RESOURCE: 1}, object_store_memory=80 * 2**20
        )
        for _ in range(2)
    ]
    ray_cluster.wait_for_nodes()
    pool = SamplerPool(
        PoolSettings(num_actors=2, actor_resources={NODE_RESOURCE: 1}, call_timeout_s=20.0)
    )
    try:
        infos = await pool.actor_info()
        assert {i.node_id for i in infos} == {n.node_id for n in nodes}
        with pool.open_job(spec) as sampler:
            job = await _job(sampler)
            task = asyncio.ensure_future(job.run())
            while job.samples < 120_000:
                await asyncio.sleep(0.002)
            spread = dict(sampler.stats().samples_by_node)
            victim = next(n for n in nodes if n.node_id == infos[0].node_id)
            ray_cluster.remove_node(victim)
            nodes.remove(victim)
            final = await asyncio.wait_for(task, 90)
            stats = sampler.stats()
        reference = await (await _job(PieceSampler(spec))).run()
        assert len(spread) == 2 and min(spread.values()) > 0  # both raylets sampled
        assert final.samples == stats.samples == reference.samples == CONFIG.budget
        assert final.recommendation == reference.recommendation
        assert final.top_k == reference.top_k
        assert final.retries == 0
        # The survivor finished the job; the lost node's actor cannot come back.
        assert stats.samples_by_node[nodes[0].node_id] > spread[nodes[0].node_id]
        assert not pool.stats().actors[0].healthy
    finally:
        pool.close()
        for n in nodes:
            ray_cluster.remove_node(n)
