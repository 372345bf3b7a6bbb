"""LeaseKeeper on a real store: heartbeats, takeover after a replica stops, handing back."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

import pytest

from graspbandit.service.leases import LeaseKeeper
from graspbandit.service.store import JobRow, Store, StoreThread


def _job(i: int) -> JobRow:
    return JobRow(id=f"job_{i}", owner="o", status="running", request={}, settings={})


async def test_a_stopped_replicas_jobs_are_taken_over_within_lease_plus_a_heartbeat(
    open_replica: Callable[[], Store],
) -> None:
    sa, sb = open_replica(), open_replica()
    da, dbt = StoreThread(), StoreThread()
    a = LeaseKeeper(sa, da, "A", lease_s=1.0, heartbeat_s=0.2)
    b = LeaseKeeper(sb, dbt, "B", lease_s=1.0, heartbeat_s=0.2)
    for i in range(3):
        row = _job(i)
        row.lease_owner = "A"
        a.hold(sa.create_job(row, lease_ttl_s=1.0))
    lost_a: list[str] = []
    taken: dict[str, float] = {}

    async def lost(job_id: str) -> None:
        lost_a.append(job_id)

    async def claimed_b(row: JobRow) -> None:
        taken[row.id] = time.monotonic()

    async def nothing(_: object) -> None:
        return None

    a.start(lost, nothing)
    b.start(nothing, claimed_b)
    await asyncio.sleep(1.5)  # A heartbeats: B gets nothing
    assert taken == {} and a.held == {"job_0", "job_1", "job_2"}
    await a.stop_beating()  # A stalls (as if killed)
    t_stop = time.monotonic()
    while len(taken) < 3 and time.monotonic() - t_stop < 5:
        await asyncio.sleep(0.02)
    assert set(taken) == {"job_0", "job_1", "job_2"}
    takeover = max(taken.values()) - t_stop
    assert takeover < 1.0 + 0.2 + 0.5, takeover  # lease + heartbeat (+ the loaded host)
    assert b.fence("job_0") == ("B", 2)
    # A wakes up: its fenced write is refused and its next beat reports the loss
    assert not sa.update_job("job_0", fence=a.fence("job_0"), checkpoint={"n": 1})
    await a.beat(lost, nothing, capacity=lambda: 0)
    assert sorted(lost_a) == ["job_0", "job_1", "job_2"] and a.held == set()
    await b.close()
    for t in (da, dbt):
        t.close()


async def test_a_replica_that_closes_hands_its_leases_back_at_once(
    open_replica: Callable[[], Store],
) -> None:
    sa, sb = open_replica(), open_replica()
    da, dbt = StoreThread(), StoreThread()
    a = LeaseKeeper(sa, da, "A", lease_s=60.0, heartbeat_s=1.0)
    b = LeaseKeeper(sb, dbt, "B", lease_s=60.0, heartbeat_s=1.0)
    row = _job(1)
    row.lease_owner = "A"
    a.hold(sa.create_job(row, lease_ttl_s=60.0))
    assert await b.claim() == []  # a 60 s lease
    assert await a.close() == 1
    got = await b.claim()
    assert [r.id for r in got] == ["job_1"]  # at once, not after 60 s
    for t in (da, dbt):
        t.close()


async def test_a_restarted_replica_takes_its_own_jobs_back(
    open_replica: Callable[[], Store],
) -> None:
    s = open_replica()
    d = StoreThread()
    row = _job(1)
    row.lease_owner = "api-1"
    s.create_job(row, lease_ttl_s=60.0)
    again = LeaseKeeper(s, d, "api-1", lease_s=5.0, heartbeat_s=1.0)
    assert [r.id for r in await again.claim()] == []
    assert [r.id for r in await again.claim(include_own=True)] == ["job_1"]
    d.close()


def test_the_heartbeat_must_be_shorter_than_the_lease(store: Store) -> None:
    with pytest.raises(ValueError, match="heartbeat_s"):
        LeaseKeeper(store, StoreThread(), "A", lease_s=1.0, heartbeat_s=1.0)


async def test_a_job_that_stopped_here_unwritten_is_handed_back_after_two_beats(
    open_replica: Callable[[], Store],
) -> None:
    s, other = open_replica(), open_replica()
    d = StoreThread()
    a = LeaseKeeper(s, d, "A", lease_s=60.0, heartbeat_s=1.0)
    for i in (1, 2):
        row = _job(i)
        row.lease_owner = "A"
        a.hold(s.create_job(row, lease_ttl_s=60.0))

    async def nothing(_: object) -> None:
        return None

    running = {"job_1"}  # job_2's final write failed: it ended here, the store says running
    await a.beat(nothing, nothing, capacity=lambda: 0, running=lambda: running)
    assert a.held == {"job_1", "job_2"}  # one beat: it may be a job being launched
    await a.beat(nothing, nothing, capacity=lambda: 0, running=lambda: running)
    assert a.held == {"job_1"}
    got = other.claim_jobs("B", 60.0)
    assert [r.id for r in got] == ["job_2"]  # resumable from its checkpoint, at once
    d.close()
