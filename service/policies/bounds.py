"""Confidence intervals for the mean reward of an arm.

Two families, both computed from per-arm sufficient statistics (count ``n``,
mean, and ``m2`` = sum of squared deviations from the mean):

* :func:`normal_intervals` — the paper's ``mean ± z·σ̂/√n`` (z = 1.96). Valid
  only asymptotically, for one arm at one fixed time; with zero-inflated rewards
  and n = 2 it often has zero width (two zeros give σ̂ = 0).
* :func:`anytime_intervals` — empirical-Bernstein intervals (Maurer & Pontil
  2009, Thm 4) with a union bound over arms and sample counts, so that with
  probability at least ``1 - delta`` *every* arm's interval contains its mean
  *at every time*, whatever the sampling rule and stopping time. For rewards in
  ``[0, b]`` and ``n ≥ 2`` samples with unbiased sample variance ``V``::

      radius = sqrt(2 V L / n) + 7 b L / (3 (n - 1)),
      L      = log(4 K ζ(s) (n - 1)^s / delta)

  Maurer–Pontil gives each side at level ``δ'`` with ``log(2/δ')``; each arm and
  count gets ``δ' = delta / (2 K ζ(s) (n-1)^s)`` per side, and
  ``Σ_{n≥2} (n-1)^-s = ζ(s)``, so the total failure probability is at most
  ``delta``. ``s > 1`` (default 1.1) trades early width against late width.
  Fewer than two samples give the trivial interval ``[0, b]``.

All functions are vectorised over arms: every array argument has shape (K,) or
broadcasts to it.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import zeta

__all__ = [
    "DEFAULT_EXPONENT",
    "DEFAULT_Z",
    "EmpiricalBernstein",
    "anytime_intervals",
    "anytime_log_term",
    "empirical_bernstein_radius",
    "normal_intervals",
    "sample_variance",
]

DEFAULT_Z = 1.96
DEFAULT_EXPONENT = 1.1


def sample_variance(counts: ArrayLike, m2: ArrayLike) -> NDArray[np.float64]:
    """Unbiased sample variance ``m2 / (n - 1)``; 0 where ``n < 2``. Shape (K,)."""
    n = np.asarray(counts, dtype=np.float64)
    m2 = np.asarray(m2, dtype=np.float64)
    return np.where(n >= 2, m2 / np.maximum(n - 1.0, 1.0), 0.0)


def normal_intervals(
    counts: ArrayLike, means: ArrayLike, m2: ArrayLike, reward_bound: float, z: float = DEFAULT_Z
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The paper's intervals ``mean ± z·σ̂/√n`` (σ̂ with ddof = 1), clipped to ``[0, b]``.

    Arms with fewer than two samples get ``[0, b]``.

    Returns
    -------
    lower, upper : ndarray of shape (K,)
    """
    n = np.asarray(counts, dtype=np.float64)
    mu = np.asarray(means, dtype=np.float64)
    radius = z * np.sqrt(sample_variance(n, m2) / np.maximum(n, 1.0))
    enough = n >= 2
    lower = np.where(enough, np.maximum(mu - radius, 0.0), 0.0)
    upper = np.where(enough, np.minimum(mu + radius, reward_bound), reward_bound)
    return lower, upper


def anytime_log_term(
    counts: ArrayLike, num_arms: int, delta: float, exponent: float = DEFAULT_EXPONENT
) -> NDArray[np.float64]:
    """``L = log(4 K ζ(s) (n-1)^s / delta)`` for ``n ≥ 2`` (``n < 2`` is treated as 2)."""
    if not 0.0 < delta < 1.0:
        raise ValueError(f"delta must lie in (0, 1), got {delta}")
    if not exponent > 1.0:
        raise ValueError(f"exponent must exceed 1, got {exponent}")
    const = math.log(4.0 * num_arms * float(zeta(exponent)) / delta)
    n = np.maximum(np.asarray(counts, dtype=np.float64), 2.0)
    return const + exponent * np.log(n - 1.0)


