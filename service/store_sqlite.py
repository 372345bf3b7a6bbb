"""The embedded store: :class:`SQLiteStore` on the standard library's ``sqlite3``.

WAL mode, ``synchronous=NORMAL``; one connection shared by the event loop and
worker threads, serialised by a lock; every method is one short transaction.
Writers take ``BEGIN IMMEDIATE``, so a check and the write it guards (the
idempotency key, the per-key limit, the cluster-wide cap, a lease) are one
atomic step, also between processes that open the same file.
"""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from graspbandit.service.migrations import SchemaTooNew
from graspbandit.service.migrations.sqlite import MIGRATIONS
from graspbandit.service.store import (
    JOB_COLUMNS,
    ActiveJobLimit,
    ClusterJobLimit,
    JobRow,
    ShapeRow,
)
from graspbandit.service.store_sql import ACTIVE_SQL, SQLStore, dumps, encode

__all__ = ["SQLiteStore"]


def _qs(n: int) -> str:
    return ", ".join("?" * n)


class SQLiteStore(SQLStore):
    """:class:`Store` on one SQLite file (WAL, ``synchronous=NORMAL``).

    Parameters
    ----------
    path : str or Path or None
        Database file; None (or ``":memory:"``) for a private in-memory store.
        A file written by an older release is migrated in place at open.
    """

    MARK = "?"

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
            self.schema_version = self._migrate()

    # ------------------------------------------------------------ helpers
    def _migrate(self) -> int:
        """Apply the migrations this file lacks, each in its own transaction."""
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS schema_migrations ("
            "version INTEGER PRIMARY KEY, name TEXT NOT NULL, applied_at REAL NOT NULL)"
        )
        found = self._db.execute("SELECT MAX(version) FROM schema_migrations").fetchone()[0] or 0
        known = MIGRATIONS[-1].version
        if found > known:
            raise SchemaTooNew(found, known)
        for m in MIGRATIONS:
            if m.version <= found:
                continue
            with self._immediate() as db:
                done = db.execute(
                    "SELECT 1 FROM schema_migrations WHERE version = ?", (m.version,)
                ).fetchone()
                if done is None:  # another process may have just applied it
                    for sql in m.statements:
                        db.execute(sql)
                    db.execute(
                        "INSERT INTO schema_migrations VALUES (?, ?, ?)",
                        (m.version, m.name, time.time()),
                    )
        return known

    @contextmanager
    def _immediate(self) -> Iterator[sqlite3.Connection]:
        """One writing transaction, ``BEGIN IMMEDIATE`` … ``COMMIT``, rolled back on any
        error (the caller holds the lock)."""
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield self._db
            self._db.execute("COMMIT")
        except BaseException:
            self._rollback()
            raise

    def _rollback(self) -> None:
        # SQLite may have rolled back already (SQLITE_FULL on COMMIT does): a second
        # ROLLBACK would replace the real error with "no transaction is active".
        if self._db.in_transaction:
            self._db.execute("ROLLBACK")

    def _rows(self, sql: str, args: tuple[Any, ...] = ()) -> list[sqlite3.Row]:
        with self._lock:
            return self._db.execute(sql, args).fetchall()

    def _rowcount(self, sql: str, args: tuple[Any, ...] = ()) -> int:
        with self._lock:
            return self._db.execute(sql, args).rowcount

    def _any(self, column: str, values: Iterable[Any]) -> tuple[str, tuple[Any, ...]]:
        vals = tuple(values)
        return f"{column} IN ({_qs(len(vals))})", vals

    def _expiry(self, ttl_s: float) -> tuple[str, Any]:
        return "?", time.time() + ttl_s

    # --------------------------------------------------------------- keys
    def set_api_key_hashes(self, hashes: Iterable[str]) -> None:
        now = time.time()
        keep = sorted(set(hashes))
        with self._lock, self._immediate() as db:
            db.execute(f"DELETE FROM api_keys WHERE hash NOT IN ({_qs(len(keep))})", tuple(keep))
            db.executemany(
                "INSERT OR IGNORE INTO api_keys (hash, created_at) VALUES (?, ?)",
                [(h, now) for h in keep],
            )

    # ------------------------------------------------------------- shapes
    def put_shape(self, row: ShapeRow, owner: str) -> None:
        with self._lock, self._immediate() as db:
            db.execute(
                "INSERT OR IGNORE INTO shapes (id, request, record, created_at) "
                "VALUES (?, ?, ?, ?)",
                (row.id, dumps(row.request), dumps(row.record), row.created_at),
            )
            db.execute("INSERT OR IGNORE INTO shape_owners VALUES (?, ?)", (row.id, owner))

    def add_shape_owner(self, shape_id: str, owner: str) -> bool:
        with self._lock:
            if (
                self._db.execute("SELECT 1 FROM shapes WHERE id = ?", (shape_id,)).fetchone()
                is None
            ):
                return False
            self._db.execute("INSERT OR IGNORE INTO shape_owners VALUES (?, ?)", (shape_id, owner))
            return True

    # --------------------------------------------------------------- jobs
    def find_idempotent(self, owner: str, key: str, request_hash: str) -> JobRow | None:
        with self._lock:
            return self._idempotent(self._db, owner, key, request_hash)

    def create_job(
        self,
        row: JobRow,
        idempotency: tuple[str, str] | None = None,
        *,
        max_active: int | None = None,
        max_total: int | None = None,
        lease_ttl_s: float | None = None,
    ) -> JobRow:
        if lease_ttl_s is not None:
            row.lease_expires, row.lease_epoch = time.time() + lease_ttl_s, 1
        values = tuple(encode(c, getattr(row, c)) for c in JOB_COLUMNS)
        with self._lock, self._immediate() as db:
            if idempotency is not None:
                existing = self._idempotent(db, row.owner, *idempotency)
                if existing is not None:
                    return existing
            if max_active is not None:
                active = db.execute(
                    f"SELECT COUNT(*) FROM jobs WHERE owner = ? AND {ACTIVE_SQL}", (row.owner,)
                ).fetchone()[0]
                if active >= max_active:
                    raise ActiveJobLimit(active, max_active)
            if max_total is not None:  # BEGIN IMMEDIATE: no other writer until COMMIT
                total = db.execute(f"SELECT COUNT(*) FROM jobs WHERE {ACTIVE_SQL}").fetchone()[0]
                if total >= max_total:
                    raise ClusterJobLimit(total, max_total)
            cur = db.execute(
                f"INSERT INTO jobs ({', '.join(JOB_COLUMNS)}) VALUES ({_qs(len(JOB_COLUMNS))})",
                values,
            )
            row.seq = cur.lastrowid
            if idempotency is not None:
                db.execute(
                    "INSERT INTO idempotency VALUES (?, ?, ?, ?, ?)",
                    (row.owner, idempotency[0], idempotency[1], row.id, time.time()),
                )
        return row

    # ------------------------------------------------------------- leases
    def now(self) -> float:
        return time.time()

    def claim_jobs(
        self,
        owner: str,
        ttl_s: float,
        *,
        limit: int = 100,
        include_own: bool = False,
        steal: bool = False,
    ) -> list[JobRow]:
        now = time.time()
        free = (
            "1"
            if steal
            else (
                "(lease_owner IS NULL OR lease_expires IS NULL OR lease_expires < ?"
                + (" OR lease_owner = ?)" if include_own else ")")
            )
        )
        args: tuple[Any, ...] = () if steal else (now, owner) if include_own else (now,)
        rows = []
        with self._lock, self._immediate() as db:
            ids = [
                r[0]
                for r in db.execute(
                    f"SELECT id FROM jobs WHERE {ACTIVE_SQL} AND {free} ORDER BY seq LIMIT ?",
                    (*args, limit),
                )
            ]
            for job_id in ids:
                db.execute(
                    "UPDATE jobs SET lease_owner = ?, lease_expires = ?, "
                    "lease_epoch = lease_epoch + 1 WHERE id = ?",
                    (owner, now + ttl_s, job_id),
                )
                rows.append(
                    self._job(db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone())
                )
        return rows

    def close(self) -> None:
        with self._lock:
            self._db.close()
