"""Reward models with known answers: synthetic zero-inflated arms and replayed tables.

Both implement the :class:`~graspbandit.service.sampling.Evaluator` interface
(``num_arms``, ``reward_bound``, ``pull(arms, counts, rng)``) and expose the
exact expected reward of every arm as ``means``, so tests and the benchmark
know the best arm and the simple regret exactly.

* :class:`ZeroInflatedArms` — a grasp fails (quality 0) with probability
  ``1 - p_i`` and otherwise succeeds with a quality ``b · Beta`` of mean
  ``q_i``: ``E[Q_i] = p_i q_i`` exactly. The shape of Ferrari–Canny rewards
  under shape uncertainty, with a chosen answer.
* :class:`RewardTable` — bootstrap replay of stored samples (one row per arm):
  a pull draws one stored sample of the arm uniformly with replacement, so the
  row mean *is* the arm's expected reward.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspbandit.workers.errors import ValidationError

__all__ = ["RewardTable", "ZeroInflatedArms"]


def _check_request(
    arms: ArrayLike, counts: ArrayLike, num_arms: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    a = np.asarray(arms, dtype=np.int64).ravel()
    c = np.asarray(counts, dtype=np.int64).ravel()
    if a.shape != c.shape:
        raise ValidationError("counts", "must have one count per arm")
    if a.size and (a.min() < 0 or a.max() >= num_arms):
        raise ValidationError("arms", f"arm indices must lie in [0, {num_arms})")
    if c.size and c.min() < 0:
        raise ValidationError("counts", "must be non-negative")
    return a, c


@dataclass(frozen=True)
class ZeroInflatedArms:
    """Synthetic arms: reward 0 w.p. ``1 - success[i]``, else ``b · Beta`` with mean ``quality[i]``.

    Attributes
    ----------
    success : ndarray of shape (K,)
        Probability that a pull succeeds, in [0, 1].
    quality : ndarray of shape (K,)
        Mean reward of a successful pull, in (0, b).
    reward_bound : float
        ``b``; successful rewards are ``b · Beta(κ q/b, κ (1 - q/b))``.
    concentration : float
        κ of the Beta distribution (larger: less spread).
    """

    success: NDArray[np.float64]
    quality: NDArray[np.float64]
    reward_bound: float = float(np.sqrt(1.25))
    concentration: float = 8.0
    _alpha: NDArray[np.float64] = field(init=False, repr=False)
    _beta: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        p = np.asarray(self.success, dtype=np.float64).ravel()
        q = np.asarray(self.quality, dtype=np.float64).ravel()
        if p.shape != q.shape or p.size == 0:
            raise ValidationError("quality", "needs one success probability per arm")
        if np.any((p < 0) | (p > 1)):
            raise ValidationError("success", "probabilities must lie in [0, 1]")
        if np.any((q <= 0) | (q >= self.reward_bound)):
            raise ValidationError("quality", f"must lie in (0, {self.reward_bound})")
        frac = q / self.reward_bound
        object.__setattr__(self, "success", p)
        object.__setattr__(self, "quality", q)
        object.__setattr__(self, "_alpha", self.concentration * frac)
        object.__setattr__(self, "_beta", self.concentration * (1.0 - frac))

    @classmethod
    def random(
        cls,
        num_arms: int,
        rng: np.random.Generator,
        *,
        best_gap: float = 0.2,
        reward_bound: float = float(np.sqrt(1.25)),
        concentration: float = 8.0,
    ) -> ZeroInflatedArms:
        """A random instance shaped like grasp qualities, with one clearly best arm.

        Success probabilities ``~ Beta(0.6, 1.4)`` (most grasps usually fail),
        success qualities ``~ U(0.05, 0.3)``; the best arm sits at a random
        index with ``E[Q]`` exactly ``1 + best_gap`` times the runner-up's.
        """
        p = rng.beta(0.6, 1.4, num_arms)
        q = rng.uniform(0.05, 0.3, num_arms)
        best = int(rng.integers(num_arms))
        others = np.delete(np.arange(num_arms), best)
        target = (1.0 + best_gap) * float((p * q)[others].max()) if others.size else 0.1
        if target <= q[best]:
            p[best] = target / q[best]
        else:
            p[best], q[best] = 1.0, target
        return cls(p, q, reward_bound, concentration)

    @property
    def num_arms(self) -> int:
        return int(self.success.size)

    @property
    def means(self) -> NDArray[np.float64]:
        """Exact ``E[Q_i] = success_i · quality_i``, shape (K,)."""
        return self.success * self.quality

    def pull(
        self, arms: ArrayLike, counts: ArrayLike, rng: np.random.Generator
    ) -> list[NDArray[np.float64]]:
        """``counts[i]`` independent rewards of ``arms[i]``; list of arrays (counts[i],)."""
        a, c = _check_request(arms, counts, self.num_arms)
        owner = np.repeat(a, c)
        ok = rng.random(owner.size) < self.success[owner]
        q = self.reward_bound * rng.beta(self._alpha[owner], self._beta[owner])
        flat = np.where(ok, q, 0.0)
        return np.split(flat, np.cumsum(c)[:-1]) if a.size else []


class RewardTable:
    """Bootstrap replay of stored rewards: pull = one stored sample, with replacement.

    Parameters
    ----------
    samples : array_like of shape (K, S)
        Stored rewards of each arm (float32 is kept as is; rewards are
        returned as float64).
    reward_bound : float
    meta : dict, optional
        Provenance (object, seeds, ...).
    """

    def __init__(
        self, samples: ArrayLike, reward_bound: float, meta: dict[str, Any] | None = None
    ) -> None:
        arr = np.asarray(samples)
        if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
            raise ValidationError("samples", f"must have shape (arms, samples), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValidationError("samples", "must be finite")
        self.samples = arr
        self._reward_bound = float(reward_bound)
        self.meta = dict(meta or {})
        self.means: NDArray[np.float64] = arr.mean(axis=1, dtype=np.float64)

    @classmethod
    def load(cls, path: str | Path) -> RewardTable:
        """Read a table written by ``bench/make_reward_tables.py``."""
        with np.load(Path(path)) as data:
            meta = json.loads(str(data["meta"])) if "meta" in data else {}
            return cls(data["samples"], float(data["reward_bound"]), meta)

    @property
    def num_arms(self) -> int:
        return int(self.samples.shape[0])

    @property
    def reward_bound(self) -> float:
        return self._reward_bound

    def pull(
        self, arms: ArrayLike, counts: ArrayLike, rng: np.random.Generator
    ) -> list[NDArray[np.float64]]:
        """``counts[i]`` rewards of ``arms[i]`` drawn from its row with replacement."""
        a, c = _check_request(arms, counts, self.num_arms)
        owner = np.repeat(a, c)
        cols = rng.integers(self.samples.shape[1], size=owner.size)
        flat = self.samples[owner, cols].astype(np.float64)
        return np.split(flat, np.cumsum(c)[:-1]) if a.size else []
