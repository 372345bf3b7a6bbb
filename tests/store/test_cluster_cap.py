"""The cluster-wide cap on active jobs (``max_total``), on SQLite and a real PostgreSQL.

Each ``open_replica()`` is another store on the same database, as another API
replica opens it; the racing creations run in threads released together.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest
from test_store_contract import _job, _race

from graspbandit.service.store import (
    ACTIVE_STATUSES,
    ActiveJobLimit,
    ClusterJobLimit,
    JobRow,
    Store,
)


def _active(store: Store) -> int:
    counts = store.count_jobs_by_status()
    return sum(counts.get(s, 0) for s in ACTIVE_STATUSES)


def test_racing_creations_on_four_replicas_never_pass_the_cap(
    open_replica: Callable[[], Store],
) -> None:
    replicas = [open_replica() for _ in range(4)]
    for rnd in range(6):  # rounds of 24 creations of 6 keys at once, 6 on each replica
        out = _race(
            24,
            lambda i, rnd=rnd: replicas[i % 4].create_job(
                _job(f"{rnd}_{i}", owner=f"key{i % 6}"), max_active=10, max_total=5
            ),
        )
        made = [r for r in out if isinstance(r, JobRow)]
        refused = [r for r in out if isinstance(r, ClusterJobLimit)]
        assert len(made) == 5 and len(refused) == 19, (rnd, out)
        assert all(r.active == 5 and r.limit == 5 for r in refused)
        assert _active(replicas[0]) == 5 and _active(replicas[3]) == 5
        for r in made:  # the next round starts from an empty cluster
            replicas[rnd % 4].update_job(r.id, status="done")


def test_a_job_that_stops_frees_its_place_and_running_ones_count(
    open_replica: Callable[[], Store],
) -> None:
    a, b = open_replica(), open_replica()
    first = a.create_job(_job(1), max_total=2)
    b.create_job(_job(2, owner="bob"), max_total=2)
    a.update_job(first.id, status="running")  # running holds its place as queued does
    with pytest.raises(ClusterJobLimit) as err:
        b.create_job(_job(3, owner="carol"), max_total=2)
    assert (err.value.active, err.value.limit) == (2, 2)
    assert b.get_job("job_3") is None  # nothing was written
    b.update_job(first.id, status="done")  # on the other replica
    assert a.create_job(_job(4, owner="carol"), max_total=2).id == "job_4"
    a.update_job("job_2", status="cancelled")
    a.create_job(_job(5), max_total=2)
    with pytest.raises(ClusterJobLimit):
        b.create_job(_job(6), max_total=2)


def test_an_idempotent_repeat_gets_its_job_at_the_cap(open_replica: Callable[[], Store]) -> None:
    a, b = open_replica(), open_replica()
    made = a.create_job(_job(1), ("k1", "h1"), max_total=1)
    # The cap is full, yet a retry of the admitted request (on another replica) is answered.
    again = b.create_job(_job("retry"), ("k1", "h1"), max_total=1)
    assert again.id == made.id
    with pytest.raises(ClusterJobLimit):
        b.create_job(_job(2), ("k2", "h2"), max_total=1)
    assert b.find_idempotent("alice", "k2", "h2") is None  # a refused job keeps no key


def test_the_per_key_limit_answers_first_when_both_are_reached(
    open_replica: Callable[[], Store],
) -> None:
    a = open_replica()
    a.create_job(_job(1), max_active=1, max_total=1)
    with pytest.raises(ActiveJobLimit):  # the caller's own limit: 429, not the cluster's 503
        a.create_job(_job(2), max_active=1, max_total=1)
    with pytest.raises(ClusterJobLimit):
        a.create_job(_job(3, owner="bob"), max_active=1, max_total=1)


def test_without_a_cap_creations_are_unchanged(open_replica: Callable[[], Store]) -> None:
    a, b = open_replica(), open_replica()
    out = _race(12, lambda i: (a, b)[i % 2].create_job(_job(i, owner=f"key{i % 3}")))
    assert all(isinstance(r, JobRow) for r in out), out
    assert _active(a) == 12
