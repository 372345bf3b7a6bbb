"""Versioned migrations: a store written by release 0.1.0 opens and upgrades without loss."""

from __future__ import annotations

import shutil
import sqlite3
from pathlib import Path

import pytest

from graspbandit.service.migrations import LATEST, SchemaTooNew
from graspbandit.service.migrations.postgres import MIGRATIONS as PG_MIGRATIONS
from graspbandit.service.store import JobRow, open_store
from graspbandit.service.store_sqlite import SQLiteStore

OLD = Path(__file__).parent / "data" / "store_release_0_1_0.db"


def _dump(path: Path) -> dict[str, list[tuple]]:
    """Every row of the release's tables, by an independent reader (plain sqlite3)."""
    con = sqlite3.connect(path)
    out = {}
    for table, cols in {
        "api_keys": "hash, created_at",
        "shapes": "id, request, record, created_at",
        "shape_owners": "shape_id, owner",
        "jobs": "seq, id, owner, status, shape_id, request, settings, plans, snapshot, "
        "checkpoint, result, error, created_at, updated_at, started_at, finished_at",
        "idempotency": "owner, key, request_hash, job_id, created_at",
    }.items():
        out[table] = sorted(con.execute(f"SELECT {cols} FROM {table}").fetchall())
    con.close()
    return out


def test_the_release_file_has_no_version_table() -> None:
    con = sqlite3.connect(OLD)
    tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    con.close()
    assert "jobs" in tables and "schema_migrations" not in tables


def test_a_release_0_1_0_store_upgrades_without_loss(tmp_path: Path) -> None:
    path = tmp_path / "old.db"
    shutil.copy(OLD, path)
    before = _dump(path)
    assert len(before["jobs"]) == 4 and len(before["shape_owners"]) == 2

    store = open_store(path)
    assert store.schema_version == LATEST
    assert _dump(path) == before  # every old row, byte for byte
    # ... and the store reads them as the release wrote them
    assert store.api_key_hashes() == {"h1", "h2"}
    assert store.get_shape("shp_a", "bob").record == {"gp": {"s2": 0.5}}
    running = store.get_job("job_1")
    assert running.checkpoint == {"pulls": [1, 1]} and running.plans == [[[0, 0], [1, 1]]]
    assert running.lease_owner is None and running.lease_epoch == 0
    assert store.find_idempotent("alice", "key0", "hash0").id == "job_0"
    assert [r.id for r in store.jobs_with_status(("queued", "running"))] == ["job_1", "job_2"]
    # the new columns work on old rows: a replica claims the resumable jobs
    claimed = store.claim_jobs("replica-a", ttl_s=10.0)
    assert [r.id for r in claimed] == ["job_1", "job_2"] and {r.lease_epoch for r in claimed} == {1}
    new = store.create_job(
        JobRow(id="job_new", owner="alice", status="queued", request={}, settings={})
    )
    assert new.seq == 5  # AUTOINCREMENT continues after the old rows
    store.close()

    again = SQLiteStore(path)  # reopening applies nothing twice
    con = sqlite3.connect(path)
    assert con.execute("SELECT version FROM schema_migrations ORDER BY version").fetchall() == [
        (1,),
        (2,),
    ]
    con.close()
    assert again.get_job("job_1").lease_owner == "replica-a"
    again.close()


def test_a_newer_store_is_refused_not_downgraded(tmp_path: Path) -> None:
    path = tmp_path / "s.db"
    SQLiteStore(path).close()
    con = sqlite3.connect(path)
    con.execute("INSERT INTO schema_migrations VALUES (?, 'from the future', 0)", (LATEST + 1,))
    con.commit()
    con.close()
    with pytest.raises(SchemaTooNew, match="upgrade graspbandit"):
        SQLiteStore(path)


def test_postgres_upgrades_a_version_1_database_without_loss(pg_url: str) -> None:
    import psycopg

    from graspbandit.service.store_postgres import PostgresStore

    with psycopg.connect(pg_url, autocommit=True) as con:  # a database at version 1
        con.execute(
            "CREATE TABLE schema_migrations (version INTEGER PRIMARY KEY, name TEXT NOT NULL, "
            "applied_at DOUBLE PRECISION NOT NULL)"
        )
        for sql in PG_MIGRATIONS[0].statements:
            con.execute(sql)
        con.execute("INSERT INTO schema_migrations VALUES (1, 'v1', 0)")
        con.execute(
            "INSERT INTO jobs (id, owner, status, request, settings, checkpoint, created_at, "
            "updated_at) VALUES ('job_x', 'o', 'running', '{}', '{}', '{\"n\": 7}', 1, 2)"
        )
    store = PostgresStore(pg_url)
    assert store.schema_version == LATEST
    row = store.get_job("job_x")
    assert row.checkpoint == {"n": 7} and row.lease_epoch == 0 and row.seq == 1
    store.close()
    with psycopg.connect(pg_url) as con:
        versions = con.execute("SELECT version FROM schema_migrations ORDER BY 1").fetchall()
    assert versions == [(1,), (2,)]


def test_replicas_opening_at_once_migrate_once(pg_url: str) -> None:
    from concurrent.futures import ThreadPoolExecutor

    from graspbandit.service.store_postgres import PostgresStore

    with ThreadPoolExecutor(4) as ex:
        stores = list(ex.map(lambda _: PostgresStore(pg_url), range(4)))
    assert {s.schema_version for s in stores} == {LATEST}
    for s in stores:
        s.close()
