"""The batch-size table's arithmetic (bench/policies_batch.py): when P(ε-good) first holds
to the end, and the two checks a batched cell is held to."""

from __future__ import annotations

import math

import numpy as np
from policies_batch import allowed, samples_needed, verdict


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
