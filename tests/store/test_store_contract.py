"""The Store contract, on SQLite and on a real PostgreSQL alike.

``open_replica`` opens another store on the same database, as a second API
replica would: the cases across replicas are the ones PostgreSQL is for.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import pytest

from graspbandit.service.store import (
    ActiveJobLimit,
    IdempotencyConflict,
    JobRow,
    ShapeRow,
    Store,
)


def _job(i: int | str, owner: str = "alice", status: str = "queued", **kw: object) -> JobRow:
    return JobRow(
        id=f"job_{i}",
        owner=owner,
        status=status,
        request={"i": str(i)},
        settings={"policy": "uniform"},
        **kw,  # type: ignore[arg-type]
    )


def _race(n: int, fn: Callable[[int], object]) -> list[object]:
    """Run ``fn(0..n-1)`` in n threads released together; results or exceptions."""
    gate = threading.Barrier(n)
    out: list[object] = [None] * n

    def run(i: int) -> None:
        gate.wait()
        try:
            out[i] = fn(i)
        except Exception as exc:  # the race's losers answer with errors, kept for asserts
            out[i] = exc

    threads = [threading.Thread(target=run, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    return out


def test_keys_are_replaced_by_the_configured_set(store: Store) -> None:
    store.set_api_key_hashes(["a", "b"])
    store.set_api_key_hashes(["b", "c"])
    assert store.api_key_hashes() == {"b", "c"}


def test_shapes_are_shared_between_replicas_with_their_owners(
    open_replica: Callable[[], Store],
) -> None:
    a, b = open_replica(), open_replica()
    a.put_shape(ShapeRow("shp_1", {"obs": [1.5]}, {"gp": {"l": 0.2}}, 1.0), "alice")
    got = b.get_shape("shp_1", "alice")
    assert got is not None and got.record == {"gp": {"l": 0.2}} and got.request == {"obs": [1.5]}
    assert b.get_shape("shp_1", "bob") is None
    assert b.add_shape_owner("shp_1", "bob") and a.get_shape("shp_1", "bob") is not None
    assert not b.add_shape_owner("shp_nope", "bob")
    a.put_shape(ShapeRow("shp_1", {"obs": [9]}, {"gp": {}}, 2.0), "carol")  # same id: kept
    assert b.get_shape("shp_1", "carol").record == {"gp": {"l": 0.2}}


def test_jobs_round_trip_and_page_newest_first(store: Store) -> None:
    for i in range(5):
        store.create_job(_job(i, status="done" if i % 2 else "queued"))
    assert store.update_job("job_3", snapshot={"samples": 42}, error=None)
    assert not store.update_job("job_missing", snapshot={})
    full = store.get_job("job_3")
    assert full.snapshot == {"samples": 42} and full.request == {"i": "3"}
    light = store.get_job("job_3", light=True)
    assert light.request == {} and light.snapshot == {"samples": 42}
    page = store.list_jobs("alice", limit=2)
    assert [r.id for r in page] == ["job_4", "job_3"]
    nxt = store.list_jobs("alice", limit=2, before=page[-1].seq)
    assert [r.id for r in nxt] == ["job_2", "job_1"]
    assert [r.id for r in store.list_jobs("alice", limit=9, status="done")] == ["job_3", "job_1"]
    assert store.count_jobs_by_status() == {"queued": 3, "done": 2}
    assert store.count_active_jobs("alice") == 3 and store.count_active_jobs("bob") == 0
    assert [r.id for r in store.jobs_with_status(["queued"])] == ["job_0", "job_2", "job_4"]
    with pytest.raises(KeyError):
        store.update_job("job_3", lease_owner="me")  # leases change only through their methods


def test_an_idempotency_key_makes_one_job_across_replicas(
    open_replica: Callable[[], Store],
) -> None:
    replicas = [open_replica() for _ in range(4)]
    out = _race(4, lambda i: replicas[i].create_job(_job(f"r{i}"), ("k1", "h1")))
    assert all(isinstance(r, JobRow) for r in out), out
    assert len({r.id for r in out}) == 1  # every replica answers with the same job
    assert replicas[0].count_active_jobs("alice") == 1
    with pytest.raises(IdempotencyConflict) as err:
        replicas[1].create_job(_job("other"), ("k1", "h2"))
    assert err.value.job_id == out[0].id
    assert replicas[2].find_idempotent("alice", "k1", "h1").id == out[0].id


def test_the_per_key_limit_holds_across_replicas(open_replica: Callable[[], Store]) -> None:
    replicas = [open_replica() for _ in range(4)]
    out = _race(8, lambda i: replicas[i % 4].create_job(_job(i), max_active=3))
    made = [r for r in out if isinstance(r, JobRow)]
    refused = [r for r in out if isinstance(r, ActiveJobLimit)]
    assert len(made) == 3 and len(refused) == 5, out
    assert replicas[0].count_active_jobs("alice") == 3
    replicas[0].create_job(_job("bob1", owner="bob"), max_active=3)  # other keys unaffected
    replicas[1].update_job(made[0].id, status="done")
    replicas[2].create_job(_job("again"), max_active=3)  # a finished job frees a place


def test_a_lease_is_held_renewed_fenced_and_taken_over(open_replica: Callable[[], Store]) -> None:
    a, b = open_replica(), open_replica()
    row = a.create_job(_job(1, lease_owner="A"), lease_ttl_s=0.6)
    assert row.lease_epoch == 1
    assert b.claim_jobs("B", ttl_s=5.0) == []  # held: nobody else gets it
    assert a.renew_leases("A", ttl_s=0.6) == {"job_1"}
    assert a.update_job("job_1", fence=("A", 1), checkpoint={"n": 10})
    time.sleep(0.8)  # A stopped heartbeating: the lease lapses
    taken = b.claim_jobs("B", ttl_s=5.0)
    assert [r.id for r in taken] == ["job_1"]
    assert taken[0].lease_epoch == 2 and taken[0].checkpoint == {"n": 10}
    # A wakes up: its writes are refused, its heartbeat says the job is gone
    assert not a.update_job("job_1", fence=("A", 1), checkpoint={"n": 99})
    assert a.renew_leases("A", ttl_s=5.0) == set()
    assert b.update_job("job_1", fence=("B", 2), checkpoint={"n": 11})
    assert a.get_job("job_1").checkpoint == {"n": 11}
    assert b.claim_jobs("B", ttl_s=5.0) == []  # held by B now


def test_leases_handed_back_are_claimable_at_once(open_replica: Callable[[], Store]) -> None:
    a, b = open_replica(), open_replica()
    for i in range(3):
        a.create_job(_job(i, lease_owner="A"), lease_ttl_s=60.0)
    a.create_job(_job("done", status="done", lease_owner="A"), lease_ttl_s=60.0)
    assert a.release_leases("A", ["job_0"]) == 1
    assert [r.id for r in b.claim_jobs("B", ttl_s=60.0)] == ["job_0"]
    assert a.release_leases("A") == 3  # the rest, the finished job's included
    # finished jobs are never claimed
    assert [r.id for r in b.claim_jobs("B", ttl_s=60.0)] == ["job_1", "job_2"]
    assert not a.update_job("job_1", fence=("A", 1), status="done")


def test_concurrent_claimers_never_share_a_job(open_replica: Callable[[], Store]) -> None:
    first = open_replica()
    for i in range(40):
        first.create_job(_job(i))  # no lease: all claimable
    replicas = [first] + [open_replica() for _ in range(3)]
    out = _race(4, lambda i: replicas[i].claim_jobs(f"R{i}", ttl_s=60.0, limit=15))
    ids = [r.id for rows in out for r in rows]  # type: ignore[union-attr]
    assert len(ids) == 40 and len(set(ids)) == 40
    owners = {r.id: r.lease_owner for r in first.jobs_with_status(["queued"])}
    assert all(owners[r.id] == f"R{i}" for i, rows in enumerate(out) for r in rows)  # type: ignore[union-attr]


def test_the_store_clock_is_the_wall_clock(store: Store) -> None:
    assert abs(store.now() - time.time()) < 5.0
