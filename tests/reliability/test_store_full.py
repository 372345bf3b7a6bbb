"""A store whose disk is full must say so (not mask it with a rollback error).

Reproduced without root or a small filesystem: ``PRAGMA max_page_count`` makes
SQLite answer SQLITE_FULL exactly as a full disk does.
"""

from __future__ import annotations

import secrets
import sqlite3
from pathlib import Path

import pytest

from graspbandit.service.store import JobRow, SQLiteStore


def _row() -> JobRow:
    return JobRow(
        id=f"job_{secrets.token_hex(10)}",
        owner="o",
        status="queued",
        request={"pad": "x" * 20_000},
        settings={},
        shape_id="shp_x",
        plans=None,
    )


def _full_store(tmp_path: Path) -> tuple[SQLiteStore, JobRow]:
    store = SQLiteStore(tmp_path / "store.db")
    first = _row()
    store.create_job(first)
    pages = store._db.execute("PRAGMA page_count").fetchone()[0]
    store._db.execute(f"PRAGMA max_page_count={pages + 2}")
    return store, first


def test_create_job_on_a_full_store_raises_the_disk_full_error(tmp_path: Path) -> None:
    # Was masked by a second ROLLBACK: "cannot rollback - no transaction is active".
    store, _ = _full_store(tmp_path)
    with pytest.raises(sqlite3.OperationalError, match="full"):
        store.create_job(_row())


def test_a_full_store_keeps_earlier_jobs_and_is_not_corrupted(tmp_path: Path) -> None:
    store, first = _full_store(tmp_path)
    for _ in range(3):
        with pytest.raises(sqlite3.OperationalError):
            store.create_job(_row())
    store._db.execute("PRAGMA max_page_count=1073741823")
    assert store.get_job(first.id) is not None
    assert store._db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    later = _row()
    store.create_job(later)  # space is back: writes work again
    assert store.get_job(later.id) is not None
