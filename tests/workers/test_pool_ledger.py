"""The pool's ledger without Ray: every piece counted once, batches complete once.

The ledger is driven here as the pool drives it (submit, deliver, lose, finish),
with ``concurrent.futures.Future`` for the batches' futures and a hand-set clock.
The rewards are made so that a batch assembled right has, for entry ``e``, the
values ``e * 1e6 + 0, 1, ..., counts[e] - 1`` whatever the cut, the order of
delivery, the lost calls and the duplicates.
"""

from __future__ import annotations

import subprocess
import sys
from concurrent.futures import Future

import numpy as np
import pytest

from graspbandit.workers.pool.ledger import Ledger, Request
from graspbandit.workers.pool.pieces import Piece, assemble, plan_pieces
from graspbandit.workers.pool.scheduler import PieceTask
from graspbandit.workers.pool.worker import CallReport, JobReport


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _rewards(pieces: list[Piece], num_entries: int) -> list[list[np.ndarray]]:
    """Piece ``p``'s rewards for each of its entries: the entry's next sample numbers."""
    done = np.zeros(num_entries, dtype=np.int64)
    out = []
    for p in pieces:
        got = []
        for e, n in zip(p.entries.tolist(), p.counts.tolist(), strict=True):
            got.append(e * 1e6 + done[e] + np.arange(n, dtype=np.float64))
            done[e] += n
        out.append(got)
    return out


def _expected(counts: np.ndarray) -> list[np.ndarray]:
    return [e * 1e6 + np.arange(n, dtype=np.float64) for e, n in enumerate(counts.tolist())]


def _submit(
    ledger: Ledger, job: str, arms: np.ndarray, counts: np.ndarray, *, piece_samples: int = 300
) -> tuple[Request, list[PieceTask], list[list[np.ndarray]]]:
    pieces = plan_pieces(arms, counts, 4, piece_samples)
    req = ledger.submit(job, arms.size, pieces, Future())
    tasks = [
        PieceTask(job, req.rid, i, p.block, arms[p.entries], p.counts, (0, (), 4))
        for i, p in enumerate(pieces)
    ]
    return req, tasks, _rewards(pieces, arms.size)


def _report(job: str, tasks: list[PieceTask], *, built: list[int] = ()) -> JobReport:
    samples = sum(t.samples for t in tasks)
    return JobReport(
        job_id=job,
        values=np.zeros(samples),
        sample_s=1e-6 * samples,
        build_s=1e-3 * len(built),
        samples=samples,
        built_arms=np.asarray(built, dtype=np.int64),
        evicted_arms=0,
        cache_bytes=0,
    )


def _ledger(clock: Clock, actors: int = 2) -> Ledger:
    ledger = Ledger(clock=clock)
    for aid in range(actors):
        ledger.add_actor(aid, pid=1000 + aid, node_id=f"node{aid}")
    ledger.open_job("j")
    return ledger


def test_a_batch_completes_when_its_last_piece_arrives_and_is_counted_once() -> None:
    clock = Clock()
    ledger = _ledger(clock)
    arms, counts = np.arange(10), np.full(10, 70)  # blocks of 280, 280, 140 samples
    req, tasks, rewards = _submit(ledger, "j", arms, counts, piece_samples=200)
    assert len(tasks) == 5 and req.samples == 700
    clock.now = 101.0
    first = ledger.deliver(
        0, "node0", tasks[:4], _report("j", tasks[:4], built=[0, 1]), rewards[:4]
    )
    assert first == [] and req.remaining == 1 and not req.future.done()
    clock.now = 102.5
    done = ledger.deliver(1, "node1", tasks[4:], _report("j", tasks[4:], built=[1]), rewards[4:])
    assert done == [req] and req.remaining == 0
    for got, want in zip(
        assemble(req.num_entries, req.pieces, req.results), _expected(counts), strict=True
    ):
        np.testing.assert_array_equal(got, want)
    s = ledger.job_stats("j", spec_bytes=123, state_key="k")
    assert (s.samples, s.batches, s.pieces, s.calls) == (700, 1, 5, 2)
    assert s.samples_by_node == {
        "node0": sum(t.samples for t in tasks[:4]),
        "node1": tasks[4].samples,
    }
    assert (s.arms_built, s.builds, s.duplicate_build_ratio) == (2, 3, 1.5)
    assert s.first_result_s == s.wall_s == pytest.approx(2.5)
    assert s.busy_by_actor[1] == pytest.approx(1e-6 * tasks[4].samples + 1e-3)
    assert (s.spec_bytes, s.state_key, s.duplicate_pieces, s.resent_pieces) == (123, "k", 0, 0)
    assert all(t.done for t in tasks)


