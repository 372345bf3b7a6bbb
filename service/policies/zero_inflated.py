"""A confidence sequence for zero-inflated rewards: P(Q > 0) times the positive part.

Grasp qualities are 0 in 58–85 % of pulls on the Fig. 8 objects. Write a
reward as ``X = Z·Y`` with ``Z = 1{X > 0}`` (``P(Z = 1) = p``) and ``Y`` the
positive part (``E[Y | Z = 1] = q``), so ``E[X] = p·q``. This CS keeps two
betting CSs per arm (:class:`~.betting.BettingCS`), each at ``δ/2``:

* one on the indicators ``Z`` (rewards in ``[0, 1]``), for ``p``;
* one on the positive rewards only, for ``q``: an arm's ``k``-th positive
  reward is independent of everything observed before it and has the law of
  ``Y``, whatever the sampling rule, so the CS indexed by the positive count
  is valid under adaptive sampling (optional skipping).

On the event that both hold (a union bound: probability ≥ 1 − δ, with the
same union over arms as the ``BettingCS`` it is built from, ``union``),
``p_lo·q_lo ≤ p·q ≤ p_hi·q_hi`` since all four are non-negative, so

    lower = p_lo · q_lo,    upper = min(b, p_hi · q_hi).

The interface is :class:`~.betting.BettingCS`'s (``add``, ``add_many``,
``lower_``, ``upper_``, ``state``), so a betting policy takes it with
``zero_inflated=True`` (``tc.BettingIntervals``).

Measured (docs/policies.md, "Zero rewards"): the variance of ``X`` is
``p·Var(Y) + q²·p(1 − p)``, exactly the sum of what the two CSs estimate, so the
product gains nothing on the variance term, and pays for the δ split and for
adding the two relative widths instead of combining them in quadrature; it is
wider than the plain betting CS at every n measured, so it is an option, off by
default.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspbandit.service.policies.betting import DEFAULT_GRID, BatchCS, BettingCS

__all__ = ["ZeroInflatedCS"]

FloatArray = NDArray[np.float64]


class ZeroInflatedCS(BatchCS):
    """``P(X > 0)`` and ``E[X | X > 0]`` CSs of K arms, combined (module docstring).

    Parameters
    ----------
    num_arms : int
    reward_bound : float
    delta : float
        Total failure probability; each of the two CSs gets ``delta / 2``.
    grid, bets, union
        As :class:`~.betting.BettingCS`.

    Attributes
    ----------
    lower_, upper_ : ndarray of shape (K,)
        Running intersection of the product intervals, in reward units.
    success, positive : BettingCS
        The CS on the indicators and the one on the positive rewards.
    """

    def __init__(
        self,
        num_arms: int,
        reward_bound: float,
        delta: float,
        grid: int = DEFAULT_GRID,
        bets: str = "hybrid",
        union: str = "lower",
    ) -> None:
        super().__init__(num_arms, reward_bound, delta)
        K = self.num_arms
        self.success = BettingCS(K, 1.0, delta / 2, grid, bets=bets, union=union)
        self.positive = BettingCS(K, reward_bound, delta / 2, grid, bets=bets, union=union)
        self.lower_ = np.zeros(K)
        self.upper_ = np.full(K, self.reward_bound)

    def add_many(self, arms: ArrayLike, lengths: ArrayLike, flat: ArrayLike) -> None:
        """A batch: ``flat`` holds ``lengths[i]`` rewards of ``arms[i]`` in turn."""
        arms, lengths, flat = self._batch(arms, lengths, flat)
        if flat.size == 0:
            return
        owner = np.repeat(arms, lengths)
        pos = flat > 0
        self.success.add_many(owner, np.ones(owner.size, dtype=np.int64), pos.astype(np.float64))
        if pos.any():
            self.positive.add_many(owner[pos], np.ones(int(pos.sum()), dtype=np.int64), flat[pos])
        self._combine(np.unique(owner))

    def _combine(self, arms: NDArray[np.int64]) -> None:
        lo = self.success.lower_[arms] * self.positive.lower_[arms]
        hi = np.minimum(self.success.upper_[arms] * self.positive.upper_[arms], self.reward_bound)
        self.lower_[arms] = np.maximum(self.lower_[arms], lo)
        self.upper_[arms] = np.minimum(self.upper_[arms], hi)

    def intervals(self, arms: NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
        """``(lower, upper)`` of ``arms``, copies."""
        return self.lower_[arms].copy(), self.upper_[arms].copy()

    def state(self) -> dict[str, Any]:
        """JSON-serialisable, exact."""
        return {
            "success": self.success.state(),
            "positive": self.positive.state(),
            "lower": self.lower_.tolist(),
            "upper": self.upper_.tolist(),
        }

    def load_state(self, st: dict[str, Any]) -> None:
        """Inverse of :meth:`state`."""
        self.success.load_state(st["success"])
        self.positive.load_state(st["positive"])
        self.lower_ = np.asarray(st["lower"], dtype=np.float64)
        self.upper_ = np.asarray(st["upper"], dtype=np.float64)
