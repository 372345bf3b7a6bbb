"""Distributed sampling on Ray: a shared actor pool behind the coordinator's Sampler.

See ``docs/ray.md``. Typical use, one pool per process and one sampler per job::

    pool = SamplerPool()                     # joins GRASPBANDIT_RAY_ADDRESS or starts Ray
    async with pool.open_job(evaluator) as sampler:
        final = await Coordinator(policy, sampler, config).run()
    pool.close()
"""

from graspbandit.workers.pool.pieces import (
    DEFAULT_ARM_BLOCKS,
    DEFAULT_PIECE_SAMPLES,
    JobSpec,
    Piece,
    PieceSampler,
    plan_pieces,
    sample_batch,
)
from graspbandit.workers.pool.pool import (
    ActorStats,
    JobStats,
    PoolError,
    PoolStats,
    RaySampler,
    SamplerPool,
    suggested_batch,
)
from graspbandit.workers.pool.scheduler import Scheduler
from graspbandit.workers.pool.settings import PoolSettings, connect
from graspbandit.workers.pool.worker import SamplerWorker

__all__ = [
    "DEFAULT_ARM_BLOCKS",
    "DEFAULT_PIECE_SAMPLES",
    "ActorStats",
    "JobSpec",
    "JobStats",
    "Piece",
    "PieceSampler",
    "PoolError",
    "PoolSettings",
    "PoolStats",
    "RaySampler",
    "SamplerPool",
    "SamplerWorker",
    "Scheduler",
    "connect",
    "plan_pieces",
    "sample_batch",
    "suggested_batch",
]
