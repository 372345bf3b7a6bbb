"""What the two SQL stores share: :class:`SQLStore`, the :class:`Store` methods whose
logic and SQL are the same on SQLite and PostgreSQL.

A dialect (:mod:`~graspbandit.service.store_sqlite`,
:mod:`~graspbandit.service.store_postgres`) keeps only what differs: its
connection handling and locking (:meth:`SQLStore._rows`, :meth:`SQLStore._rowcount`),
its parameter mark, its form of "column is one of these" and of "that many seconds
from the store's clock", and the statements whose SQL differs (key replacement,
shape writes, job creation, claims).

The statements here are written with ``?`` marks; :meth:`SQLStore._q` turns them
into the dialect's own just before they run, so the fragments a dialect gives
(:meth:`SQLStore._any`, :meth:`SQLStore._expiry`) are written with ``?`` too.
"""

from __future__ import annotations

import json
import time
from abc import abstractmethod
from collections.abc import Iterable, Mapping
from typing import Any, ClassVar, Protocol

from graspbandit.service.store import (
    ACTIVE_STATUSES,
    JSON_COLUMNS,
    LIGHT_COLUMNS,
    UPDATABLE_COLUMNS,
    Fence,
    IdempotencyConflict,
    JobRow,
    ShapeRow,
    Store,
)

__all__ = ["ACTIVE_SQL", "SQLStore", "dumps", "encode"]

ACTIVE_SQL = f"status IN ({', '.join(repr(s) for s in ACTIVE_STATUSES)})"
"""The condition "the job is queued or running", the same text in both dialects."""


def dumps(value: Any) -> str | None:
    """A JSON column's stored text (compact); None stays NULL."""
    return None if value is None else json.dumps(value, separators=(",", ":"))


def encode(column: str, value: Any) -> Any:
    """``value`` as stored in the jobs table's ``column`` (JSON columns as text)."""
    return dumps(value) if column in JSON_COLUMNS else value


class _Connection(Protocol):
    """What :meth:`SQLStore._idempotent` needs of a connection (sqlite3's or psycopg's)."""

    def execute(self, sql: str, args: tuple[Any, ...], /) -> Any: ...


