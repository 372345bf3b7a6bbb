"""The client's waiting decisions, sans-I/O: status polling and event-stream reconnection.

:class:`PollSchedule` paces ``Job.wait``; :class:`Reconnect` decides, for
``Job.stream``, where to resume, how long to back off and when to give up. The
clients only sleep and send as told, so each decision is made in one place.
"""

from __future__ import annotations

import random
from collections.abc import Callable

from graspbandit.api.models import JobOut
from graspbandit.client.errors import JobTimeout, TransportError
from graspbandit.client.retry import Retry

__all__ = ["PollSchedule", "Reconnect"]


class PollSchedule:
    """Waits between status polls: ``first``, growing by ``factor`` up to ``longest`` seconds."""

    def __init__(self, first: float = 0.1, factor: float = 1.5, longest: float = 2.0) -> None:
        self._next, self._factor, self._longest = first, factor, longest

    def next(self, remaining: float | None) -> float:
        wait = self._next
        self._next = min(self._longest, self._next * self._factor)
        return wait if remaining is None else max(0.0, min(wait, remaining))


class Reconnect:
    """The reconnect policy of one ``Job.stream``.

    The stream is reopened with ``Last-Event-ID`` after it breaks or closes before
    the job stops, at most ``retry.retries`` times in a row (an event resets the
    count), waiting ``retry.backoff`` between; ``timeout`` seconds after the start
    it gives up with :class:`JobTimeout`.

    Parameters
    ----------
    job_id : str
    timeout : float or None
        Seconds for the whole stream; None: no limit.
    retry : Retry
    rng : random.Random
        Draws the backoff's jitter.
    clock : callable
        Monotonic seconds.
    """

    def __init__(
        self,
        job_id: str,
        timeout: float | None,
        retry: Retry,
        rng: random.Random,
        clock: Callable[[], float],
    ) -> None:
        self.job_id, self.timeout, self.retry, self.rng, self.clock = (
            job_id,
            timeout,
            retry,
            rng,
            clock,
        )
        self.start = clock()
        self.last_event_id: str | None = None  # where a reopened stream resumes
        self.failures = 0  # reconnects since the last event

    def remaining(self) -> float | None:
        """Seconds left (None: no limit); the read timeout of the next connection."""
        return None if self.timeout is None else self.timeout - (self.clock() - self.start)

    def check_time(self, last: JobOut | None, cause: BaseException | None = None) -> None:
        """Raise :class:`JobTimeout` (carrying ``last``) once the time is up."""
        left = self.remaining()
        if left is not None and left <= 0:
            raise JobTimeout(self.job_id, self.timeout, last) from cause

    def on_event(self, event_id: str | None) -> None:
        """An event arrived: resume after it, and the stream is healthy again."""
        self.failures = 0
        self.last_event_id = event_id or self.last_event_id

    def backoff(self, status: JobOut, error: TransportError | None) -> float:
        """Seconds to wait before reopening a stream that ended while the job had ``status``.

        Raises
        ------
        TransportError
            The stream failed ``retry.retries`` times in a row: ``error``, or a
            note that it closed early.
        """
        if self.failures >= self.retry.retries:
            raise error or TransportError(
                f"the event stream of job {self.job_id} closed before the job stopped "
                f"(status {status.status!r})"
            )
        delay = self.retry.backoff(self.failures, self.rng)
        self.failures += 1
        return delay
