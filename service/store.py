"""Persistence of keys, shapes and jobs behind a small interface.

:class:`Store` is what the server needs. Two implementations:

* :class:`~graspbandit.service.store_sqlite.SQLiteStore`, the embedded default:
  one SQLite file in WAL mode, for one API process.
* :class:`~graspbandit.service.store_postgres.PostgresStore`, selected with
  ``GRASPBANDIT_DB=postgresql://…``: one database shared by API replicas.

JSON columns hold the request, the resolved settings, the latest anytime
snapshot, the coordinator checkpoint and the final result, so any replica (or
a restarted server) can list finished jobs and resume running ones. Every
method is one short transaction, called from the server's :class:`StoreThread`.

A running job is owned by one replica through a **lease** in its row:
``lease_owner`` (the replica's id), ``lease_expires`` (the store's clock,
seconds since the epoch) and ``lease_epoch``, raised by one at every change of
owner. The owner renews its leases (:meth:`Store.renew_leases`, the
heartbeat); another replica claims a job whose lease lapsed
(:meth:`Store.claim_jobs`) and resumes it from its last checkpoint. Writes of
a running job are fenced by ``(owner, epoch)``, so a replica that lost a job
can no longer write its samples into it: none is counted twice.
"""

from __future__ import annotations

import asyncio
import functools
import sqlite3
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

__all__ = [
    "ACTIVE_STATUSES",
    "STORE_ERRORS",
    "ActiveJobLimit",
    "ClusterJobLimit",
    "Fence",
    "IdempotencyConflict",
    "JobRow",
    "SQLiteStore",  # noqa: F822 - loaded on first use (module __getattr__)
    "ShapeRow",
    "Store",
    "StoreError",
    "StoreThread",
    "open_store",
]

ACTIVE_STATUSES = ("queued", "running")
T = TypeVar("T")

Fence = tuple[str, int]
"""``(lease_owner, lease_epoch)`` a fenced write must still match."""


class StoreError(Exception):
    """A store backend failed; ``full``: it is out of space (else unavailable).

    SQLite raises :class:`sqlite3.Error` as before; the PostgreSQL store raises
    this, chained to the driver's error. ``service/errors.py`` maps both to HTTP.
    """

    def __init__(self, message: str, *, full: bool = False) -> None:
        super().__init__(message)
        self.message, self.full = message, full


STORE_ERRORS: tuple[type[Exception], ...] = (sqlite3.Error, StoreError)
"""What a caller catches for "the store failed" (any backend)."""


class IdempotencyConflict(Exception):
    """An idempotency key was reused with a different request body."""

    def __init__(self, job_id: str) -> None:
        super().__init__(job_id)
        self.job_id = job_id


class ActiveJobLimit(Exception):
    """The owner already has ``active`` queued or running jobs (the per-key limit)."""

    def __init__(self, active: int, limit: int) -> None:
        super().__init__(f"{active} active jobs, limit {limit}")
        self.active, self.limit = active, limit


class ClusterJobLimit(Exception):
    """The store already holds ``active`` queued or running jobs, of every owner and every
    replica: the cluster-wide cap (``max_cluster_jobs``)."""

    def __init__(self, active: int, limit: int) -> None:
        super().__init__(f"{active} active jobs in the store, cluster limit {limit}")
        self.active, self.limit = active, limit


@dataclass
class ShapeRow:
    id: str
    request: dict[str, Any]
    record: dict[str, Any]
    created_at: float


@dataclass
class JobRow:
    id: str
    owner: str
    status: str
    request: dict[str, Any]
    settings: dict[str, Any]
    shape_id: str | None = None
    plans: list[Any] | None = None
    snapshot: dict[str, Any] | None = None
    checkpoint: dict[str, Any] | None = None
    result: dict[str, Any] | None = None
    error: str | None = None
    created_at: float = field(default_factory=time.time)
    updated_at: float = field(default_factory=time.time)
    started_at: float | None = None
    finished_at: float | None = None
    seq: int | None = None
    lease_owner: str | None = None
    lease_expires: float | None = None
    lease_epoch: int = 0


JSON_COLUMNS = ("request", "settings", "plans", "snapshot", "checkpoint", "result")
JOB_COLUMNS = (
    "id",
    "owner",
    "status",
    "shape_id",
    "request",
    "settings",
    "plans",
    "snapshot",
    "checkpoint",
    "result",
    "error",
    "created_at",
    "updated_at",
    "started_at",
    "finished_at",
    "lease_owner",
    "lease_expires",
    "lease_epoch",
)
# What a listing or a status read needs: not the request body, plans, checkpoint or the
# final arm table (each can be megabytes for thousands of arms).
LIGHT_COLUMNS = (
    "seq",
    "id",
    "owner",
    "status",
    "shape_id",
    "settings",
    "snapshot",
    "error",
    "created_at",
    "updated_at",
    "started_at",
    "finished_at",
    "lease_owner",
    "lease_expires",
    "lease_epoch",
)
# Columns update_job may set (the lease has its own methods).
UPDATABLE_COLUMNS = JOB_COLUMNS[: JOB_COLUMNS.index("lease_owner")]