def test_a_piece_delivered_twice_counts_once_and_the_first_copy_is_kept() -> None:
    ledger = _ledger(Clock())
    arms, counts = np.arange(8), np.full(8, 100)
    req, tasks, rewards = _submit(ledger, "j", arms, counts)
    ledger.deliver(0, "node0", tasks[:1], _report("j", tasks[:1]), rewards[:1])
    other = [[r + 0.5 for r in rewards[0]]]  # a late copy from a lost call
    assert ledger.deliver(1, "node1", tasks[:1], _report("j", tasks[:1]), other) == []
    assert req.results[0] is rewards[0]
    done = ledger.deliver(1, "node1", tasks[1:], _report("j", tasks[1:]), rewards[1:])
    assert done == [req]
    s = ledger.job_stats("j", spec_bytes=0, state_key="k")
    assert (s.samples, s.pieces, s.duplicate_pieces) == (800, len(tasks), 1)
    assert ledger.discarded_pieces == 1
    # Both actors are credited with what they ran, the copy included.
    assert ledger.actor(0).pieces + ledger.actor(1).pieces == len(tasks) + 1


def test_pieces_of_finished_cancelled_or_ended_batches_are_discarded() -> None:
    ledger = _ledger(Clock())
    arms, counts = np.arange(8), np.full(8, 100)
    # Abandoned: the pool's `finally` ran.
    req, tasks, rewards = _submit(ledger, "j", arms, counts)
    ledger.finish(req.rid)
    assert ledger.deliver(0, "n", tasks, _report("j", tasks), rewards) == []
    assert not any(t.done for t in tasks) and req.results == [None] * len(tasks)
    # Cancelled, the pool's `finally` not run yet.
    cancelled, tasks, rewards = _submit(ledger, "j", arms, counts)
    assert cancelled.future.cancel()
    assert ledger.deliver(0, "n", tasks, _report("j", tasks), rewards) == []
    assert ledger.discarded_pieces == 2 * len(tasks)
    # The job ended while the call was out: its open batches are handed back.
    req, tasks, rewards = _submit(ledger, "j", arms, counts)
    assert {r.rid for r in ledger.end_job("j")} == {cancelled.rid, req.rid}
    assert not ledger.is_open("j")
    assert ledger.deliver(1, "n", tasks, _report("j", tasks), rewards) == []
    assert ledger.discarded_pieces == 3 * len(tasks)
    assert ledger.actor(0).pieces + ledger.actor(1).pieces == 3 * len(tasks)
    with pytest.raises(KeyError):
        ledger.job_stats("j", spec_bytes=0, state_key="k")


def test_a_lost_call_resends_only_the_pieces_still_wanted() -> None:
    ledger = _ledger(Clock())
    ledger.open_job("other")
    req, tasks, rewards = _submit(ledger, "j", np.arange(8), np.full(8, 100))
    gone, gone_tasks, _ = _submit(ledger, "other", np.arange(4), np.full(4, 10))
    ledger.deliver(0, "n", tasks[:1], _report("j", tasks[:1]), rewards[:1])
    ledger.finish(gone.rid)
    call = tasks[:2] + gone_tasks  # the first piece was delivered, "other"'s batch abandoned
    alive = ledger.resendable(call)
    assert alive == [tasks[1]]
    ledger.count_lost(alive, requeued=len(alive))
    assert (ledger.lost_calls, ledger.resent_pieces) == (1, 1)
    assert ledger.job_stats("j", spec_bytes=0, state_key="k").resent_pieces == 1
    assert ledger.job_stats("other", spec_bytes=0, state_key="k").resent_pieces == 0
    assert ledger.open_requests(call) == [req]


