"""Job ownership between API replicas: one :class:`LeaseKeeper` per server.

The keeper holds the lease epoch of every job this replica runs, renews the
leases every ``heartbeat_s`` (the heartbeat), tells the job manager about jobs
it lost (another replica took them over after a stall: stop them unwritten)
and claims jobs whose owner stopped heartbeating (resume them from their
checkpoint). With ``heartbeat_s`` ≤ 1 s a dead replica's jobs are running
again elsewhere within ``lease_s`` + 1 s. At shutdown the keeper hands its
leases back at once, after the jobs' last checkpoints, so another replica need
not wait for them to expire.

Every write of a running job carries :meth:`LeaseKeeper.fence`; the store
refuses it once the job has changed hands, so a stalled replica that wakes up
cannot add its samples to a job another replica resumed.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import secrets
import socket
from collections.abc import Awaitable, Callable

from graspbandit.service.store import STORE_ERRORS, Fence, JobRow, Store, StoreThread

__all__ = ["LeaseKeeper", "default_replica_id"]

log = logging.getLogger(__name__)


def default_replica_id() -> str:
    """Host name, pid and a random suffix: unique per process, readable in the store."""
    return f"{socket.gethostname()}-{os.getpid()}-{secrets.token_hex(3)}"


class LeaseKeeper:
    """Leases of this replica's jobs.

    Parameters
    ----------
    store, db : Store, StoreThread
        The shared store, and the thread its calls run on.
    replica_id : str
        This replica's name (``lease_owner``); default :func:`default_replica_id`.
    lease_s, heartbeat_s : float
        Lease length and renewal period, seconds (``heartbeat_s < lease_s``).
    """

    def __init__(
        self,
        store: Store,
        db: StoreThread,
        replica_id: str | None = None,
        lease_s: float = 5.0,
        heartbeat_s: float = 1.0,
    ) -> None:
        if heartbeat_s >= lease_s:
            raise ValueError(f"heartbeat_s ({heartbeat_s}) must be below lease_s ({lease_s})")
        self.store, self.db = store, db
        self.replica_id = replica_id or default_replica_id()
        self.lease_s, self.heartbeat_s = lease_s, heartbeat_s
        self._epochs: dict[str, int] = {}  # lease epoch by job id, for the jobs held here
        self._task: asyncio.Task[None] | None = None
        self.claims = 0
        self.losses = 0
        self._idle: set[str] = set()  # held but not running here at the last beat

    # ---------------------------------------------------------------- held
    def hold(self, row: JobRow) -> None:
        """This replica now runs ``row`` (created leased to it, or claimed)."""
        self._epochs[row.id] = row.lease_epoch

    def drop(self, job_id: str) -> None:
        """The job ended here (its final write is done)."""
        self._epochs.pop(job_id, None)

    def fence(self, job_id: str) -> Fence | None:
        """``(replica_id, epoch)`` for the job's writes; None if it is not held here."""
        epoch = self._epochs.get(job_id)
        return None if epoch is None else (self.replica_id, epoch)

    @property
    def held(self) -> set[str]:
        return set(self._epochs)

    # ----------------------------------------------------------- lifecycle
    async def claim(
        self, *, limit: int = 100, include_own: bool = False, steal: bool = False
    ) -> list[JobRow]:
        rows = await self.db(
            self.store.claim_jobs,
            self.replica_id,
            self.lease_s,
            limit=limit,
            include_own=include_own,
            steal=steal,
        )
        for row in rows:
            self.hold(row)
        self.claims += len(rows)
        return rows

    async def beat(
        self,
        on_lost: Callable[[str], Awaitable[None]],
        on_claimed: Callable[[JobRow], Awaitable[None]],
        capacity: Callable[[], int] | None = None,
        running: Callable[[], set[str]] | None = None,
    ) -> None:
        """One heartbeat: renew, report lost jobs, hand back idle ones, claim orphans.

        ``running``: the jobs running here. A job whose lease this replica holds
        but which stopped here without its final write (the store was down then)
        is handed back after two beats, so it is resumed from its checkpoint
        rather than left ``running`` in the store for ever.
        """
        renewed = await self.db(self.store.renew_leases, self.replica_id, self.lease_s)
        for job_id in self.held - renewed:
            # Cancelled elsewhere, or taken over after a stall.
            self._epochs.pop(job_id, None)
            self.losses += 1
            await on_lost(job_id)
        if running is not None:
            idle = renewed - running()
            stale = idle & self._idle  # two beats in a row: not a job being launched now
            self._idle = idle - stale
            if stale:
                log.warning("handing back %d job(s) that stopped here unwritten", len(stale))
                for job_id in stale:
                    self._epochs.pop(job_id, None)
                await self.db(self.store.release_leases, self.replica_id, stale)
        room = 100 if capacity is None else capacity()
        if room > 0:
            for row in await self.claim(limit=room):
                log.info("took over job %s (lease epoch %d)", row.id, row.lease_epoch)
                await on_claimed(row)

    def start(
        self,
        on_lost: Callable[[str], Awaitable[None]],
        on_claimed: Callable[[JobRow], Awaitable[None]],
        capacity: Callable[[], int] | None = None,
        running: Callable[[], set[str]] | None = None,
    ) -> None:
        """Run :meth:`beat` every ``heartbeat_s`` until :meth:`close`."""

        async def loop() -> None:
            while True:
                await asyncio.sleep(self.heartbeat_s)
                try:
                    await self.beat(on_lost, on_claimed, capacity, running)
                except STORE_ERRORS as exc:  # the store is down: the fence guards the writes
                    log.warning("lease heartbeat failed: %s", exc)
                except Exception:
                    log.exception("lease heartbeat failed")

        self._task = asyncio.create_task(loop(), name="lease heartbeat")

    async def stop_beating(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    async def close(self) -> int:
        """Stop the heartbeat and hand every lease back; returns how many."""
        await self.stop_beating()
        try:
            n = await self.db(self.store.release_leases, self.replica_id)
        except STORE_ERRORS as exc:  # they expire by themselves
            log.warning("could not hand the leases back: %s", exc)
            return 0
        self._epochs.clear()
        return n
