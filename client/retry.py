"""The retry policy: when and how long to wait before sending a request again.

Sans-I/O: :class:`Retry` is the configuration and :class:`Attempts` the state of
one call's tries; both clients ask them and do only the sending and sleeping.
"""

from __future__ import annotations

import logging
import random
from dataclasses import dataclass

import httpx

from graspbandit.client.decoding import parse_retry_after, transport_error

__all__ = ["Attempts", "Retry"]

log = logging.getLogger("graspbandit.client")


@dataclass(frozen=True)
class Retry:
    """When and how long to wait before sending a request again.

    A request is retried on a connection error (connect, connect timeout, pool
    timeout: the server never saw it) and on a status in ``statuses``. Errors
    after the request went out (read/write errors and timeouts, a dropped
    connection) are retried only for *replayable* requests: ``GET``, ``DELETE``
    and submits carrying an ``Idempotency-Key``.

    The n-th retry (n = 0, 1, …) waits ``min(backoff_max, backoff_factor·2ⁿ)``
    scaled by a uniform factor in ``[1 - jitter, 1]``, or exactly the server's
    ``Retry-After`` when it sent one. A ``Retry-After`` above ``retry_after_max``
    is not waited for: the error is raised at once, carrying ``retry_after``.

    Attributes
    ----------
    retries : int
        Retries after the first attempt (0 disables retrying).
    backoff_factor : float
        First wait, seconds.
    backoff_max : float
        Longest computed wait, seconds.
    jitter : float
        In [0, 1]: 0 waits exactly the computed backoff, 1 is "full jitter".
    statuses : frozenset of int
        Response statuses that are retried (502, 503, 504 by default; 429 is
        not: too many concurrent jobs do not end by waiting a second).
    retry_after_max : float
        Longest ``Retry-After`` honoured, seconds.
    """

    retries: int = 3
    backoff_factor: float = 0.5
    backoff_max: float = 30.0
    jitter: float = 0.5
    statuses: frozenset[int] = frozenset({502, 503, 504})
    retry_after_max: float = 120.0

    def __post_init__(self) -> None:
        if self.retries < 0:
            raise ValueError(f"retries must be >= 0, got {self.retries}")
        if self.backoff_factor < 0 or self.backoff_max < 0:
            raise ValueError("backoff_factor and backoff_max must be >= 0")
        if not 0.0 <= self.jitter <= 1.0:
            raise ValueError(f"jitter must be in [0, 1], got {self.jitter}")

    @classmethod
    def coerce(cls, value: int | Retry | None) -> Retry:
        if value is None:
            return cls(retries=0)
        if isinstance(value, Retry):
            return value
        return cls(retries=int(value))

    def backoff(self, attempt: int, rng: random.Random) -> float:
        """Seconds to wait before retry number ``attempt`` (0-based), without ``Retry-After``."""
        base = min(self.backoff_max, self.backoff_factor * 2.0**attempt)
        return base * (1.0 - self.jitter * rng.random())

    def after_response(
        self, attempt: int, response: httpx.Response, rng: random.Random
    ) -> float | None:
        """Seconds to wait before retrying after ``response``, or None to stop."""
        if attempt >= self.retries or response.status_code not in self.statuses:
            return None
        retry_after = parse_retry_after(response.headers.get("Retry-After"))
        if retry_after is None:
            return self.backoff(attempt, rng)
        return retry_after if retry_after <= self.retry_after_max else None

    def after_error(
        self, attempt: int, exc: httpx.TransportError, replayable: bool, rng: random.Random
    ) -> float | None:
        """Seconds to wait before retrying after a transport error, or None to stop."""
        if attempt >= self.retries:
            return None
        unsent = isinstance(exc, httpx.ConnectError | httpx.ConnectTimeout | httpx.PoolTimeout)
        return self.backoff(attempt, rng) if unsent or replayable else None


class Attempts:
    """The tries of one request under a :class:`Retry`: each answer or transport
    error in, how long to wait before the next try out.

    Parameters
    ----------
    retry : Retry
    request : httpx.Request
        What is sent (again); it names the call in logs and errors.
    replayable : bool
        Whether the request may be sent again after it went out (see :class:`Retry`).
    rng : random.Random
        Draws the jitter.
    """

    def __init__(
        self, retry: Retry, request: httpx.Request, replayable: bool, rng: random.Random
    ) -> None:
        self.retry, self.request, self.replayable, self.rng = retry, request, replayable, rng
        self.attempt = 0  # tries made so far, less one

    def after_response(self, response: httpx.Response) -> float | None:
        """Seconds to wait before trying again, or None: ``response`` is the answer."""
        delay = self.retry.after_response(self.attempt, response, self.rng)
        if delay is not None:
            self._next(delay, f"status {response.status_code}")
        return delay

    def after_error(self, exc: httpx.TransportError) -> float:
        """Seconds to wait before trying again.

        Raises
        ------
        TransportError
            No more tries: the error, naming the request and the tries made.
        """
        delay = self.retry.after_error(self.attempt, exc, self.replayable, self.rng)
        if delay is None:
            raise transport_error(self.request, exc, self.attempt + 1) from exc
        self._next(delay, type(exc).__name__)
        return delay

    def _next(self, delay: float, why: str) -> None:
        log.warning(
            "%s %s: %s; retry %d/%d in %.2f s",
            self.request.method,
            self.request.url,
            why,
            self.attempt + 1,
            self.retry.retries,
            delay,
        )
        self.attempt += 1