def test_a_new_process_in_a_slot_counts_a_restart() -> None:
    clock = Clock()
    ledger = _ledger(clock)
    assert ledger.answered(0, 1000, "node0") is False
    assert ledger.answered(0, 2000, "node9") is True
    assert ledger.answered(0, 2000, "node9") is False
    ledger.count_call(0, CallReport(jobs=[], busy_s=0.2, cpu_s=0.1, pid=2000, node_id="node9"))
    clock.now = 110.0
    stats = ledger.pool_stats(healthy={0: True, 1: False}, max_in_flight={0: 2, 1: 0})
    a0, a1 = stats.actors
    assert (a0.pid, a0.node_id, a0.restarts, a0.calls, a0.busy_s) == (2000, "node9", 1, 1, 0.2)
    assert (a1.healthy, a1.restarts, a1.calls) == (False, 0, 0)
    assert stats.wall_s == pytest.approx(10.0)
    assert stats.utilisation() == [pytest.approx(0.02), 0.0]
    with pytest.raises(ValueError):
        ledger.add_actor(5, 1, "x")  # slots are added in order
    with pytest.raises(ValueError):
        ledger.open_job("j")


def test_random_deliveries_losses_and_late_copies_deliver_every_batch_exactly_once() -> None:
    rng = np.random.default_rng(7)
    ledger = _ledger(Clock(), actors=3)
    ledger.open_job("k")
    wanted: dict[int, np.ndarray] = {}  # get a batch's counts from its id
    rewards_of: dict[tuple[int, int], list[np.ndarray]] = {}  # get rewards from a task's key
    queue: list[PieceTask] = []
    for b in range(12):
        job = ("j", "k")[b % 2]
        arms = rng.choice(32, size=int(rng.integers(1, 20)), replace=False)
        counts = rng.integers(0, 400, size=arms.size)
        req, tasks, rewards = _submit(ledger, job, arms, counts, piece_samples=250)
        wanted[req.rid] = counts
        rewards_of.update({t.key: r for t, r in zip(tasks, rewards, strict=True)})
        queue += tasks
    completions: dict[int, int] = {}  # get times completed from a batch's id
    late: list[list[PieceTask]] = []
    returned = requeued = lost = 0

    def deliver(aid: int, call: list[PieceTask]) -> None:
        nonlocal returned
        for job in ("j", "k"):
            ts = [t for t in call if t.job == job]
            if not ts:
                continue
            returned += len(ts)
            rewards = [rewards_of[t.key] for t in ts]
            for req in ledger.deliver(aid, f"node{aid}", ts, _report(job, ts), rewards):
                completions[req.rid] = completions.get(req.rid, 0) + 1
                got = assemble(req.num_entries, req.pieces, req.results)
                for x, y in zip(got, _expected(wanted[req.rid]), strict=True):
                    np.testing.assert_array_equal(x, y)
                req.future.set_result(got)
                ledger.finish(req.rid)

    while queue or late:
        if late and (not queue or rng.random() < 0.2):
            deliver(int(rng.integers(3)), late.pop(int(rng.integers(len(late)))))
            continue
        call = [queue.pop(int(rng.integers(len(queue)))) for _ in range(min(3, len(queue)))]
        if rng.random() < 0.3:  # lost: re-sent; half of the lost calls still come back later
            alive = ledger.resendable(call)
            queue[:0] = alive
            ledger.count_lost(alive, len(alive))
            lost += 1
            requeued += len(alive)
            if rng.random() < 0.5:
                late.append(call)
        else:
            deliver(int(rng.integers(3)), call)
    assert completions == dict.fromkeys(wanted, 1)
    js, ks = (ledger.job_stats(j, spec_bytes=0, state_key="s") for j in ("j", "k"))
    assert js.samples + ks.samples == sum(int(c.sum()) for c in wanted.values())
    assert js.batches + ks.batches == len(wanted)
    assert js.pieces + ks.pieces == len(rewards_of)
    # Every piece that came back was counted once or discarded; duplicates are discarded.
    assert js.pieces + ks.pieces + ledger.discarded_pieces == returned
    assert js.duplicate_pieces + ks.duplicate_pieces <= ledger.discarded_pieces
    assert (ledger.lost_calls, ledger.resent_pieces) == (lost, requeued)
    assert js.resent_pieces + ks.resent_pieces == requeued
    assert lost > 0 and ledger.discarded_pieces > 0
    assert sum(ledger.actor(a).pieces for a in range(3)) == returned


def test_the_pure_rooms_import_without_ray() -> None:
    code = (
        "import sys\n"
        "import graspbandit.workers.pool.ledger, graspbandit.workers.pool.specs\n"
        "import graspbandit.workers.pool.stats\n"
        "from graspbandit.workers.pool import JobStats, PieceSampler, Scheduler\n"
        "assert 'ray' not in sys.modules, 'ray was imported'\n"
        "from graspbandit.workers.pool import SamplerPool\n"
        "assert 'ray' in sys.modules and SamplerPool.__module__.endswith('.pool')\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
