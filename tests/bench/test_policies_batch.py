"""The batch-size table's arithmetic (bench/policies_batch.py): when P(ε-good) first holds
to the end, and the two checks a batched cell is held to."""

from __future__ import annotations

import math

import numpy as np
from bench_policies import Config
from policies_batch import InFlightRun, allowed, boundaries, samples_needed, verdict

from graspbandit.service.rewards import RewardTable


def _result(good: np.ndarray, done: np.ndarray) -> dict:
    """Runs x checks: arm 0 (the best, E[Q] 1) where ``good``, else arm 1 (E[Q] 0.5)."""
    recs = np.where(good, 0, 1)[:, :, None].repeat(4, axis=2)
    return {"recs": recs, "done": done}


def test_samples_needed_is_the_first_point_from_which_the_share_holds_to_the_end() -> None:
    mu = np.array([1.0, 0.5])
    runs = 20
    # The share of good runs per check: 0.5, 0.95, 0.9 (a dip), 0.95, 1.0.
    share = [10, 19, 18, 19, 20]
    good = np.array([[r < s for s in share] for r in range(runs)])
    done = np.tile(np.array([100, 200, 300, 400, 500]), (runs, 1))
    done[3, 3] = 430  # a batch overshooting its grid point: the most any run had counts
    assert samples_needed(_result(good, done), mu, 0.01, 0) == 430.0
    good[:, -1] = False
    assert math.isinf(samples_needed(_result(good, done), mu, 0.01, 0))


def test_the_check_allows_1_5_times_batch_1_up_to_the_next_batch_boundary() -> None:
    assert allowed(10_000, 1024) == 15_360  # 15,000 is not a boundary: the next one
    assert allowed(2_675, 1024) == 4_096
    assert allowed(1_904, 1024) == 3_072  # batch-bound: 1.5 x 2B, itself a boundary
    assert verdict(10_000, 14_000, 1024) == ("1.40×", True)
    # One grid step over 1.5x, at the first boundary past it: passes.
    assert verdict(10_422, 16_384, 4096)[1]
    # Halving's cell before #15's fix (2.36x at 4,096) and the default's before its batch
    # draws (5.38x at 1,024): fail.
    assert verdict(10_422, 24_576, 4096) == ("2.36× FAIL", False)
    assert verdict(1_904, 10_240, 1024) == ("5.38× batch-bound FAIL", False)
    # B = 1 has no ratio; neither does a row whose B = 1 run never got there.
    assert verdict(2_000, 2_000, 1) == ("", True)
    assert verdict(math.inf, 5_000, 256) == ("— (batch 1 never)", True)
    assert verdict(2_000, math.inf, 256) == ("never", False)


def test_long_job_batches_grow_as_the_service_sends_them() -> None:
    """B > 1,024 (long Ray jobs): 1,024-pull batches first, then each at most 0.25 x the
    samples completed, up to B; the check's boundaries are that schedule's."""
    pts = boundaries(65_536, 0.25, 130_000)
    assert pts[:6] == [1024, 2048, 3072, 4096, 5120, 6144]  # two 1,024s out, then 0.25 x
    assert pts[6] - pts[5] == 1280 and pts[-1] >= 130_000
    steps = np.diff([0, *pts])
    assert steps.max() <= 65_536 and np.all(np.diff(steps) >= 0)
    # Fixed batches (growth 0, and the plans' 1,024 and the local 256 at any growth).
    assert boundaries(4096, 0.0, 10_000) == [4096, 8192, 12_288]
    assert boundaries(1024, 0.25, 3000) == boundaries(1024, 0.0, 3000) == [1024, 2048, 3072]
    # The default's 1 %-cell on measuring_cup: 1.5 x 80,143 = 120,215, up to the growth
    # schedule's next boundary (124,961), not three 65,536-pull batches (196,608).
    assert allowed(80_143, 65_536, 0.25) == 124_961
    assert allowed(80_143, 65_536, 0.0) == 196_608
    # batch-bound is judged by the first batch sent, 1,024 here.
    assert verdict(5_914, 8_960, 4096, 0.25) == ("1.52×", True)
    assert verdict(5_914, 16_384, 4096, 0.0) == ("2.77× batch-bound FAIL", False)

    # A policy that always fills its batches completes them at exactly those boundaries.
    rng = np.random.default_rng(3)
    table = RewardTable(rng.random((50, 200)), 1.0)
    run = InFlightRun(Config("uniform", "uniform"), table, np.random.SeedSequence(1), 16_384, 0.25)
    seen = []
    while run.t < 100_000:
        run.advance(run.t + 1)
        seen.append(run.t)
    assert seen == boundaries(16_384, 0.25, 100_000)
