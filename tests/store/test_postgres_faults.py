"""PostgreSQL going away and filling up: clear 503 and 507, recovery on its own, nothing lost.

A server of this module's own (stopping the session's would break other tests).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pgserver import PgServer, pg_missing

from graspbandit.service.errors import store_unavailable
from graspbandit.service.store import JobRow, StoreError

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def own_pg() -> Iterator[PgServer]:
    why = pg_missing()
    if why:
        pytest.skip(why)
    with PgServer() as server:
        yield server


def _job(i: int, **kw: object) -> JobRow:
    return JobRow(id=f"job_{i}", owner="o", status="queued", request={}, settings={}, **kw)  # type: ignore[arg-type]


def test_a_stopped_database_answers_503_quickly_and_recovers_alone(own_pg: PgServer) -> None:
    from graspbandit.service.store_postgres import PostgresStore

    store = PostgresStore(own_pg.create_database("restart"), connect_timeout_s=1.0)
    store.create_job(_job(1), ("key", "hash"))
    own_pg.stop("fast")
    try:
        t0 = time.monotonic()
        with pytest.raises(StoreError) as err:
            store.get_job("job_1")
        assert time.monotonic() - t0 < 5.0
        status, message = store_unavailable(err.value)
        assert status == 503 and "unavailable" in message
        with pytest.raises(StoreError):
            store.create_job(_job(2))
    finally:
        own_pg.start()
    deadline = time.monotonic() + 20
    while True:  # the pool reconnects in the background; no reopen needed
        try:
            row = store.get_job("job_1")
            break
        except StoreError:
            assert time.monotonic() < deadline, "the store did not recover"
            time.sleep(0.2)
    assert row is not None and row.id == "job_1"
    assert store.find_idempotent("o", "key", "hash").id == "job_1"
    assert store.create_job(_job(2)).seq is not None  # writes work again
    assert store.get_job("job_2") is not None
    store.close()


def test_a_store_that_cannot_reach_its_database_fails_to_open_clearly() -> None:
    from graspbandit.service.store_postgres import PostgresStore

    with pytest.raises(StoreError, match="did not answer") as err:
        PostgresStore("postgresql://u:secret@127.0.0.1:9/none", open_timeout_s=1.0)
    assert store_unavailable(err.value)[0] == 503 and "secret" not in str(err.value)


@contextlib.contextmanager
def _tmpfs(path: Path, size: str) -> Iterator[Path]:
    path.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], check=True)
    try:
        shutil.chown(path, "postgres", "postgres")
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


@pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("mount") is None, reason="mounting a tmpfs needs root"
)
def test_a_full_disk_answers_507_and_keeps_what_was_written(own_pg: PgServer) -> None:
    from graspbandit.service.store_postgres import PostgresStore

    with _tmpfs(own_pg.root / "small", "1m") as small:
        own_pg.psql(f"CREATE TABLESPACE small LOCATION '{small}'")
        url = own_pg.create_database("full")
        store = PostgresStore(url)
        # the jobs table (and its TOAST table) on a 1 MiB filesystem
        own_pg.psql("ALTER TABLE jobs SET TABLESPACE small", dbname="full")
        store.create_job(_job(0), ("k0", "h0"))
        pad = "x" * 200_000  # incompressible enough: TOAST compresses, so vary it
        with pytest.raises(StoreError) as err:
            for i in range(1, 400):
                store.create_job(
                    _job(i, snapshot={"pad": os.urandom(100_000).hex() + pad[: i % 7]})
                )
        assert err.value.full and "full" in err.value.message
        assert store_unavailable(err.value)[0] == 507
        assert store.get_job("job_0") is not None  # what was written is still there
        assert store.find_idempotent("o", "k0", "h0").id == "job_0"
        store.close()
        own_pg.psql('DROP DATABASE "full"')
        own_pg.psql("DROP TABLESPACE small")
