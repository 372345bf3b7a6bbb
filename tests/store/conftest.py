"""Fixtures of the store tests: one real PostgreSQL per test run, a fresh database per test.

The server is Debian's ``postgresql`` started in a temp dir (bench/load/pgserver.py);
where it is not installed the PostgreSQL cases skip with the reason (``.ci/run``
installs it, so CI runs them).
"""

from __future__ import annotations

import itertools
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

LOAD = Path(__file__).resolve().parents[2] / "bench" / "load"
if str(LOAD) not in sys.path:
    sys.path.insert(0, str(LOAD))

from pgserver import PgServer, pg_missing  # noqa: E402

from graspbandit.service.store import Store  # noqa: E402
from graspbandit.service.store_sqlite import SQLiteStore  # noqa: E402

_names = itertools.count()


@pytest.fixture(scope="session")
def pg_server() -> Iterator[PgServer]:
    why = pg_missing()
    if why:
        pytest.skip(why)
    with PgServer() as server:
        yield server


@pytest.fixture
def pg_url(pg_server: PgServer) -> str:
    """The URL of a new, empty database on the session's server."""
    return pg_server.create_database(f"t{next(_names)}")


@pytest.fixture(params=["sqlite", "postgres"])
def open_replica(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Callable[[], Store]]:
    """Opens stores on one shared database, as each API replica would (closed at the end)."""
    opened: list[Store] = []
    if request.param == "sqlite":
        path = tmp_path / "store.db"

        def make() -> Store:
            opened.append(SQLiteStore(path))
            return opened[-1]
    else:
        url = request.getfixturevalue("pg_url")
        from graspbandit.service.store_postgres import PostgresStore

        def make() -> Store:
            opened.append(PostgresStore(url))
            return opened[-1]

    yield make
    for s in opened:
        s.close()


@pytest.fixture
def store(open_replica: Callable[[], Store]) -> Store:
    return open_replica()
