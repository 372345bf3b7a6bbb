"""Reading jobs: the anytime view of one job, a page of them, their arms and events.

:class:`JobReads` answers the ``GET`` routes from the live jobs of a
:class:`~graspbandit.service.jobs.JobManager` where it runs them, else from
the store; every store call goes through the
:class:`~graspbandit.service.store.StoreThread`, never on the event loop.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Any

import numpy as np

from graspbandit.api import ArmsOut, JobOut
from graspbandit.service.faults import InvalidRequest, NotFound
from graspbandit.service.jobs import JobManager
from graspbandit.service.store import ACTIVE_STATUSES, JobRow, Store, StoreThread
from graspbandit.service.views import (
    answer_fields,
    arms_out,
    arms_table,
    checkpoint_arms,
    job_out,
    prior_arms,
)

__all__ = ["JobReads"]


class JobReads:
    """The read side of the jobs API (``job_out``, ``list``, ``arms``, ``events``)."""

    def __init__(self, jobs: JobManager, store: Store, db: StoreThread) -> None:
        self.jobs = jobs
        self.store = store
        self.db = db

    async def row(self, job_id: str, owner: str) -> JobRow:
        """The job's row (the live one where it runs here), or :class:`NotFound`."""
        live = self.jobs.own(job_id, owner)
        row = (
            live.row if live is not None else await self.db(self.store.get_job, job_id, light=True)
        )
        if row is None or row.owner != owner:
            raise NotFound("job", job_id)
        return row

    async def job_out(self, job_id: str, owner: str) -> JobOut:
        row = await self.row(job_id, owner)
        live = self.jobs.live.get(job_id)
        return job_out(row, None if live is None else live.answer())

    async def list(
        self, owner: str, *, limit: int, cursor: str | None, status: str | None
    ) -> tuple[list[JobOut], str | None]:
        """A page of ``owner``'s jobs, newest first, and the next page's cursor (or None)."""
        before = None
        if cursor is not None:
            try:
                before = int(cursor)
            except ValueError:
                raise InvalidRequest(
                    "cursor: not a cursor of this server",
                    [("query.cursor", "not a cursor of this server")],
                ) from None
        rows = await self.db(
            self.store.list_jobs, owner, limit=limit + 1, before=before, status=status
        )
        more = len(rows) > limit
        rows = rows[:limit]
        items = []
        for r in rows:
            live = self.jobs.live.get(r.id)
            items.append(job_out(r, None) if live is None else job_out(live.row, live.answer()))
        nxt = str(rows[-1].seq) if more and rows else None
        return items, nxt

    async def arms(self, job_id: str, owner: str, include_lines: bool) -> ArmsOut:
        row = await self.row(job_id, owner)
        live = self.jobs.live.get(job_id)
        table: dict[str, list[Any]] | None = None
        plans = live.plans if live is not None else None
        full: JobRow | None = None
        if live is not None and live.coordinator is not None:
            table = arms_table(live.coordinator.policy)
        else:
            full = await self.db(self.store.get_job, job_id)
            assert full is not None
            if full.result is not None:
                table = full.result.get("arms")
        samples = int((row.snapshot or {}).get("samples", 0))
        if table is None:
            assert full is not None
            table = (
                checkpoint_arms(full.checkpoint) if full.checkpoint else prior_arms(row.settings)
            )
        if live is not None and live.coordinator is not None and live.coordinator.latest:
            samples = live.coordinator.latest.samples
        if include_lines and plans is None:
            full = full or await self.db(self.store.get_job, job_id)
            if full is not None and full.plans is not None:
                plans = [np.asarray(p) for p in full.plans]
        return arms_out(row, table, samples, plans if include_lines else None)

    async def events(self, job_id: str, owner: str) -> AsyncIterator[tuple[str, JobOut]]:
        """``("snapshot", job)`` while the job runs, then one ``("end", job)``."""
        first = await self.job_out(job_id, owner)
        live = self.jobs.live.get(job_id)
        seen = None
        while live is None:  # not running here: follow the store (another replica runs it)
            if first.status not in ACTIVE_STATUSES:
                yield "end", first
                return
            if first.updated_at != seen:
                seen = first.updated_at
                yield "snapshot", first
            await asyncio.sleep(self.jobs.settings.snapshot_interval_s)
            live = self.jobs.live.get(job_id)  # taken over by this replica meanwhile
            first = await self.job_out(job_id, owner)
        yield "snapshot", first
        if not live.started.is_set():
            await live.started.wait()
        coord = live.coordinator
        if coord is not None and not live.done.is_set():
            sub = coord.subscribe()
            try:
                async for snap in sub:
                    if snap.done:
                        break
                    yield (
                        "snapshot",
                        job_out(live.row, answer_fields(snap, live.plans, coord.policy.active_)),
                    )
            finally:
                coord.unsubscribe(sub)
        await live.done.wait()
        yield "end", job_out(live.row)
