"""The actor's logic without Ray: pieces, the bounded line cache, job state."""

from __future__ import annotations

import numpy as np
import pytest

from graspbandit.workers.pool import JobSpec, SamplerWorker, plan_pieces, sample_batch
from graspbandit.workers.pool.pieces import assemble, piece_seed
from graspbandit.workers.pool.worker import JobWork

SEED = np.random.SeedSequence(3, spawn_key=(1, 0))


def _work(
    spec: JobSpec, arms: np.ndarray, counts: np.ndarray, job_id: str = "j"
) -> tuple[JobWork, list]:
    pieces = plan_pieces(arms, counts, spec.block_arms, spec.piece_samples)
    work = JobWork.pack(
        job_id,
        spec,
        [
            ((0, i), arms[p.entries], p.counts, piece_seed(SEED, p.block, p.part))
            for i, p in enumerate(pieces)
        ],
    )
    return work, pieces


def _rewards_by_entry(n: int, work: JobWork, pieces: list, values: np.ndarray) -> list[np.ndarray]:
    return assemble(n, pieces, work.split(values))


@pytest.mark.parametrize("counts", [[3, 0, 5, 2, 0, 7], [0, 0], []])
def test_split_cuts_a_reply_by_piece_and_entry(counts: list[int]) -> None:
    c = np.array(counts, dtype=np.int64)
    pieces = [
        ((0, 0), np.arange(c.size // 2), c[: c.size // 2], SEED),
        ((0, 1), np.arange(c.size - c.size // 2), c[c.size // 2 :], SEED),
    ]
    work = JobWork.pack("j", None, pieces)
    values = np.arange(float(c.sum()))
    want = np.split(values, np.cumsum(c)[:-1]) if c.size else []  # the reference cut
    got = [e for piece in work.split(values) for e in piece]
    assert [len(p) for p in work.split(values)] == [c.size // 2, c.size - c.size // 2]
    assert len(got) == len(want)
    for x, y in zip(got, want, strict=True):
        np.testing.assert_array_equal(x, y)


def test_worker_returns_the_reference_rewards(spec: JobSpec) -> None:
    arms = np.arange(0, 48, 3)
    counts = np.full(arms.size, 500)
    work, pieces = _work(spec, arms, counts)
    report = SamplerWorker(cache_bytes=2**30).run([work])
    (jr,) = report.jobs
    assert jr.samples == counts.sum()
    np.testing.assert_array_equal(np.sort(jr.built_arms), arms)
    got = _rewards_by_entry(arms.size, work, pieces, jr.values)
    want = sample_batch(
        spec.evaluator(),
        arms,
        counts,
        SEED,
        block_arms=spec.block_arms,
        piece_samples=spec.piece_samples,
    )
    for x, y in zip(got, want, strict=True):
        np.testing.assert_array_equal(x, y)


def test_second_call_builds_nothing_new(spec: JobSpec) -> None:
    worker = SamplerWorker(cache_bytes=2**30)
    arms, counts = np.arange(8), np.full(8, 100)
    worker.run([_work(spec, arms, counts)[0]])
    again = worker.run([_work(spec, arms, counts)[0]]).jobs[0]
    assert again.built_arms.size == 0
    assert again.build_s < again.sample_s + 1.0


def test_cache_stays_within_its_bound_and_rewards_do_not_change(spec: JobSpec) -> None:
    one_arm = 100_000  # about 2 lines x ~45 kB
    worker = SamplerWorker(cache_bytes=6 * one_arm)
    arms = np.arange(24)
    counts = np.full(arms.size, 50)
    evicted = 0
    for lo in range(0, 24, 4):
        work, _ = _work(spec, arms[lo : lo + 4], counts[lo : lo + 4])
        jr = worker.run([work]).jobs[0]
        evicted += jr.evicted_arms
    mem = worker.memory()
    assert evicted > 0
    assert mem.cache_bytes["j"] <= 6 * one_arm + 4 * one_arm  # bound + one call's arms
    assert mem.cached_arms["j"] < 24
    work, pieces = _work(spec, arms, counts)
    got = _rewards_by_entry(arms.size, work, pieces, worker.run([work]).jobs[0].values)
    want = sample_batch(
        spec.evaluator(),
        arms,
        counts,
        SEED,
        block_arms=spec.block_arms,
        piece_samples=spec.piece_samples,
    )
    for x, y in zip(got, want, strict=True):
        np.testing.assert_array_equal(x, y)


def test_end_job_drops_its_state(spec: JobSpec) -> None:
    worker = SamplerWorker(cache_bytes=2**30)
    worker.run([_work(spec, np.arange(4), np.full(4, 10), job_id="a")[0]])
    assert worker.memory().cache_bytes["a"] > 0
    assert worker.end_job("a")
    assert not worker.end_job("a")
    assert worker.memory().cache_bytes == {}


def test_least_recently_used_job_is_dropped_beyond_max_jobs(spec: JobSpec) -> None:
    worker = SamplerWorker(cache_bytes=2**30, max_jobs=2)
    for job_id in ("a", "b", "c"):
        worker.run([_work(spec, np.arange(2), np.full(2, 5), job_id=job_id)[0]])
    assert set(worker.memory().cache_bytes) == {"b", "c"}
    assert worker.info().jobs == 2


def test_dropping_a_job_state_hands_its_memory_back(
    spec: JobSpec, monkeypatch: pytest.MonkeyPatch
) -> None:
    from graspbandit.workers.pool import worker as worker_module

    released: list[int] = []
    monkeypatch.setattr(worker_module, "release_freed_memory", lambda: released.append(1))
    w = SamplerWorker(cache_bytes=64 * 2**20, max_jobs=1)
    w.heap_kept = True  # as in an actor whose heap thresholds are fixed
    arms, counts = np.arange(4), np.full(4, 10)
    w.run([_work(spec, arms, counts, job_id="a")[0]])
    w.run([_work(spec, arms, counts, job_id="b")[0]])  # more than max_jobs: "a" is dropped
    assert released == [1]
    assert w.end_job("b") and released == [1, 1]
    assert not w.end_job("b") and released == [1, 1]  # nothing held, nothing to release
