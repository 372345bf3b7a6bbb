"""How a batch is cut into pieces, and that a batch's rewards depend on nothing else."""

from __future__ import annotations

import numpy as np
import pytest

from graspbandit.workers.errors import ValidationError
from graspbandit.workers.pool import JobSpec, PieceSampler, plan_pieces, sample_batch
from graspbandit.workers.pool.pieces import piece_seed, piece_seed_key, seed_from_key

SEED = np.random.SeedSequence(7, spawn_key=(1, 3))


def test_pieces_cover_every_requested_sample_once() -> None:
    rng = np.random.default_rng(0)
    arms = rng.permutation(40)[:25]
    counts = rng.integers(0, 900, arms.size)
    pieces = plan_pieces(arms, counts, block_arms=4, piece_samples=1000)
    got = np.zeros(arms.size, dtype=np.int64)
    for p in pieces:
        assert np.all(arms[p.entries] // 4 == p.block)
        assert np.all(p.counts >= 1)
        got[p.entries] += p.counts
    np.testing.assert_array_equal(got, counts)


def test_parts_of_a_block_are_balanced_and_bounded() -> None:
    arms = np.array([8, 9, 10, 11])
    counts = np.array([5000, 7, 3001, 1])
    pieces = plan_pieces(arms, counts, block_arms=4, piece_samples=1000)
    sizes = [p.samples for p in pieces]
    assert len(pieces) == 9  # ceil(8009 / 1000)
    assert max(sizes) - min(sizes) <= 2
    assert max(sizes) <= 1000 + arms.size
    assert [p.part for p in pieces] == list(range(9))


def test_plan_is_ordered_by_block_and_part() -> None:
    pieces = plan_pieces([13, 0, 5, 1], [10, 20, 30, 40], block_arms=4, piece_samples=25)
    keys = [(p.block, p.part) for p in pieces]
    assert keys == sorted(keys)
    assert {p.block for p in pieces} == {0, 1, 3}


def test_a_block_that_fits_is_one_piece_of_its_nonzero_entries_in_batch_order() -> None:
    # The rewards of a batch depend on its pieces (each has its own seed), so the
    # one-part shortcut must cut exactly what the general split does for n = 1.
    arms = np.array([7, 1, 5, 0, 6, 3, 9])
    counts = np.array([4, 0, 2, 9, 1, 3, 5])
    pieces = plan_pieces(arms, counts, block_arms=4, piece_samples=20)
    assert [(p.block, p.part) for p in pieces] == [(0, 0), (1, 0), (2, 0)]
    assert [p.entries.tolist() for p in pieces] == [[3, 5], [0, 2, 4], [6]]
    assert [p.counts.tolist() for p in pieces] == [[9, 3], [4, 2, 1], [5]]
    # One sample more than fits: the general split, two parts of the block.
    two = plan_pieces([0, 1], [11, 10], block_arms=4, piece_samples=20)
    assert [(p.part, p.counts.tolist()) for p in two] == [(0, [6, 5]), (1, [5, 5])]


def test_empty_and_zero_count_batches_have_no_pieces() -> None:
    assert plan_pieces([], [], block_arms=2, piece_samples=10) == []
    assert plan_pieces([3, 4], [0, 0], block_arms=2, piece_samples=10) == []


def test_bad_batches_are_rejected() -> None:
    with pytest.raises(ValidationError):
        plan_pieces([1, 2], [3], block_arms=2, piece_samples=10)
    with pytest.raises(ValidationError):
        plan_pieces([1], [-1], block_arms=2, piece_samples=10)


def test_piece_seeds_are_distinct_children_of_the_batch_seed() -> None:
    a, b = piece_seed(SEED, 0, 1), piece_seed(SEED, 1, 0)
    assert a.spawn_key == (1, 3, 0, 1)
    assert a.entropy == SEED.entropy
    assert not np.array_equal(a.generate_state(4), b.generate_state(4))


@pytest.mark.parametrize(
    "seed",
    [
        SEED,
        np.random.SeedSequence(2**100 + 5),
        np.random.SeedSequence([3, 1, 4], spawn_key=(9,), pool_size=8),
    ],
)
def test_the_shipped_seed_key_rebuilds_the_piece_seed(seed: np.random.SeedSequence) -> None:
    # The driver ships plain keys; the actor's generator must be the one the
    # module docstring defines: SeedSequence(entropy, spawn_key=(*key, b, j)).
    key = piece_seed_key(seed, 2, 5)
    want = np.random.SeedSequence(
        seed.entropy, spawn_key=(*seed.spawn_key, 2, 5), pool_size=seed.pool_size
    )
    for got in (seed_from_key(key), piece_seed(seed, 2, 5)):
        np.testing.assert_array_equal(got.generate_state(8), want.generate_state(8))
        assert got.spawn_key == want.spawn_key


def test_rewards_do_not_depend_on_what_is_cached(spec: JobSpec) -> None:
    arms = np.array([0, 5, 6, 17, 30])
    counts = np.array([300, 5000, 20, 700, 1])
    cold = spec.evaluator()
    warm = spec.evaluator()
    warm.prepare(np.arange(spec.num_arms))  # every line cached: different padding and rows
    a = sample_batch(cold, arms, counts, SEED, block_arms=4, piece_samples=4096)
    b = sample_batch(warm, arms, counts, SEED, block_arms=4, piece_samples=4096)
    for x, y, c in zip(a, b, counts, strict=True):
        assert x.shape == (c,)
        np.testing.assert_array_equal(x, y)


def test_piece_sampler_matches_sample_batch(spec: JobSpec) -> None:
    arms, counts = np.array([2, 3]), np.array([10, 4000])
    want = sample_batch(spec.evaluator(), arms, counts, SEED, block_arms=4, piece_samples=4096)
    got = PieceSampler(spec).pull_now(arms, counts, SEED)
    assert PieceSampler(spec).num_arms == spec.num_arms
    for x, y in zip(got, want, strict=True):
        np.testing.assert_array_equal(x, y)
