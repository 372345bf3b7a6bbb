"""The batch-size table's arithmetic (bench/policies_batch.py): when P(ε-good) first holds
to the end, and the two checks a batched cell is held to."""

from __future__ import annotations

import math

import numpy as np
from policies_batch import samples_needed, verdict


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


def test_the_strict_and_the_lag_checks() -> None:
    # Within 1.5x of one pull at a time: both pass.
    assert verdict(10_000, 14_000, 1024)[1:] == (True, True)
    # One batch over 1.5x, within the in-flight window: only the lag check passes.
    text, strict, lag = verdict(10_422, 16_384, 4096)
    assert (strict, lag) == (False, True) and "over by the lag" in text
    # Halving's cell before #15's fix (2.36x at 4,096): both fail.
    text, strict, lag = verdict(10_422, 24_576, 4096)
    assert (strict, lag) == (False, False) and text.endswith("FAIL")
    # Batch-bound: the strict check allows 1.5 x 2B; the lag check 1.5 n_1 + 2B, less.
    assert verdict(1_904, 196_608, 65_536)[1:] == (True, False)
    assert verdict(1_904, 65_536, 65_536)[1:] == (True, True)
    # B = 1 has no ratio; neither does a row whose B = 1 run never got there.
    assert verdict(2_000, 2_000, 1) == ("", True, True)
    assert verdict(math.inf, 5_000, 256)[1:] == (True, True)
    assert verdict(2_000, math.inf, 256) == ("never", False, False)