class SQLStore(Store):
    """The :class:`Store` methods both SQL dialects run alike.

    A subclass sets :attr:`MARK` and gives :meth:`_rows`, :meth:`_rowcount`,
    :meth:`_any` and :meth:`_expiry`; rows come back as mappings by column name
    (``sqlite3.Row``, psycopg's ``dict_row``).
    """

    MARK: ClassVar[str]
    """The dialect's parameter mark (``?`` or ``%s``)."""

    # ------------------------------------------------------------ dialect
    @abstractmethod
    def _rows(self, sql: str, args: tuple[Any, ...] = ()) -> list[Any]:
        """Run one statement (``sql`` in the dialect's marks) on its own; its rows."""

    @abstractmethod
    def _rowcount(self, sql: str, args: tuple[Any, ...] = ()) -> int:
        """Run one writing statement on its own; how many rows it changed."""

    @abstractmethod
    def _any(self, column: str, values: Iterable[Any]) -> tuple[str, tuple[Any, ...]]:
        """The condition "``column`` is one of ``values``" (``?`` marks) and its arguments."""

    @abstractmethod
    def _expiry(self, ttl_s: float) -> tuple[str, Any]:
        """The expression "``ttl_s`` seconds from the store's clock" (one ``?``) and its
        argument."""

    def _q(self, sql: str) -> str:
        """``sql``, written with ``?`` marks, in the dialect's marks."""
        return sql if self.MARK == "?" else sql.replace("?", self.MARK)

    # ------------------------------------------------------------ decoding
    @staticmethod
    def _job(row: Mapping[str, Any]) -> JobRow:
        d = dict(row)
        for col in JSON_COLUMNS:
            if d.get(col) is not None:
                d[col] = json.loads(d[col])
        d.setdefault("request", {})
        return JobRow(**d)

    @staticmethod
    def _shape(row: Mapping[str, Any]) -> ShapeRow:
        return ShapeRow(
            id=row["id"],
            request=json.loads(row["request"]),
            record=json.loads(row["record"]),
            created_at=row["created_at"],
        )

    def _idempotent(
        self, conn: _Connection, owner: str, key: str, request_hash: str
    ) -> JobRow | None:
        """The job made under ``(owner, key)``, read on ``conn`` (inside the caller's
        transaction); :class:`IdempotencyConflict` if its body differs."""
        hit = conn.execute(
            self._q("SELECT request_hash, job_id FROM idempotency WHERE owner = ? AND key = ?"),
            (owner, key),
        ).fetchone()
        if hit is None:
            return None
        if hit["request_hash"] != request_hash:
            raise IdempotencyConflict(hit["job_id"])
        row = conn.execute(self._q("SELECT * FROM jobs WHERE id = ?"), (hit["job_id"],)).fetchone()
        return None if row is None else self._job(row)

    # --------------------------------------------------------------- keys
    def api_key_hashes(self) -> set[str]:
        return {r["hash"] for r in self._rows("SELECT hash FROM api_keys")}

    # ------------------------------------------------------------- shapes
    def list_shape_ids(self, owner: str, limit: int = 100) -> list[str]:
        rows = self._rows(
            self._q(
                "SELECT s.id FROM shapes s JOIN shape_owners o ON o.shape_id = s.id "
                "WHERE o.owner = ? ORDER BY s.created_at DESC, s.id LIMIT ?"
            ),
            (owner, limit),
        )
        return [r["id"] for r in rows]

    def get_shape(self, shape_id: str, owner: str | None = None) -> ShapeRow | None:
        if owner is None:
            rows = self._rows(self._q("SELECT * FROM shapes WHERE id = ?"), (shape_id,))
        else:
            rows = self._rows(
                self._q(
                    "SELECT s.* FROM shapes s JOIN shape_owners o ON o.shape_id = s.id "
                    "WHERE s.id = ? AND o.owner = ?"
                ),
                (shape_id, owner),
            )
        return self._shape(rows[0]) if rows else None

    # --------------------------------------------------------------- jobs
    def get_job(self, job_id: str, *, light: bool = False) -> JobRow | None:
        cols = ", ".join(LIGHT_COLUMNS) if light else "*"
        rows = self._rows(self._q(f"SELECT {cols} FROM jobs WHERE id = ?"), (job_id,))
        return self._job(rows[0]) if rows else None

    def update_job(self, job_id: str, *, fence: Fence | None = None, **fields: Any) -> bool:
        unknown = set(fields) - set(UPDATABLE_COLUMNS)
        if unknown:
            raise KeyError(f"unknown job columns {sorted(unknown)}")
        fields.setdefault("updated_at", time.time())
        cols = list(fields)
        args = (*(encode(c, fields[c]) for c in cols), job_id)
        sql = f"UPDATE jobs SET {', '.join(f'{c} = ?' for c in cols)} WHERE id = ?"
        if fence is not None:
            sql += " AND lease_owner = ? AND lease_epoch = ?"
            args += tuple(fence)
        return self._rowcount(self._q(sql), args) == 1

    def list_jobs(
        self, owner: str, *, limit: int, before: int | None = None, status: str | None = None
    ) -> list[JobRow]:
        sql = f"SELECT {', '.join(LIGHT_COLUMNS)} FROM jobs WHERE owner = ?"
        args: list[Any] = [owner]
        if before is not None:
            sql += " AND seq < ?"
            args.append(before)
        if status is not None:
            sql += " AND status = ?"
            args.append(status)
        sql += " ORDER BY seq DESC LIMIT ?"
        args.append(limit)
        return [self._job(r) for r in self._rows(self._q(sql), tuple(args))]

    def jobs_with_status(self, statuses: Iterable[str]) -> list[JobRow]:
        where, args = self._any("status", statuses)
        rows = self._rows(self._q(f"SELECT * FROM jobs WHERE {where} ORDER BY seq"), args)
        return [self._job(r) for r in rows]

    def count_jobs_by_status(self) -> dict[str, int]:
        return {
            r["status"]: r["n"]
            for r in self._rows("SELECT status, COUNT(*) AS n FROM jobs GROUP BY status")
        }

    def count_active_jobs(self, owner: str) -> int:
        return self._rows(
            self._q(f"SELECT COUNT(*) AS n FROM jobs WHERE owner = ? AND {ACTIVE_SQL}"), (owner,)
        )[0]["n"]

    # ------------------------------------------------------------- leases
    def renew_leases(self, owner: str, ttl_s: float) -> set[str]:
        expires, arg = self._expiry(ttl_s)
        rows = self._rows(
            self._q(
                f"UPDATE jobs SET lease_expires = {expires} WHERE lease_owner = ? "
                f"AND {ACTIVE_SQL} RETURNING id"
            ),
            (arg, owner),
        )
        return {r["id"] for r in rows}

    def release_leases(self, owner: str, job_ids: Iterable[str] | None = None) -> int:
        sql = "UPDATE jobs SET lease_owner = NULL, lease_expires = NULL WHERE lease_owner = ?"
        args: tuple[Any, ...] = (owner,)
        if job_ids is not None:
            where, ids = self._any("id", job_ids)
            sql += f" AND {where}"
            args += ids
        return self._rowcount(self._q(sql), args)
