"""Deadline-aware admission: how long a new job would wait for a running slot.

A job with a deadline that waits ``queued`` behind other jobs is answered
late however well it samples once it runs: a 0.5-s plan admitted behind
sixty others comes back after seconds. :class:`WaitEstimator` predicts the
wait so that :meth:`~graspbandit.service.jobs.JobManager.submit` can answer
``503 saturated`` with ``Retry-After`` at once instead (the robot backs off
or asks another replica), while the wait is still small against the
deadline.

The prediction replays the queue in order: every running job frees its slot
after its *expected run time* minus the time it has run so far, and every
queued job ahead of the new one then holds the earliest free slot for its
expected run time. A job's expected run time is its deadline times a ratio
learned from finished jobs (an exponentially weighted mean of run time ÷
deadline, since most jobs stop at their deadline and some stop earlier, on
their budget or confidence target); before any job has finished the ratio
is 1. Run time counts from the slot being taken, fitting included.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable
from dataclasses import dataclass

__all__ = ["WaitEstimator"]


@dataclass
class WaitEstimator:
    """Expected queueing delay of a new job, from the live jobs' deadlines.

    Parameters
    ----------
    slots : int
        Jobs that run at once (``max_running_jobs``).
    smoothing : float
        Weight of the newest finished job in the run-time ratio (0 < smoothing ≤ 1).
    max_ratio : float
        Ratios above this are clipped (a job whose shape had to be fitted
        first can run several times its deadline; one such job must not shut
        admission for minutes).
    """

    slots: int
    smoothing: float = 0.2
    max_ratio: float = 2.0
    ratio: float = 1.0
    observed: int = 0

    def __post_init__(self) -> None:
        if self.slots < 1:
            raise ValueError(f"slots must be at least 1, got {self.slots}")
        if not 0 < self.smoothing <= 1:
            raise ValueError(f"smoothing must be in (0, 1], got {self.smoothing}")

    def observe(self, run_s: float, deadline_s: float) -> None:
        """A job that held a slot for ``run_s`` seconds under a ``deadline_s`` deadline."""
        if not deadline_s > 0 or not run_s >= 0:
            return
        r = min(self.max_ratio, run_s / deadline_s)
        self.ratio = (
            r if self.observed == 0 else ((1 - self.smoothing) * self.ratio + self.smoothing * r)
        )
        self.observed += 1

    def expected_run_s(self, deadline_s: float) -> float:
        """Expected slot time of a job with this deadline."""
        return self.ratio * deadline_s

    def expected_wait_s(
        self, running: Iterable[tuple[float, float]], queued: Iterable[float]
    ) -> float:
        """Seconds until a new job would get a slot.

        Parameters
        ----------
        running : iterable of (elapsed_s, deadline_s)
            The jobs holding slots: how long each has run, and its deadline.
        queued : iterable of float
            Deadlines of the jobs waiting ahead of the new one, in queue order.
        """
        free = [max(0.0, self.expected_run_s(d) - e) for e, d in running]
        free += [0.0] * max(0, self.slots - len(free))
        heapq.heapify(free)
        while len(free) > self.slots:  # more running than slots (slots were lowered)
            heapq.heappop(free)
        for d in queued:
            t = heapq.heappop(free)
            heapq.heappush(free, t + self.expected_run_s(d))
        return free[0]
