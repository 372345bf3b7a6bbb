"""Arms that become available while a job samples: the set-up the coordinator overlaps.

A sampler may build its arms' line distributions ahead of their pulls: it has
a coroutine ``prepare(order, ready)`` that builds the arms in ``order`` (in
chunks, or in parallel on the actors) and calls ``ready(arms)`` as each part
is built. :class:`ArmSetup` runs it for a :class:`~.coordinator.Coordinator`
and keeps what the coordinator needs to send pulls only for ready arms:

* the order comes from the policy (``policy.setup_order()`` where the policy
  has one), else from the job (``JobConfig.setup_order``: the service's
  nominal-quality order, most promising plans first), else index order;
* pulls the policy asks for on an arm not ready yet are *parked*: the policy
  keeps them in flight (so its next pulls spread elsewhere) and they go out,
  as batches of their own, once the arm is ready;
* a policy with ``withhold(arms)`` / ``make_available(arms)`` (docs/policies.md)
  has every arm withheld at the start and made available as it is built: it
  then asks for, and recommends, built arms only, and nothing is parked.

Rewards never depend on this: an arm pulled before its set-up ends (a
resumed batch, a failed set-up) builds its lines in the pull.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspbandit.workers.errors import ValidationError

__all__ = ["ArmSetup"]

log = logging.getLogger(__name__)

IntArray = NDArray[np.int64]


class ArmSetup:
    """The set-up of one job's arms and the pulls parked until their arms are ready.

    Parameters
    ----------
    num_arms : int
    elapsed : callable
        The job's elapsed seconds (the coordinator's clock).
    """

    def __init__(self, num_arms: int, elapsed: Callable[[], float]) -> None:
        self.num_arms = num_arms
        self._elapsed = elapsed
        self.available: NDArray[np.bool_] | None = None  # None: every arm is available
        self.parked = np.zeros(num_arms, dtype=np.int64)
        self._event = asyncio.Event()
        self._task: asyncio.Future[Any] | None = None
        self._tell: Callable[[IntArray], Any] | None = None
        self.started_at: float | None = None  # elapsed s when the set-up began
        self.ended_at: float | None = None  # elapsed s when the last arm became ready

    # ------------------------------------------------------------ running
    def start(self, sampler: Any, policy: Any, order: Any = None) -> None:
        """Start ``sampler.prepare`` (when it has one) in the order ``policy`` prefers,
        else in ``order`` (a permutation of the arms), else in index order."""
        prepare = getattr(sampler, "prepare", None)
        if prepare is None or self._task is not None:
            return
        order_of = getattr(policy, "setup_order", None)
        if order_of is not None:
            order = order_of()
        if order is None:
            order = np.arange(self.num_arms, dtype=np.int64)
        order = np.asarray(order, dtype=np.int64).ravel()
        if not np.array_equal(np.sort(order), np.arange(self.num_arms)):
            raise ValidationError(
                "job.setup_order", f"must be a permutation of the {self.num_arms} arms"
            )
        self._tell = getattr(policy, "make_available", None)
        withhold = getattr(policy, "withhold", None)
        if withhold is not None:  # the policy hands out, and names, only arms made available
            withhold(np.arange(self.num_arms))
        self.available = np.zeros(self.num_arms, dtype=bool)
        self.started_at = self._elapsed()
        self._task = asyncio.ensure_future(prepare(order, self.ready))

    def ready(self, arms: Any) -> None:
        """The sampler built ``arms``: they may be pulled (harmless after the stop)."""
        if self.available is None:
            return
        a = np.asarray(arms, dtype=np.int64).ravel()
        fresh = a[~self.available[a]]
        if not fresh.size:
            return
        self.available[fresh] = True
        if self._tell is not None:
            self._tell(fresh)
        if self.ended_at is None and self.available.all():
            self.ended_at = self._elapsed()
        self._event.set()

    @property
    def running(self) -> bool:
        return self._task is not None and not self._task.done()

    def waiters(self) -> list[asyncio.Future[Any]]:
        """Futures to wait on beside the batches: an arm became ready, the set-up ended."""
        if not self.running:
            return []
        assert self._task is not None
        return [asyncio.ensure_future(self._event.wait()), self._task]

    def after_wait(self, waiters: list[asyncio.Future[Any]]) -> None:
        """Clean up :meth:`waiters`; a set-up that ended leaves no arm unavailable."""
        if waiters:
            waiters[0].cancel()
            self._event.clear()
        task = self._task
        if task is None or not task.done() or self.available is None:
            return
        if not task.cancelled() and task.exception() is not None:
            log.warning(
                "set-up of the arms failed (%r): they build in their pulls", task.exception()
            )
        if not self.available.all():
            self.ready(np.flatnonzero(~self.available))

    async def stop(self) -> None:
        if self.running:
            assert self._task is not None
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)

    # ------------------------------------------------------------ parking
    @property
    def parked_pulls(self) -> int:
        return int(self.parked.sum())

    def saturated(self, batch_size: int) -> bool:
        """Enough pulls wait for set-up: ask the policy for no more until arms are ready."""
        if self.available is None:
            return False
        parked = self.parked_pulls
        return parked > 0 and parked >= max(batch_size, 2 * int((~self.available).sum()))

    def park(self, arms: IntArray, pulls: IntArray) -> tuple[IntArray, IntArray]:
        """Park the pulls of arms not ready; returns the rest ``(arms, pulls)``."""
        if self.available is None:
            return arms, pulls
        ok = self.available[arms]
        if ok.all():
            return arms, pulls
        np.add.at(self.parked, arms[~ok], pulls[~ok])
        return arms[ok], pulls[ok]

    def take(self, size: int) -> tuple[IntArray, IntArray] | None:
        """Parked pulls of arms ready now, at most ``size`` (about: one arm's are split)."""
        if self.available is None or not self.parked.any():
            return None
        arms = np.flatnonzero((self.parked > 0) & self.available)
        if not arms.size:
            return None
        pulls = self.parked[arms].copy()
        over = np.cumsum(pulls) > size
        if over[0]:  # the first arm alone is over the size: send part of its pulls
            arms, pulls = arms[:1], np.array([size], dtype=np.int64)
        elif over.any():
            arms, pulls = arms[~over], pulls[~over]
        self.parked[arms] -= pulls
        return arms.astype(np.int64), pulls.astype(np.int64)

    def drain(self) -> tuple[IntArray, IntArray] | None:
        """Every parked pull, now no longer parked (the job stops)."""
        out = self.peek()
        self.parked[:] = 0
        return out

    def peek(self) -> tuple[IntArray, IntArray] | None:
        arms = np.flatnonzero(self.parked)
        if not arms.size:
            return None
        return arms.astype(np.int64), self.parked[arms].copy()

    def setup_s(self) -> float | None:
        """Seconds from the start of the set-up to the last arm ready (None: not yet/none)."""
        if self.started_at is None or self.ended_at is None:
            return None
        return self.ended_at - self.started_at
