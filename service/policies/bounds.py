"""Confidence intervals for the mean reward of an arm.

Two families, both computed from per-arm sufficient statistics (pulls ``n``,
mean, and ``m2`` = sum of squared deviations from the mean), each a
:class:`Bound` (a radius around the mean, vectorised and scalar):

* :class:`NormalBound` — the paper's ``mean ± z·σ̂/√n`` (z = 1.96). Valid
  only asymptotically, for one arm at one fixed time; with zero-inflated rewards
  and n = 2 it often has zero width (two zeros give σ̂ = 0).
* :class:`EmpiricalBernstein` — empirical-Bernstein intervals (Maurer & Pontil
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

All array arguments have shape (K,) or broadcast to it. A policy holds one
bound and refreshes every interval through it (``Policy.bound``), so its
one-arm and batch update paths cannot use different intervals; a new bound
implements :class:`Bound` (``radius`` and ``radius_one`` must agree to
rounding, which ``tests/service/test_policy_bounds.py`` checks for each bound).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import zeta

FloatArray = NDArray[np.float64]

__all__ = [
    "DEFAULT_EXPONENT",
    "DEFAULT_Z",
    "Bound",
    "EmpiricalBernstein",
    "NormalBound",
    "sample_variance",
]

DEFAULT_Z = 1.96
DEFAULT_EXPONENT = 1.1


def sample_variance(counts: ArrayLike, m2: ArrayLike) -> NDArray[np.float64]:
    """Unbiased sample variance ``m2 / (n - 1)``; 0 where ``n < 2``. Shape (K,)."""
    n = np.asarray(counts, dtype=np.float64)
    m2 = np.asarray(m2, dtype=np.float64)
    return np.where(n >= 2, m2 / np.maximum(n - 1.0, 1.0), 0.0)


class Bound:
    """A confidence radius around an arm's mean, from its pulls and sample variance.

    Subclasses implement :meth:`radius` (vectorised) and :meth:`radius_one`
    (the same formula on Python floats, for per-pull loops and the one-arm
    update); both give ``inf`` below two pulls. :meth:`intervals` clips
    ``mean ± radius`` to ``[0, reward_bound]``.
    """

    reward_bound: float

    def radius(self, counts: ArrayLike, variance: ArrayLike) -> FloatArray:
        """Radius per arm, shape (K,); ``inf`` where ``counts < 2``."""
        raise NotImplementedError

    def radius_one(self, count: float, variance: float) -> float:
        """Radius of one arm with ``count`` pulls of sample variance ``variance``."""
        raise NotImplementedError

    def intervals(
        self, counts: ArrayLike, means: ArrayLike, m2: ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """``(lower (K,), upper (K,))``: ``mean ± radius`` clipped to ``[0, b]``."""
        n = np.asarray(counts, dtype=np.float64)
        r = self.radius(n, sample_variance(n, m2))
        mu = np.asarray(means, dtype=np.float64)
        b = self.reward_bound
        return np.clip(mu - r, 0.0, b), np.clip(mu + r, 0.0, b)

    def interval_one(self, count: int, mean: float, m2: float) -> tuple[float, float]:
        """Scalar :meth:`intervals` of one arm (no numpy overhead)."""
        var = m2 / (count - 1) if count >= 2 else 0.0
        r = self.radius_one(count, var)
        b = self.reward_bound
        return min(max(mean - r, 0.0), b), min(max(mean + r, 0.0), b)


class NormalBound(Bound):
    """The paper's radius ``z·σ̂/√n`` (σ̂ with ddof = 1).

    Valid only asymptotically, for one arm at one fixed time; with
    zero-inflated rewards and n = 2 it often has zero width (two zeros give
    σ̂ = 0). Fewer than two pulls give the trivial interval ``[0, b]``.

    Parameters
    ----------
    reward_bound : float
    z : float, default=1.96
        Normal quantile.
    """

    def __init__(self, reward_bound: float, z: float = DEFAULT_Z) -> None:
        self.reward_bound = float(reward_bound)
        self.z = float(z)

    def radius(self, counts: ArrayLike, variance: ArrayLike) -> FloatArray:
        n = np.asarray(counts, dtype=np.float64)
        r = self.z * np.sqrt(np.asarray(variance, dtype=np.float64) / np.maximum(n, 1.0))
        return np.where(n >= 2, r, np.inf)

    def radius_one(self, count: float, variance: float) -> float:
        if count < 2:
            return math.inf
        return self.z * math.sqrt(variance / count)


class EmpiricalBernstein(Bound):
    """The anytime empirical-Bernstein radius for one job, with its constant precomputed.

    With probability ≥ ``1 - delta`` every arm's interval holds at every time
    (module docstring).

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
