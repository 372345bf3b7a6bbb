"""Distributed sampling on Ray: a shared actor pool behind the coordinator's Sampler.

See ``docs/ray.md``. Typical use, one pool per process and one sampler per job::

    pool = SamplerPool()                     # joins GRASPBANDIT_RAY_ADDRESS or starts Ray
    async with pool.open_job(evaluator) as sampler:
        final = await Coordinator(policy, sampler, config).run()
    pool.close()

Only :mod:`~graspbandit.workers.pool.pool` imports Ray; its names are loaded on
first use, so the pure rooms (pieces, scheduler, ledger, specs, stats, worker)
import without it.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from graspbandit.workers.pool.pieces import (
    DEFAULT_ARM_BLOCKS,
    DEFAULT_PIECE_SAMPLES,
    JobSpec,
    Piece,
    PieceSampler,
    plan_pieces,
    sample_batch,
)
from graspbandit.workers.pool.scheduler import Scheduler
from graspbandit.workers.pool.settings import PoolSettings, connect
from graspbandit.workers.pool.stats import ActorStats, JobStats, PoolStats
from graspbandit.workers.pool.worker import SamplerWorker

if TYPE_CHECKING:
    from graspbandit.workers.pool.pool import PoolError, RaySampler, SamplerPool, suggested_batch

_RAY_NAMES = ("PoolError", "RaySampler", "SamplerPool", "suggested_batch")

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


def __getattr__(name: str) -> Any:
    if name in _RAY_NAMES:
        return getattr(importlib.import_module("graspbandit.workers.pool.pool"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
