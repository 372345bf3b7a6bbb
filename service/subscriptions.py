"""A subscriber's view of a job's anytime answers (:meth:`Coordinator.subscribe`)."""

from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from graspbandit.service.coordinator import Answer

__all__ = ["Subscription"]


class Subscription:
    """A subscriber's view of a job: an async iterator over answers, latest only.

    Holds at most one answer: publishing replaces an unread one, so the
    producer never waits. Iteration ends after the final answer.
    """

    def __init__(self) -> None:
        self._queue: asyncio.Queue[Answer] = asyncio.Queue(maxsize=1)
        self._finished = False
        self.dropped = 0

    def offer(self, answer: Answer) -> None:
        """Make ``answer`` the next one read, dropping an unread older one."""
        if self._queue.full():
            self._queue.get_nowait()
            self.dropped += 1
        self._queue.put_nowait(answer)

    def __aiter__(self) -> Subscription:
        return self

    async def __anext__(self) -> Answer:
        if self._finished:
            raise StopAsyncIteration
        answer = await self._queue.get()
        if answer.done:
            self._finished = True
        return answer
