"""Per-arm reward statistics: pulls, means and m2, merged one batch at a time.

:class:`ArmStats` is the model of a policy (banditpylib's ``PseudoArm``, for K
arms at once): every policy keeps one, and both of its update paths (one arm,
or a batch of arms) merge through :func:`merge`, so they cannot disagree.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["WILSON_Z", "ArmStats", "aggregate", "force_closure", "merge", "wilson_interval"]

WILSON_Z = 1.959963984540054
"""Normal quantile of the 95 % Wilson score interval of P(force closure)."""

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


def merge(na: Any, ma: Any, m2a: Any, nb: Any, mb: Any, m2b: Any) -> tuple[Any, Any]:
    """Chan et al.'s pairwise merge of two samples' ``(pulls, mean, m2)``: ``(mean, m2)``.

    Works on Python numbers and on float arrays alike (the same correctly
    rounded operations in the same order), so the one-arm and the batch path
    give the same bits. Stable, and independent of the order in which batches
    arrive up to rounding.
    """
    n = na + nb
    d = mb - ma
    return ma + d * (nb / n), m2a + m2b + d * d * (na * nb / n)


class ArmStats:
    """Reward statistics of K arms, all arrays of shape (K,).

    Attributes
    ----------
    pulls : ndarray of int64
        Completed pulls.
    means : ndarray of float64
        Mean reward (0 before the first pull).
    m2 : ndarray of float64
        Sum of squared deviations from the mean.
    positives : ndarray of int64
        Pulls with reward (quality) ``Q > 0``: the grasp was in force closure.
    fc_pulls : ndarray of int64
        Pulls whose sign was counted in ``positives``: equal to ``pulls``,
        except after restoring a checkpoint from before the count existed,
        where it counts the pulls since (P(force closure) is unknown until then).
    """

    __slots__ = ("fc_pulls", "m2", "means", "positives", "pulls")

    def __init__(self, num_arms: int) -> None:
        self.pulls: IntArray = np.zeros(num_arms, dtype=np.int64)
        self.means: FloatArray = np.zeros(num_arms)
        self.m2: FloatArray = np.zeros(num_arms)
        self.positives: IntArray = np.zeros(num_arms, dtype=np.int64)
        self.fc_pulls: IntArray = np.zeros(num_arms, dtype=np.int64)

    def add(self, arm: int, rewards: FloatArray) -> None:
        """Merge the rewards (k,) of one arm, k ≥ 1 (the sequential hot path: scalar maths)."""
        k = rewards.size
        if k == 1:
            mb, m2b = float(rewards[0]), 0.0
        else:
            mb = float(rewards.sum() / k)
            m2b = float(np.square(rewards - mb).sum())
        na = int(self.pulls[arm])
        self.means[arm], self.m2[arm] = merge(
            na, float(self.means[arm]), float(self.m2[arm]), k, mb, m2b
        )
        self.pulls[arm] = na + k
        self.positives[arm] += int(np.count_nonzero(rewards > 0.0))
        self.fc_pulls[arm] += k

    def add_many(
        self, arms: IntArray, lengths: IntArray, flat: FloatArray
    ) -> tuple[IntArray, IntArray]:
        """Merge a batch: ``lengths[i]`` rewards of ``arms[i]``, concatenated in ``flat``.

        ``arms`` (A,) may repeat; every ``lengths[i] ≥ 1``. Returns the distinct
        arms updated and the pulls added to each, shapes (U,), (U,).
        """
        if np.unique(arms).size == arms.size:
            # The usual case (one entry per arm, as Policy.actions hands them out):
            # contiguous segments, no sort over the rewards.
            uniq = arms
            starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
            nb = lengths.astype(np.float64)
            mb = np.add.reduceat(flat, starts) / nb
            dev = flat - np.repeat(mb, lengths)
            m2b = np.add.reduceat(dev * dev, starts)
            pos = np.add.reduceat((flat > 0.0).astype(np.int64), starts)
        else:
            owner = np.repeat(arms, lengths)
            uniq, inv = np.unique(owner, return_inverse=True)
            nb = np.bincount(inv).astype(np.float64)
            mb = np.bincount(inv, weights=flat) / nb
            dev = flat - mb[inv]
            m2b = np.bincount(inv, weights=dev * dev)
            pos = np.bincount(inv, weights=(flat > 0.0).astype(np.float64)).astype(np.int64)
        na = self.pulls[uniq].astype(np.float64)
        self.means[uniq], self.m2[uniq] = merge(na, self.means[uniq], self.m2[uniq], nb, mb, m2b)
        added = nb.astype(np.int64)
        self.pulls[uniq] += added
        self.positives[uniq] += pos
        self.fc_pulls[uniq] += added
        return uniq, added


def wilson_interval(positives: int, n: int, z: float = WILSON_Z) -> tuple[float, float]:
    """The Wilson score interval of a binomial share ``positives / n`` (n ≥ 1)."""
    p = positives / n
    z2n = z * z / n
    center = (p + z2n / 2.0) / (1.0 + z2n)
    half = z / (1.0 + z2n) * math.sqrt(p * (1.0 - p) / n + z2n / (4.0 * n))
    lo = 0.0 if positives == 0 else max(0.0, center - half)  # exact at the ends
    hi = 1.0 if positives == n else min(1.0, center + half)
    return lo, hi


def force_closure(positives: int, fc_pulls: int) -> tuple[float | None, tuple[float, float] | None]:
    """``(p_force_closure, its 95 % Wilson interval)``; ``(None, None)`` with no counted pull."""
    if fc_pulls <= 0:
        return None, None
    return positives / fc_pulls, wilson_interval(positives, fc_pulls)


def aggregate(picks: IntArray) -> tuple[IntArray, IntArray]:
    """Distinct arms of a pull list and how often each occurs: ``(arms, counts)``."""
    if picks.size == 1:
        return picks.astype(np.int64), np.ones(1, dtype=np.int64)
    arms, counts = np.unique(picks, return_counts=True)
    return arms.astype(np.int64), counts.astype(np.int64)
