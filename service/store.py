"""Persistence of keys, shapes and jobs behind a small interface.

:class:`Store` is what the server needs; :class:`SQLiteStore` implements it on
the standard library's ``sqlite3`` in WAL mode (one connection shared by the
event loop and worker threads, serialised by a lock; every method is one
short transaction). JSON columns hold the request, the resolved settings, the
latest anytime snapshot, the coordinator checkpoint and the final result, so
a restarted server can list finished jobs and resume running ones.
"""

from __future__ import annotations

import asyncio
import functools
import json
import sqlite3
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

__all__ = [
    "ACTIVE_STATUSES",
    "IdempotencyConflict",
    "JobRow",
    "SQLiteStore",
    "ShapeRow",
    "Store",
    "StoreThread",
    "open_store",
    "store_unavailable",
]

ACTIVE_STATUSES = ("queued", "running")
T = TypeVar("T")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS api_keys (
    hash TEXT PRIMARY KEY,
    created_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS shapes (
    id TEXT PRIMARY KEY,
    request TEXT NOT NULL,      -- ShapeCreate JSON: observations + gp spec
    record TEXT NOT NULL,       -- the fitted model: gp, centre of mass, torque scale, ...
    created_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS shape_owners (
    shape_id TEXT NOT NULL,
    owner TEXT NOT NULL,
    PRIMARY KEY (shape_id, owner)
);
CREATE TABLE IF NOT EXISTS jobs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    owner TEXT NOT NULL,
    status TEXT NOT NULL,
    shape_id TEXT,
    request TEXT NOT NULL,
    settings TEXT NOT NULL,
    plans TEXT,                 -- the grasp plans once known (generated ones included)
    snapshot TEXT,              -- latest anytime snapshot (JobOut fields)
    checkpoint TEXT,            -- Coordinator.checkpoint() of a running job
    result TEXT,                -- final snapshot and every arm's statistics
    error TEXT,
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL,
    started_at REAL,
    finished_at REAL
);
CREATE INDEX IF NOT EXISTS jobs_owner ON jobs (owner, seq);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs (status);
CREATE TABLE IF NOT EXISTS idempotency (
    owner TEXT NOT NULL,
    key TEXT NOT NULL,
    request_hash TEXT NOT NULL,
    job_id TEXT NOT NULL,
    created_at REAL NOT NULL,
    PRIMARY KEY (owner, key)
);
"""


def store_unavailable(exc: sqlite3.Error) -> tuple[int, str]:
    """HTTP status and message for a store failure: 507 when full, else 503."""
    text = str(exc)
    if "full" in text.lower():
        return 507, f"the job store is full ({text}); free disk space"
    return 503, f"the job store is unavailable ({type(exc).__name__}: {text})"


class IdempotencyConflict(Exception):
    """An idempotency key was reused with a different request body."""

    def __init__(self, job_id: str) -> None:
        super().__init__(job_id)
        self.job_id = job_id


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


class Store(ABC):
    """What the server persists (all methods are synchronous and short)."""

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
    def create_job(self, row: JobRow, idempotency: tuple[str, str] | None = None) -> JobRow:
        """Insert ``row``; with ``(key, request_hash)`` return the job already made under
        that key instead (same hash) or raise :class:`IdempotencyConflict` (other hash)."""

    @abstractmethod
    def find_idempotent(self, owner: str, key: str, request_hash: str) -> JobRow | None:
        """The job made earlier under ``key``; :class:`IdempotencyConflict` if its body differs."""

    @abstractmethod
    def get_job(self, job_id: str, *, light: bool = False) -> JobRow | None:
        """The job; ``light`` leaves out the request, plans, checkpoint and result."""

    @abstractmethod
    def update_job(self, job_id: str, **fields: Any) -> None: ...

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
    def close(self) -> None: ...


_JSON_COLUMNS = ("request", "settings", "plans", "snapshot", "checkpoint", "result")
_JOB_COLUMNS = (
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
)
# What a listing or a status read needs: not the request body, plans, checkpoint or the
# final arm table (each can be megabytes for thousands of arms).
_LIGHT_COLUMNS = (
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
)


def _dumps(value: Any) -> str | None:
    return None if value is None else json.dumps(value, separators=(",", ":"))


class SQLiteStore(Store):
    """:class:`Store` on one SQLite file (WAL, ``synchronous=NORMAL``).

    Parameters
    ----------
    path : str or Path or None
        Database file; None (or ``":memory:"``) for a private in-memory store.
    """

    def __init__(self, path: str | Path | None) -> None:
        target = ":memory:" if path in (None, ":memory:") else str(path)
        if target != ":memory:":
            Path(target).parent.mkdir(parents=True, exist_ok=True)
        self.path = target
        self._lock = threading.Lock()
        self._db = sqlite3.connect(
            target, check_same_thread=False, isolation_level=None, timeout=30.0
        )
        self._db.row_factory = sqlite3.Row
        with self._lock:
            if target != ":memory:":
                self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.execute("PRAGMA foreign_keys=ON")
            self._db.executescript(_SCHEMA)

    # ------------------------------------------------------------ helpers
    def _rollback(self) -> None:
        # SQLite may have rolled back already (SQLITE_FULL on COMMIT does): a second
        # ROLLBACK would replace the real error with "no transaction is active".
        if self._db.in_transaction:
            self._db.execute("ROLLBACK")

    def _tx(self, sql: str, args: tuple[Any, ...] = ()) -> list[sqlite3.Row]:
        with self._lock:
            return self._db.execute(sql, args).fetchall()

    @staticmethod
    def _job(row: sqlite3.Row) -> JobRow:
        d = dict(row)
        for col in _JSON_COLUMNS:
            if d.get(col) is not None:
                d[col] = json.loads(d[col])
        d.setdefault("request", {})
        return JobRow(**d)

    # --------------------------------------------------------------- keys
    def set_api_key_hashes(self, hashes: Iterable[str]) -> None:
        now = time.time()
        keep = sorted(set(hashes))
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                self._db.execute(
                    f"DELETE FROM api_keys WHERE hash NOT IN ({', '.join('?' * len(keep))})",
                    tuple(keep),
                )
                self._db.executemany(
                    "INSERT OR IGNORE INTO api_keys (hash, created_at) VALUES (?, ?)",
                    [(h, now) for h in keep],
                )
                self._db.execute("COMMIT")
            except BaseException:
                self._rollback()
                raise

    def api_key_hashes(self) -> set[str]:
        return {r["hash"] for r in self._tx("SELECT hash FROM api_keys")}

    # ------------------------------------------------------------- shapes
    def put_shape(self, row: ShapeRow, owner: str) -> None:
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                self._db.execute(
                    "INSERT OR IGNORE INTO shapes (id, request, record, created_at) "
                    "VALUES (?, ?, ?, ?)",
                    (row.id, _dumps(row.request), _dumps(row.record), row.created_at),
                )
                self._db.execute(
                    "INSERT OR IGNORE INTO shape_owners VALUES (?, ?)", (row.id, owner)
                )
                self._db.execute("COMMIT")
            except BaseException:
                self._rollback()
                raise

    def add_shape_owner(self, shape_id: str, owner: str) -> bool:
        with self._lock:
            if (
                self._db.execute("SELECT 1 FROM shapes WHERE id = ?", (shape_id,)).fetchone()
                is None
            ):
                return False
            self._db.execute("INSERT OR IGNORE INTO shape_owners VALUES (?, ?)", (shape_id, owner))
            return True

    def list_shape_ids(self, owner: str, limit: int = 100) -> list[str]:
        rows = self._tx(
            "SELECT s.id FROM shapes s JOIN shape_owners o ON o.shape_id = s.id "
            "WHERE o.owner = ? ORDER BY s.created_at DESC, s.id LIMIT ?",
            (owner, limit),
        )
        return [r["id"] for r in rows]

    def get_shape(self, shape_id: str, owner: str | None = None) -> ShapeRow | None:
        if owner is None:
            rows = self._tx("SELECT * FROM shapes WHERE id = ?", (shape_id,))
        else:
            rows = self._tx(
                "SELECT s.* FROM shapes s JOIN shape_owners o ON o.shape_id = s.id "
                "WHERE s.id = ? AND o.owner = ?",
                (shape_id, owner),
            )
        if not rows:
            return None
        r = rows[0]
        return ShapeRow(
            id=r["id"],
            request=json.loads(r["request"]),
            record=json.loads(r["record"]),
            created_at=r["created_at"],
        )

    # --------------------------------------------------------------- jobs
    def _idempotent_locked(self, owner: str, key: str, request_hash: str) -> JobRow | None:
        hit = self._db.execute(
            "SELECT request_hash, job_id FROM idempotency WHERE owner = ? AND key = ?", (owner, key)
        ).fetchone()
        if hit is None:
            return None
        if hit["request_hash"] != request_hash:
            raise IdempotencyConflict(hit["job_id"])
        row = self._db.execute("SELECT * FROM jobs WHERE id = ?", (hit["job_id"],)).fetchone()
        return None if row is None else self._job(row)

    def find_idempotent(self, owner: str, key: str, request_hash: str) -> JobRow | None:
        with self._lock:
            return self._idempotent_locked(owner, key, request_hash)

    def create_job(self, row: JobRow, idempotency: tuple[str, str] | None = None) -> JobRow:
        values = tuple(
            _dumps(getattr(row, c)) if c in _JSON_COLUMNS else getattr(row, c) for c in _JOB_COLUMNS
        )
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                if idempotency is not None:
                    existing = self._idempotent_locked(row.owner, *idempotency)
                    if existing is not None:
                        self._db.execute("COMMIT")
                        return existing
                cur = self._db.execute(
                    f"INSERT INTO jobs ({', '.join(_JOB_COLUMNS)}) "
                    f"VALUES ({', '.join('?' * len(_JOB_COLUMNS))})",
                    values,
                )
                row.seq = cur.lastrowid
                if idempotency is not None:
                    self._db.execute(
                        "INSERT INTO idempotency VALUES (?, ?, ?, ?, ?)",
                        (row.owner, idempotency[0], idempotency[1], row.id, time.time()),
                    )
                self._db.execute("COMMIT")
            except BaseException:
                self._rollback()
                raise
        return row

    def get_job(self, job_id: str, *, light: bool = False) -> JobRow | None:
        cols = ", ".join(_LIGHT_COLUMNS) if light else "*"
        rows = self._tx(f"SELECT {cols} FROM jobs WHERE id = ?", (job_id,))
        return self._job(rows[0]) if rows else None

    def update_job(self, job_id: str, **fields: Any) -> None:
        unknown = set(fields) - set(_JOB_COLUMNS)
        if unknown:
            raise KeyError(f"unknown job columns {sorted(unknown)}")
        fields.setdefault("updated_at", time.time())
        cols = list(fields)
        args = tuple(_dumps(fields[c]) if c in _JSON_COLUMNS else fields[c] for c in cols)
        self._tx(
            f"UPDATE jobs SET {', '.join(f'{c} = ?' for c in cols)} WHERE id = ?", (*args, job_id)
        )

    def list_jobs(
        self, owner: str, *, limit: int, before: int | None = None, status: str | None = None
    ) -> list[JobRow]:
        sql = f"SELECT {', '.join(_LIGHT_COLUMNS)} FROM jobs WHERE owner = ?"
        args: list[Any] = [owner]
        if before is not None:
            sql += " AND seq < ?"
            args.append(before)
        if status is not None:
            sql += " AND status = ?"
            args.append(status)
        sql += " ORDER BY seq DESC LIMIT ?"
        args.append(limit)
        return [self._job(r) for r in self._tx(sql, tuple(args))]

    def jobs_with_status(self, statuses: Iterable[str]) -> list[JobRow]:
        st = list(statuses)
        rows = self._tx(
            f"SELECT * FROM jobs WHERE status IN ({', '.join('?' * len(st))}) ORDER BY seq",
            tuple(st),
        )
        return [self._job(r) for r in rows]

    def count_jobs_by_status(self) -> dict[str, int]:
        return {
            r["status"]: r["n"]
            for r in self._tx("SELECT status, COUNT(*) AS n FROM jobs GROUP BY status")
        }

    def close(self) -> None:
        with self._lock:
            self._db.close()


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


def open_store(path: str | Path | None) -> Store:
    """The default store: SQLite at ``path`` (None or ``":memory:"``: in memory)."""
    return SQLiteStore(path)