class Store(ABC):
    """What the server persists (all methods are synchronous and short)."""

    schema_version: int
    """The schema version after the migrations run at open."""

    # keys
    @abstractmethod
    def set_api_key_hashes(self, hashes: Iterable[str]) -> None:
        """Make ``hashes`` the accepted keys (the configured set replaces the stored one)."""

    @abstractmethod
    def api_key_hashes(self) -> set[str]: ...

    # shapes
    @abstractmethod
    def put_shape(self, row: ShapeRow, owner: str) -> None: ...

    @abstractmethod
    def add_shape_owner(self, shape_id: str, owner: str) -> bool:
        """Grant ``owner`` access to a stored shape; False if there is no such shape."""

    @abstractmethod
    def get_shape(self, shape_id: str, owner: str | None = None) -> ShapeRow | None:
        """The shape, if it exists (and ``owner``, when given, may see it)."""

    @abstractmethod
    def list_shape_ids(self, owner: str, limit: int = 100) -> list[str]:
        """The ids of the shapes ``owner`` may see, newest first (at most ``limit``)."""

    # jobs
    @abstractmethod
    def create_job(
        self,
        row: JobRow,
        idempotency: tuple[str, str] | None = None,
        *,
        max_active: int | None = None,
        max_total: int | None = None,
        lease_ttl_s: float | None = None,
    ) -> JobRow:
        """Insert ``row``; with ``(key, request_hash)`` return the job already made under
        that key instead (same hash) or raise :class:`IdempotencyConflict` (other hash).

        ``max_active``: raise :class:`ActiveJobLimit` if ``row.owner`` already has that
        many queued or running jobs, checked in the same transaction (so across replicas).
        ``max_total``: raise :class:`ClusterJobLimit` if the store already holds that many
        queued or running jobs of any owner, checked in the same transaction and
        serialised with every other creation that checks it (no two replicas can both
        take the last place). An idempotent repeat returns its job before either check.
        ``lease_ttl_s``: create the job leased to ``row.lease_owner`` (epoch 1) until
        that many seconds from the store's clock.
        """

    @abstractmethod
    def find_idempotent(self, owner: str, key: str, request_hash: str) -> JobRow | None:
        """The job made earlier under ``key``; :class:`IdempotencyConflict` if its body differs."""

    @abstractmethod
    def get_job(self, job_id: str, *, light: bool = False) -> JobRow | None:
        """The job; ``light`` leaves out the request, plans, checkpoint and result."""

    @abstractmethod
    def update_job(self, job_id: str, *, fence: Fence | None = None, **fields: Any) -> bool:
        """Set ``fields``; with ``fence=(owner, epoch)`` only while that lease still holds.

        Returns whether the row was written (False: no such job, or the fence failed).
        """

    @abstractmethod
    def list_jobs(
        self, owner: str, *, limit: int, before: int | None = None, status: str | None = None
    ) -> list[JobRow]:
        """Newest first, light rows; ``before``: the ``seq`` of the previous page's last row."""

    @abstractmethod
    def jobs_with_status(self, statuses: Iterable[str]) -> list[JobRow]: ...

    @abstractmethod
    def count_jobs_by_status(self) -> dict[str, int]: ...

    @abstractmethod
    def count_active_jobs(self, owner: str) -> int:
        """Queued and running jobs of ``owner`` (every replica's)."""

    # leases
    @abstractmethod
    def now(self) -> float:
        """The store's clock (seconds since the epoch), the one leases expire by."""

    @abstractmethod
    def claim_jobs(
        self,
        owner: str,
        ttl_s: float,
        *,
        limit: int = 100,
        include_own: bool = False,
        steal: bool = False,
    ) -> list[JobRow]:
        """Lease to ``owner`` the active jobs nobody holds or whose lease lapsed.

        ``include_own``: also those still leased to ``owner`` (a replica restarted under
        the same name takes its jobs back at once); ``steal``: every active job (a
        single-process SQLite store at start: nobody else can be running them).
        Each claimed row comes back in full with its epoch raised; oldest first.
        Concurrent claimers never get the same job.
        """

    @abstractmethod
    def renew_leases(self, owner: str, ttl_s: float) -> set[str]:
        """The heartbeat: extend every active lease ``owner`` holds; returns their job ids.

        A job missing from the answer was taken over: its owner must stop it unwritten.
        """

    @abstractmethod
    def release_leases(self, owner: str, job_ids: Iterable[str] | None = None) -> int:
        """Hand ``owner``'s leases back at once (all, or those of ``job_ids``); how many."""

    @abstractmethod
    def close(self) -> None: ...


class StoreThread:
    """Runs store calls from the event loop on one dedicated thread.

    Not the loop's default executor: abandoned sampling or a long fit there
    must never delay a job's final write (``/v1/plan`` answers after it).
    """

    def __init__(self) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="graspbandit-store")

    async def __call__(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._pool, functools.partial(fn, *args, **kwargs))

    def close(self) -> None:
        self._pool.shutdown(wait=True)


def is_postgres_url(db: str | Path | None) -> bool:
    return isinstance(db, str) and db.startswith(("postgresql://", "postgres://"))


def open_store(path: str | Path | None) -> Store:
    """The store ``path`` names: ``postgresql://…`` (or ``postgres://…``) opens PostgreSQL;
    anything else is a SQLite file (None or ``":memory:"``: in memory)."""
    if is_postgres_url(path):
        from graspbandit.service.store_postgres import PostgresStore

        return PostgresStore(str(path))
    from graspbandit.service.store_sqlite import SQLiteStore

    return SQLiteStore(path)


def __getattr__(name: str) -> Any:
    # ``from graspbandit.service.store import SQLiteStore`` keeps working; the
    # implementation imports this module, so it is loaded on first use.
    if name == "SQLiteStore":
        from graspbandit.service.store_sqlite import SQLiteStore

        return SQLiteStore
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
