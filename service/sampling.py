"""Samplers: where a job's pulls are executed, behind one async protocol.

A :class:`Sampler` is an async call ``(arms, counts, seed) -> rewards``. The
coordinator owns the seeds: batch ``i`` of a job with seed ``s`` is drawn with
``batch_seed(s, i)``, so a retried batch — on any worker, in any process —
returns the same rewards. :class:`LocalSampler` runs an in-process
:class:`Evaluator` (the numerical core's
:class:`~graspbandit.workers.evaluator.GraspEvaluator`, or a synthetic or
replayed reward model from :mod:`graspbandit.service.rewards`) in a worker
thread, so the event loop keeps serving while numpy works. The Ray pool
implements the same protocol.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspbandit.workers.errors import GraspBanditError

__all__ = [
    "Evaluator",
    "LocalSampler",
    "Sampler",
    "SamplerError",
    "batch_seed",
    "policy_seed",
]

log = logging.getLogger(__name__)

_BATCH_KEY = 1
_POLICY_KEY = 0


class SamplerError(GraspBanditError, RuntimeError):
    """A batch could not be sampled, or came back malformed."""


@runtime_checkable
class Evaluator(Protocol):
    """Draws rewards of arms in-process (the numerical core's evaluator interface).

    Attributes
    ----------
    num_arms : int
    reward_bound : float
        Every reward lies in ``[0, reward_bound]``.
    """

    @property
    def num_arms(self) -> int: ...

    @property
    def reward_bound(self) -> float: ...

    def pull(
        self, arms: ArrayLike, counts: ArrayLike, rng: np.random.Generator
    ) -> list[NDArray[np.float64]]:
        """``counts[i]`` independent rewards of ``arms[i]``; list of A arrays (counts[i],)."""
        ...


@runtime_checkable
class Sampler(Protocol):
    """Executes one batch of pulls asynchronously.

    Implementations must be deterministic in ``seed``: the same
    ``(arms, counts, seed)`` gives the same rewards (a retry is a replay).
    ``preferred_batch_size`` is the pulls per batch it runs best at (None: no
    preference), which a job with ``JobConfig.max_batch_size`` set follows
    (the Ray pool's: one full call per actor at its measured cost).
    """

    @property
    def num_arms(self) -> int: ...

    @property
    def reward_bound(self) -> float: ...

    @property
    def preferred_batch_size(self) -> int | None: ...

    async def sample(
        self, arms: NDArray[np.int64], counts: NDArray[np.int64], seed: np.random.SeedSequence
    ) -> list[NDArray[np.float64]]:
        """Rewards of one batch: a list of A arrays, the i-th of shape (counts[i],).

        Parameters
        ----------
        arms : ndarray of int64, shape (A,)
        counts : ndarray of int64, shape (A,)
        seed : numpy.random.SeedSequence
            Seeds the batch's ``Generator`` (:func:`batch_seed`).
        """
        ...


def batch_seed(job_seed: int, batch: int) -> np.random.SeedSequence:
    """Seed of sample batch ``batch`` of a job: a pure function of ``(job_seed, batch)``.

    ``SeedSequence(job_seed, spawn_key=(1, batch))``: the ``batch``-th child of
    the job's second spawned stream, addressed directly so a retry (or a
    resumed job) needs no spawn history.
    """
    return np.random.SeedSequence(int(job_seed), spawn_key=(_BATCH_KEY, int(batch)))


def policy_seed(job_seed: int) -> np.random.SeedSequence:
    """Seed of a job's policy ``Generator``: the job's first spawned stream."""
    return np.random.SeedSequence(int(job_seed), spawn_key=(_POLICY_KEY,))


class LocalSampler:
    """The in-process sampler: an :class:`Evaluator` run in a worker thread (no Ray).

    Parameters
    ----------
    evaluator : Evaluator
        E.g. :class:`graspbandit.workers.evaluator.GraspEvaluator`.
    concurrency : int
        Batches evaluated at the same time (threads); numpy releases the GIL
        in its kernels, but on a small machine 1 keeps timings honest.
    """

    def __init__(self, evaluator: Evaluator, *, concurrency: int = 1) -> None:
        if concurrency < 1:
            raise ValueError(f"concurrency must be >= 1, got {concurrency}")
        self.evaluator = evaluator
        self.concurrency = concurrency
        self._limits: dict[asyncio.AbstractEventLoop, asyncio.Semaphore] = {}

    @property
    def num_arms(self) -> int:
        return int(self.evaluator.num_arms)

    @property
    def reward_bound(self) -> float:
        return float(self.evaluator.reward_bound)

    @property
    def preferred_batch_size(self) -> int | None:
        """None: any batch size runs as well in-process."""
        return None

    async def sample(
        self, arms: NDArray[np.int64], counts: NDArray[np.int64], seed: np.random.SeedSequence
    ) -> list[NDArray[np.float64]]:
        # One semaphore per event loop: a sampler may outlive the loop it first ran on.
        loop = asyncio.get_running_loop()
        limit = self._limits.get(loop)
        if limit is None:
            self._limits = {lp: sem for lp, sem in self._limits.items() if not lp.is_closed()}
            limit = self._limits[loop] = asyncio.Semaphore(self.concurrency)
        async with limit:
            return await asyncio.to_thread(self.pull_now, arms, counts, seed)

    def pull_now(
        self, arms: NDArray[np.int64], counts: NDArray[np.int64], seed: np.random.SeedSequence
    ) -> list[NDArray[np.float64]]:
        """The synchronous work of :meth:`sample` (what the thread runs)."""
        rng = np.random.default_rng(seed)
        rewards = self.evaluator.pull(np.asarray(arms), np.asarray(counts), rng)
        return [np.asarray(r, dtype=np.float64) for r in rewards]
