"""The shared store: :class:`PostgresStore` on PostgreSQL, for API replicas.

Access layer: psycopg 3 with ``psycopg_pool.ConnectionPool``, synchronous, on
the server's :class:`~graspbandit.service.store.StoreThread`. The store's
interface is synchronous and one short transaction per call, so the same
callers drive SQLite and PostgreSQL; the SQL is a dozen statements whose
PostgreSQL forms (``FOR UPDATE SKIP LOCKED``, advisory locks, ``ON CONFLICT``,
``RETURNING``) an ORM would only hide. The pool checks each connection before
lending it, so a restarted PostgreSQL is reconnected to on the next call; while
it is down calls fail within ``connect_timeout_s`` as :class:`StoreError` 503,
and a full disk (SQLSTATE 53100) as 507.

Leases expire by the database's clock (``clock_timestamp()``), so replicas on
hosts whose clocks disagree still agree on who holds a job.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

import psycopg
from psycopg import errors as pg_errors
from psycopg.rows import dict_row
from psycopg_pool import ConnectionPool, PoolTimeout

from graspbandit.service.migrations import SchemaTooNew
from graspbandit.service.migrations.postgres import MIGRATIONS
from graspbandit.service.store import (
    JOB_COLUMNS,
    ActiveJobLimit,
    ClusterJobLimit,
    JobRow,
    ShapeRow,
    StoreError,
)
from graspbandit.service.store_sql import ACTIVE_SQL, SQLStore, dumps, encode

__all__ = ["PostgresStore"]

log = logging.getLogger(__name__)
F = TypeVar("F", bound=Callable[..., Any])

_NOW = "extract(epoch FROM clock_timestamp())"
# Advisory lock keys (pg_advisory_xact_lock): the migrations, the cluster-wide cap, and
# one per owner's key.
_MIGRATION_LOCK = 0x67726173  # "gras"
_ADMISSION_LOCK = 0x61646D69  # "admi": creations under the cluster-wide cap (max_total)


def _redact(url: str) -> str:
    """The URL without its password, for messages."""
    try:
        info = psycopg.conninfo.conninfo_to_dict(url)
    except psycopg.ProgrammingError:
        return "postgresql://…"
    host, db = info.get("host", "localhost"), info.get("dbname", "")
    return f"postgresql://{host}:{info.get('port', 5432)}/{db}"


def _guard(fn: F) -> F:
    """Turn driver failures into :class:`StoreError` (507 when the disk is full, else 503)."""

    @functools.wraps(fn)
    def wrapper(self: PostgresStore, *args: Any, **kwargs: Any) -> Any:
        try:
            return fn(self, *args, **kwargs)
        except pg_errors.DiskFull as exc:
            raise StoreError(f"the job store is full ({exc}); free disk space", full=True) from exc
        except (psycopg.OperationalError, psycopg.InterfaceError, PoolTimeout) as exc:
            text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            raise StoreError(
                f"the job store is unavailable ({type(exc).__name__}: {text})"
            ) from exc

    return wrapper  # type: ignore[return-value]


class PostgresStore(SQLStore):
    """:class:`Store` on a PostgreSQL database shared by every API replica.

    Parameters
    ----------
    url : str
        ``postgresql://user:password@host:port/dbname`` (libpq conninfo).
    min_size, max_size : int, default=1, 4
        Connections kept open, and the most at once.
    connect_timeout_s : float, default=2.0
        How long a call waits for a connection before it fails with 503.
    open_timeout_s : float, default=30.0
        How long opening waits for the database (a replica that starts
        before PostgreSQL is up).
    """

    MARK = "%s"

    def __init__(
        self,
        url: str,
        *,
        min_size: int = 1,
        max_size: int = 4,
        connect_timeout_s: float = 2.0,
        open_timeout_s: float = 30.0,
    ) -> None:
        self.url = url
        self.connect_timeout_s = connect_timeout_s
        self._pool = ConnectionPool(
            url,
            min_size=min_size,
            max_size=max_size,
            timeout=connect_timeout_s,
            kwargs={"autocommit": True, "row_factory": dict_row, "connect_timeout": 5},
            check=ConnectionPool.check_connection,
            reconnect_timeout=0,  # keep trying while the database is down (0: forever)
            open=False,
            name="graspbandit-store",
        )
        self._pool.open(wait=False)
        try:
            self._pool.wait(timeout=open_timeout_s)
        except PoolTimeout as exc:
            self._pool.close()
            raise StoreError(
                f"the job store at {_redact(url)} did not answer in {open_timeout_s} s"
            ) from exc
        self.schema_version = self._migrate()

    # ------------------------------------------------------------ helpers
    def _migrate(self) -> int:
        """Apply missing migrations in one transaction, serialised across replicas."""
        known = MIGRATIONS[-1].version
        with self._pool.connection() as conn, conn.transaction():
            conn.execute("SELECT pg_advisory_xact_lock(%s)", (_MIGRATION_LOCK,))
            conn.execute(
                "CREATE TABLE IF NOT EXISTS schema_migrations (version INTEGER PRIMARY KEY, "
                "name TEXT NOT NULL, applied_at DOUBLE PRECISION NOT NULL)"
            )
            found = conn.execute("SELECT MAX(version) AS v FROM schema_migrations").fetchone()
            have = (found or {}).get("v") or 0
            if have > known:
                raise SchemaTooNew(have, known)
            for m in MIGRATIONS:
                if m.version > have:
                    for sql in m.statements:
                        conn.execute(sql)
                    conn.execute(
                        "INSERT INTO schema_migrations VALUES (%s, %s, %s)",
                        (m.version, m.name, time.time()),
                    )
                    log.info("job store migrated to version %d: %s", m.version, m.name)
        return known

    # Every statement the shared methods run passes through these two, so guarding them
    # guards those methods as a whole.
    @_guard
    def _rows(self, sql: str, args: tuple[Any, ...] = ()) -> list[dict[str, Any]]:
        with self._pool.connection() as conn:
            return conn.execute(sql, args).fetchall()

    @_guard
    def _rowcount(self, sql: str, args: tuple[Any, ...] = ()) -> int:
        with self._pool.connection() as conn:
            return conn.execute(sql, args).rowcount

    def _any(self, column: str, values: Iterable[Any]) -> tuple[str, tuple[Any, ...]]:
        return f"{column} = ANY(?)", (list(values),)

    def _expiry(self, ttl_s: float) -> tuple[str, Any]:
        return f"{_NOW} + ?", ttl_s

    # --------------------------------------------------------------- keys
    @_guard
    def set_api_key_hashes(self, hashes: Iterable[str]) -> None:
        now = time.time()
        keep = sorted(set(hashes))
        with self._pool.connection() as conn, conn.transaction():
            conn.execute("DELETE FROM api_keys WHERE NOT (hash = ANY(%s))", (keep,))
            with conn.cursor() as cur:
                cur.executemany(
                    "INSERT INTO api_keys (hash, created_at) VALUES (%s, %s) "
                    "ON CONFLICT DO NOTHING",
                    [(h, now) for h in keep],
                )

    # ------------------------------------------------------------- shapes
    @_guard
    def put_shape(self, row: ShapeRow, owner: str) -> None:
        with self._pool.connection() as conn, conn.transaction():
            conn.execute(
                "INSERT INTO shapes (id, request, record, created_at) VALUES (%s, %s, %s, %s) "
                "ON CONFLICT DO NOTHING",
                (row.id, dumps(row.request), dumps(row.record), row.created_at),
            )
            conn.execute(
                "INSERT INTO shape_owners VALUES (%s, %s) ON CONFLICT DO NOTHING", (row.id, owner)
            )

    @_guard
    def add_shape_owner(self, shape_id: str, owner: str) -> bool:
        with self._pool.connection() as conn:
            cur = conn.execute(
                "INSERT INTO shape_owners SELECT id, %s FROM shapes WHERE id = %s "
                "ON CONFLICT DO NOTHING",
                (owner, shape_id),
            )
            if cur.rowcount == 1:
                return True
            return (
                conn.execute("SELECT 1 FROM shapes WHERE id = %s", (shape_id,)).fetchone()
                is not None
            )

    # --------------------------------------------------------------- jobs
    @_guard
    def find_idempotent(self, owner: str, key: str, request_hash: str) -> JobRow | None:
        with self._pool.connection() as conn:
            return self._idempotent(conn, owner, key, request_hash)

    @_guard
    def create_job(
        self,
        row: JobRow,
        idempotency: tuple[str, str] | None = None,
        *,
        max_active: int | None = None,
        max_total: int | None = None,
        lease_ttl_s: float | None = None,
    ) -> JobRow:
        cols = [c for c in JOB_COLUMNS if c not in ("lease_expires", "lease_epoch")]
        values: list[Any] = [encode(c, getattr(row, c)) for c in cols]
        marks = ["%s"] * len(cols)
        if lease_ttl_s is not None:
            cols += ["lease_expires", "lease_epoch"]
            marks += [f"{_NOW} + %s", "1"]
            values.append(lease_ttl_s)
        with self._pool.connection() as conn, conn.transaction():
            # One owner's creations are serialised (the idempotency key and the
            # per-key limit are then exact across replicas); other owners' are not.
            conn.execute("SELECT pg_advisory_xact_lock(hashtext(%s))", (f"owner:{row.owner}",))
            if idempotency is not None:
                existing = self._idempotent(conn, row.owner, *idempotency)
                if existing is not None:
                    return existing
            if max_active is not None:
                active = conn.execute(
                    f"SELECT COUNT(*) AS n FROM jobs WHERE owner = %s AND {ACTIVE_SQL}",
                    (row.owner,),
                ).fetchone()["n"]
                if active >= max_active:
                    raise ActiveJobLimit(active, max_active)
            got = conn.execute(
                f"INSERT INTO jobs ({', '.join(cols)}) VALUES ({', '.join(marks)}) "
                "RETURNING seq, lease_expires, lease_epoch",
                tuple(values),
            ).fetchone()
            row.seq, row.lease_expires, row.lease_epoch = (
                got["seq"],
                got["lease_expires"],
                got["lease_epoch"],
            )
            if idempotency is not None:
                conn.execute(
                    "INSERT INTO idempotency VALUES (%s, %s, %s, %s, %s)",
                    (row.owner, idempotency[0], idempotency[1], row.id, time.time()),
                )
            if max_total is not None:
                # Checked after the inserts, so only the count and the commit are
                # serialised: every creation under the cap holds this lock until it
                # commits, and the count, a statement that starts once the lock is
                # granted, sees each earlier one's committed row (READ COMMITTED) but
                # not the rows of those still waiting. A refusal rolls the inserts back.
                # Taken after the owner's lock in every transaction, so no deadlock.
                conn.execute("SELECT pg_advisory_xact_lock(%s)", (_ADMISSION_LOCK,))
                total = conn.execute(
                    f"SELECT COUNT(*) AS n FROM jobs WHERE {ACTIVE_SQL} AND id <> %s", (row.id,)
                ).fetchone()["n"]
                if total >= max_total:
                    raise ClusterJobLimit(total, max_total)
        return row

    # ------------------------------------------------------------- leases
    @_guard
    def now(self) -> float:
        return float(self._rows(f"SELECT {_NOW} AS t")[0]["t"])

    @_guard
    def claim_jobs(
        self,
        owner: str,
        ttl_s: float,
        *,
        limit: int = 100,
        include_own: bool = False,
        steal: bool = False,
    ) -> list[JobRow]:
        free = (
            "TRUE"
            if steal
            else (
                f"(lease_owner IS NULL OR lease_expires IS NULL OR lease_expires < {_NOW}"
                + (" OR lease_owner = %s)" if include_own else ")")
            )
        )
        args: tuple[Any, ...] = (owner, ttl_s) + ((owner,) if include_own and not steal else ())
        rows = self._rows(
            f"UPDATE jobs SET lease_owner = %s, lease_expires = {_NOW} + %s, "
            "lease_epoch = lease_epoch + 1 WHERE id IN ("
            f"  SELECT id FROM jobs WHERE {ACTIVE_SQL} AND {free} "
            "  ORDER BY seq LIMIT %s FOR UPDATE SKIP LOCKED"
            ") RETURNING *",
            (*args, limit),
        )
        return sorted((self._job(r) for r in rows), key=lambda r: r.seq or 0)

    def close(self) -> None:
        self._pool.close()