def empirical_bernstein_radius(
    counts: ArrayLike, variance: ArrayLike, reward_bound: float, log_term: ArrayLike
) -> NDArray[np.float64]:
    """Maurer–Pontil radius ``sqrt(2 V L / n) + 7 b L / (3 (n-1))``; ``inf`` where ``n < 2``."""
    n = np.asarray(counts, dtype=np.float64)
    L = np.asarray(log_term, dtype=np.float64)
    v = np.asarray(variance, dtype=np.float64)
    safe = np.maximum(n, 2.0)
    radius = np.sqrt(2.0 * v * L / safe) + 7.0 * reward_bound * L / (3.0 * (safe - 1.0))
    return np.where(n >= 2, radius, np.inf)


def anytime_intervals(
    counts: ArrayLike,
    means: ArrayLike,
    m2: ArrayLike,
    reward_bound: float,
    num_arms: int,
    delta: float,
    exponent: float = DEFAULT_EXPONENT,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Empirical-Bernstein intervals valid simultaneously over ``num_arms`` arms and all times.

    Parameters
    ----------
    counts, means, m2 : array_like of shape (K,)
        Per-arm sample count, mean and sum of squared deviations.
    reward_bound : float
        ``b``: every reward lies in ``[0, b]``.
    num_arms : int
        Arms covered by the union bound (the job's K, even if fewer are passed).
    delta : float
        Total failure probability, in (0, 1).
    exponent : float
        ``s > 1`` of the union over sample counts.

    Returns
    -------
    lower, upper : ndarray of shape (K,)
        Clipped to ``[0, b]``.
    """
    n = np.asarray(counts, dtype=np.float64)
    mu = np.asarray(means, dtype=np.float64)
    radius = empirical_bernstein_radius(
        n, sample_variance(n, m2), reward_bound, anytime_log_term(n, num_arms, delta, exponent)
    )
    lower = np.clip(mu - radius, 0.0, reward_bound)
    upper = np.clip(mu + radius, 0.0, reward_bound)
    return lower, upper


class EmpiricalBernstein:
    """The anytime empirical-Bernstein radius for one job, with its constant precomputed.

    ``radius`` is vectorised; ``radius_one`` is the same formula in scalar
    ``math`` for the per-pull loops of batch selection (no numpy overhead).

    Parameters
    ----------
    num_arms : int
    reward_bound : float
    delta : float
    exponent : float
    """

    def __init__(
        self, num_arms: int, reward_bound: float, delta: float, exponent: float = DEFAULT_EXPONENT
    ) -> None:
        if not 0.0 < delta < 1.0:
            raise ValueError(f"delta must lie in (0, 1), got {delta}")
        if not exponent > 1.0:
            raise ValueError(f"exponent must exceed 1, got {exponent}")
        self.num_arms = int(num_arms)
        self.reward_bound = float(reward_bound)
        self.delta = float(delta)
        self.exponent = float(exponent)
        self.const = math.log(4.0 * num_arms * float(zeta(exponent)) / delta)

    def radius(self, counts: ArrayLike, variance: ArrayLike) -> NDArray[np.float64]:
        """Radius per arm from sample counts and sample variances; ``inf`` where ``n < 2``.

        ``counts`` may exceed the samples behind ``variance`` (pulls in flight
        counted as if they had come back with the same variance).
        """
        n = np.asarray(counts, dtype=np.float64)
        safe = np.maximum(n, 2.0)
        L = self.const + self.exponent * np.log(safe - 1.0)
        var = np.asarray(variance, dtype=np.float64)
        r = np.sqrt(2.0 * var * L / safe) + 7.0 * self.reward_bound * L / (3.0 * (safe - 1.0))
        return np.where(n >= 2, r, np.inf)

    def radius_one(self, count: float, variance: float) -> float:
        """Radius of one arm with ``count`` samples of sample variance ``variance``."""
        if count < 2:
            return math.inf
        L = self.const + self.exponent * math.log(count - 1.0)
        return math.sqrt(2.0 * variance * L / count) + 7.0 * self.reward_bound * L / (
            3.0 * (count - 1.0)
        )
