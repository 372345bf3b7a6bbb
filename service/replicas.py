"""The store as one API replica sees it: job leases and fenced writes, built in.

:class:`ReplicaStore` wraps the shared :class:`~graspbandit.service.store.Store`
for the job manager, so the manager's code is the same with one process or
many:

* ``create_job`` creates the job leased to this replica, and checks the
  per-key limit (``max_jobs_per_key`` across every replica;
  :class:`~graspbandit.service.store.ActiveJobLimit` → 429) and the
  cluster-wide cap (``max_cluster_jobs``, every key's jobs on every replica;
  :class:`~graspbandit.service.store.ClusterJobLimit` → 503 ``saturated``) in
  the same transaction;
* ``update_job`` of a job held here carries its fence; a write the store
  refuses (the job changed hands) reports the job lost, and the manager stops
  it without writing; a job that ends here is dropped from the held set;
* ``jobs_with_status`` of the active statuses at start claims them instead:
  the jobs of a replica of the same name, those whose lease lapsed and, on a
  single-process SQLite store, every one.

The heartbeat, takeover and hand-back are :class:`~graspbandit.service.leases.LeaseKeeper`'s.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable
from typing import Any

from graspbandit.service.leases import LeaseKeeper
from graspbandit.service.store import (
    ACTIVE_STATUSES,
    Fence,
    JobRow,
    ShapeRow,
    Store,
)

__all__ = ["ReplicaStore"]

log = logging.getLogger(__name__)


class ReplicaStore(Store):
    """``inner`` with this replica's leases (see the module docstring).

    Parameters
    ----------
    inner : Store
        The shared store.
    keeper : LeaseKeeper
        This replica's leases.
    max_active : int or None
        Queued + running jobs per owner, across replicas.
    max_total : int or None
        Queued + running jobs of every owner, across replicas (None: no cap).
    on_lost : callable or None
        Called with a job id when a fenced write finds the job taken over.
    single_writer : bool
        The store serves one process only (SQLite): claim every active job at start.
    """

    def __init__(
        self,
        inner: Store,
        keeper: LeaseKeeper,
        *,
        max_active: int | None = None,
        max_total: int | None = None,
        on_lost: Callable[[str], None] | None = None,
        single_writer: bool = False,
    ) -> None:
        self.inner, self.keeper = inner, keeper
        self.max_active, self.max_total = max_active, max_total
        self.on_lost = on_lost
        self.single_writer = single_writer
        self.schema_version = inner.schema_version
        self.refused_writes = 0

    # ------------------------------------------------------- leased jobs
    def create_job(
        self,
        row: JobRow,
        idempotency: tuple[str, str] | None = None,
        *,
        max_active: int | None = None,
        max_total: int | None = None,
        lease_ttl_s: float | None = None,
    ) -> JobRow:
        row.lease_owner = self.keeper.replica_id
        stored = self.inner.create_job(
            row,
            idempotency,
            max_active=self.max_active if max_active is None else max_active,
            max_total=self.max_total if max_total is None else max_total,
            lease_ttl_s=self.keeper.lease_s if lease_ttl_s is None else lease_ttl_s,
        )
        if stored.id == row.id:
            self.keeper.hold(stored)
        return stored

    def update_job(self, job_id: str, *, fence: Fence | None = None, **fields: Any) -> bool:
        fence = fence or self.keeper.fence(job_id)
        if fence is None:
            # Not held here (lost, or never ours): a replica writes only the jobs it runs.
            self.refused_writes += 1
            return False
        written = self.inner.update_job(job_id, fence=fence, **fields)
        if not written:
            self.refused_writes += 1
            self.keeper.drop(job_id)
            log.warning("job %s was taken over by another replica; stopping it here", job_id)
            if self.on_lost is not None:
                self.on_lost(job_id)
        elif fields.get("status") not in (None, *ACTIVE_STATUSES):
            self.keeper.drop(job_id)  # its last write
        return written

    def cancel_elsewhere(self, job_id: str) -> bool:
        """Cancel an active job another replica runs (or none yet): its owner's next
        heartbeat finds the job no longer active and stops it unwritten."""
        for _ in range(3):  # the lease may change hands between the read and the write
            row = self.inner.get_job(job_id, light=True)
            if row is None or row.status not in ACTIVE_STATUSES:
                return False
            fence = None if row.lease_owner is None else (row.lease_owner, row.lease_epoch)
            fields: dict[str, Any] = {
                "status": "cancelled",
                "finished_at": time.time(),
                "checkpoint": None,
            }
            if self.inner.update_job(job_id, fence=fence, **fields):
                return True
        return False

    def jobs_with_status(self, statuses: Iterable[str]) -> list[JobRow]:
        statuses = list(statuses)
        if set(statuses) != set(ACTIVE_STATUSES):
            return self.inner.jobs_with_status(statuses)
        rows = self.inner.claim_jobs(
            self.keeper.replica_id,
            self.keeper.lease_s,
            limit=1_000_000,
            include_own=True,
            steal=self.single_writer,
        )
        for row in rows:
            self.keeper.hold(row)
        return rows

    # -------------------------------------------------------- delegated
    def set_api_key_hashes(self, hashes: Iterable[str]) -> None:
        self.inner.set_api_key_hashes(hashes)

    def api_key_hashes(self) -> set[str]:
        return self.inner.api_key_hashes()

    def put_shape(self, row: ShapeRow, owner: str) -> None:
        self.inner.put_shape(row, owner)

    def add_shape_owner(self, shape_id: str, owner: str) -> bool:
        return self.inner.add_shape_owner(shape_id, owner)

    def list_shape_ids(self, owner: str, limit: int = 100) -> list[str]:
        return self.inner.list_shape_ids(owner, limit)

    def get_shape(self, shape_id: str, owner: str | None = None) -> ShapeRow | None:
        return self.inner.get_shape(shape_id, owner)

    def find_idempotent(self, owner: str, key: str, request_hash: str) -> JobRow | None:
        return self.inner.find_idempotent(owner, key, request_hash)

    def get_job(self, job_id: str, *, light: bool = False) -> JobRow | None:
        return self.inner.get_job(job_id, light=light)

    def list_jobs(
        self, owner: str, *, limit: int, before: int | None = None, status: str | None = None
    ) -> list[JobRow]:
        return self.inner.list_jobs(owner, limit=limit, before=before, status=status)

    def count_jobs_by_status(self) -> dict[str, int]:
        return self.inner.count_jobs_by_status()

    def count_active_jobs(self, owner: str) -> int:
        return self.inner.count_active_jobs(owner)

    def now(self) -> float:
        return self.inner.now()

    def claim_jobs(self, owner: str, ttl_s: float, **kw: Any) -> list[JobRow]:
        return self.inner.claim_jobs(owner, ttl_s, **kw)

    def renew_leases(self, owner: str, ttl_s: float) -> set[str]:
        return self.inner.renew_leases(owner, ttl_s)

    def release_leases(self, owner: str, job_ids: Iterable[str] | None = None) -> int:
        return self.inner.release_leases(owner, job_ids)

    def close(self) -> None:
        self.inner.close()

    def __getattr__(self, name: str) -> Any:
        # The backend's own attributes (a test reaches SQLite's connection as ``_db``).
        return getattr(self.inner, name)
