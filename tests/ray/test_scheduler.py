"""The pool's decisions without Ray: slots, call sizes, affinity, stealing, fairness."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from graspbandit.workers.pool import Scheduler
from graspbandit.workers.pool.scheduler import PieceTask

SEED = np.random.SeedSequence(0)


def _tasks(job: str, blocks: list[int], samples: int = 1000, request: int = 0) -> list[PieceTask]:
    return [
        PieceTask(job, request, i, b, np.array([4 * b]), np.array([samples]), SEED)
        for i, b in enumerate(blocks)
    ]


def _sched(actors: int = 2, **kw: float) -> Scheduler:
    s = Scheduler(**kw)
    for aid in range(actors):
        s.add_actor(aid)
    return s


def test_homes_are_balanced_with_bounded_load() -> None:
    s = _sched(actors=3)
    s.add_job("j", 12)
    homes = Counter(s.home("j", b) for b in range(12))
    assert sorted(homes.values()) == [4, 4, 4]


def test_only_a_dead_actors_blocks_move() -> None:
    s = _sched(actors=4)
    s.add_job("j", 64)
    before = [s.home("j", b) for b in range(64)]
    s.set_healthy(2, False)
    after = [s.home("j", b) for b in range(64)]
    assert 2 not in after
    moved = sum(x != y for x, y in zip(before, after, strict=True))
    lost = before.count(2)
    assert lost <= moved <= lost + 64 // 4  # its blocks, plus a little load levelling


def test_call_carries_the_target_cost_and_adapts_to_measured_cost() -> None:
    s = _sched(actors=1, target_call_s=0.04)
    s.add_job("j", 1)
    s.enqueue(_tasks("j", [0] * 100, samples=1000))
    s.actors[0].built["j"] = {0}
    first = s.next_call(0)
    # prior 2 us/sample: 40 ms is 20 pieces of 1000 samples
    assert 18 <= len(first) <= 21
    s.record(
        0,
        "j",
        samples=20_000,
        sample_s=0.2,
        built_arms=np.empty(0, np.int64),
        build_s=0.0,
        served_arms=np.array([0]),
    )
    for _ in range(5):
        s.record(
            0,
            "j",
            samples=20_000,
            sample_s=0.2,
            built_arms=np.empty(0, np.int64),
            build_s=0.0,
            served_arms=np.array([0]),
        )
    assert s.sec_per_sample("j") == pytest.approx(1e-5)
    second = s.next_call(0)
    assert len(second) in (4, 5, 6)  # 10 us/sample: 4 pieces, one more within the overshoot


def test_a_job_with_longer_calls_gets_them_unless_a_shorter_job_is_open() -> None:
    s = _sched(actors=1, target_call_s=0.04, max_calls=4)
    s.add_job("long", 1, call_s=0.16)
    s.enqueue(_tasks("long", [0] * 800, samples=1000))
    s.actors[0].built["long"] = {0}

    def call() -> list[PieceTask]:
        out = s.next_call(0)
        s.call_finished(0)  # keep the slots free: only the sizes are tested here
        return out

    # Alone, the long job's calls carry 0.16 s (80 pieces at the 2 us/sample prior).
    assert 78 <= len(call()) <= 81
    # While a job with short calls is open every call is short, the long job's
    # too: the short job's pieces never wait behind 0.16-s calls.
    s.add_job("short", 1)
    s.enqueue(_tasks("short", [0] * 400, samples=1000))
    s.actors[0].built["short"] = {0}
    calls = [call() for _ in range(4)]
    assert [{t.job for t in c} for c in calls] == [{"long"}, {"short"}, {"long"}, {"short"}]
    assert all(18 <= len(c) <= 21 for c in calls)
    s.remove_job("short")
    assert 78 <= len(call()) <= 81
    with pytest.raises(ValueError, match="call_s"):
        s.add_job("bad", 1, call_s=0)


def test_a_long_job_leaves_the_last_slot_to_a_job_with_shorter_calls() -> None:
    s = _sched(actors=1, target_call_s=0.04, max_calls=2)
    s.add_job("long", 1, call_s=0.16)
    s.enqueue(_tasks("long", [0] * 800, samples=1000))
    assert s.next_call(0) and s.next_call(0)  # alone: both slots
    s.call_finished(0)
    s.call_finished(0)
    s.add_job("plan", 1)
    assert {t.job for t in s.next_call(0)} == {"long"}
    assert s.next_call(0) == []  # the plan has nothing waiting: the slot stays free
    assert s.actors[0].in_flight == 1
    s.enqueue(_tasks("plan", [0], samples=500))
    assert {t.job for t in s.next_call(0)} == {"plan"}
    s.call_finished(0)
    s.call_finished(0)
    s.remove_job("plan")
    assert s.next_call(0) and s.next_call(0)  # the plan is gone: both slots again


def test_call_length_follows_the_deadline() -> None:
    from graspbandit.workers.pool import PoolSettings

    p = PoolSettings(target_call_s=0.05, max_call_s=0.2, deadline_fraction=0.05)
    assert p.call_s_for(None) == 0.05
    assert p.call_s_for(0.5) == 0.05  # a plan keeps short calls
    assert p.call_s_for(2.0) == pytest.approx(0.1)
    assert p.call_s_for(60.0) == 0.2
    assert PoolSettings(target_call_s=0.3, max_call_s=0.2).call_s_for(60.0) == 0.3


def test_at_most_max_calls_in_flight() -> None:
    s = _sched(actors=1, max_calls=2)
    s.add_job("j", 1)
    s.enqueue(_tasks("j", [0] * 1000, samples=5000))
    assert s.next_call(0) and s.next_call(0)
    assert s.next_call(0) == []
    assert s.free_actors() == []
    s.call_finished(0)
    assert s.free_actors() == [0]
    assert s.actors[0].max_in_flight == 2


def test_pieces_go_to_their_owner_and_others_steal_only_when_it_is_busy() -> None:
    s = _sched(actors=2, max_calls=2, target_call_s=0.009)  # 2 pieces + one build per call
    s.add_job("j", 2)
    home0 = s.home("j", 0)
    other = 1 - home0
    s.enqueue(_tasks("j", [0] * 40))
    assert s.next_call(other) == []  # not its block, owner has free slots
    assert s.next_call(other, steal=True) == []
    assert len(s.next_call(home0)) == 2
    assert s.next_call(other, steal=True) == []  # owner still has a free slot
    assert len(s.next_call(home0)) == 2  # owner now saturated, 36 pieces (72 ms) behind
    stolen = s.next_call(other, steal=True)
    assert len(stolen) == 2
    assert s.owners("j", 0) == {0, 1}  # the thief owns the block now


def test_no_steal_when_the_owner_gets_to_it_sooner() -> None:
    s = _sched(actors=2, max_calls=2, target_call_s=0.009)
    s.add_job("j", 2)
    home0 = s.home("j", 0)
    s.actors[home0].built["j"] = {0}
    s.enqueue(_tasks("j", [0] * 3))
    assert len(s.next_call(home0)) == 1
    assert len(s.next_call(home0)) == 1
    # One piece (2 ms) left: its owner gets to it before a thief could build the arm.
    assert s.next_call(1 - home0, steal=True) == []


def test_a_small_batch_is_shared_by_every_actor() -> None:
    s = _sched(actors=2, max_calls=2, target_call_s=0.04)
    s.add_job("j", 1)
    for aid in (0, 1):
        s.add_owner("j", 0, aid)
    for aid in (0, 1):
        s.actors[aid].built["j"] = {0}
    s.enqueue(_tasks("j", [0] * 8, samples=4000))  # 64 ms of work: under 4 calls' target
    sizes = [len(s.next_call(aid)) for aid in (0, 1, 0, 1)]
    assert sizes == [2, 2, 2, 2]


def test_forgotten_actor_owns_nothing() -> None:
    s = _sched(actors=2)
    s.add_job("j", 1)
    s.add_owner("j", 0, 0)
    s.add_owner("j", 0, 1)
    s.actors[1].built["j"] = {0}
    s.forget_actor(1)
    assert 1 not in s.owners("j", 0) or s.home("j", 0) == 1
    assert s.actors[1].built == {}


def test_jobs_with_one_spec_share_homes_owners_and_built_arms() -> None:
    s = _sched(actors=4)
    s.add_job("a", 16, state="spec", affinity="spec/4")
    s.add_job("b", 16, state="spec", affinity="spec/4")
    assert [s.home("a", b) for b in range(16)] == [s.home("b", b) for b in range(16)]
    s.add_owner("a", 3, 2)
    assert 2 in s.owners("b", 3)
    s.record(
        1,
        "a",
        samples=10,
        sample_s=0.0,
        built_arms=np.array([7]),
        build_s=0.01,
        served_arms=np.array([7]),
    )
    assert s.actors[1].built["spec"] == {7}
    s.remove_job("a")
    assert 2 in s.owners("b", 3)  # b still uses the shared state
    s.forget_state("spec")
    assert s.actors[1].built == {}


def test_jobs_are_served_round_robin() -> None:
    s = _sched(actors=1, max_calls=100, target_call_s=0.002)  # one piece per call
    for job in ("big", "small"):
        s.add_job(job, 1)
    s.enqueue(_tasks("big", [0] * 50))
    s.enqueue(_tasks("small", [0] * 3))
    order = [s.next_call(0)[0].job for _ in range(8)]
    assert order[:6] == ["big", "small"] * 3
    assert order[6:] == ["big", "big"]


def test_requeued_pieces_go_first_and_delivered_ones_are_skipped() -> None:
    s = _sched(actors=1, target_call_s=0.002)
    s.add_job("j", 1)
    a, b, c = _tasks("j", [0, 0, 0])
    s.enqueue([b, c])
    a.done = False
    b.done = True
    assert s.requeue([a, b]) == 1
    assert s.next_call(0) == [a]
    assert s.next_call(0) == [c]  # b was delivered meanwhile: dropped


def test_removed_job_returns_its_waiting_pieces() -> None:
    s = _sched(actors=1)
    s.add_job("j", 1)
    s.enqueue(_tasks("j", [0, 0]))
    assert len(s.remove_job("j")) == 2
    assert s.remove_job("j") == []
    assert s.next_call(0) == []


def test_no_healthy_actor_means_no_home() -> None:
    s = _sched(actors=1)
    s.add_job("j", 3)
    s.set_healthy(0, False)
    assert s.home("j", 0) is None
    assert s.free_actors() == []
