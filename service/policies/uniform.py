"""``uniform``: the paper's Monte-Carlo baseline."""

from __future__ import annotations

from typing import Any

import numpy as np

from graspbandit.service.policies.base import IntArray, Policy, register

__all__ = ["Uniform"]


@register
class Uniform(Policy):
    """Spread pulls evenly over all arms (lowest virtual count first, random ties).

    Recommendation: highest empirical mean (``recommend="mean"``). Its intervals
    are the anytime empirical-Bernstein ones, so it supports the confidence
    target and reports honest intervals, but it never leaves an arm out.

    Parameters
    ----------
    num_arms, reward_bound, **kwargs
        See :class:`~graspbandit.service.policies.base.Policy`.
    """

    name = "uniform"
    default_recommend = "mean"  # even pulls over the active set: the shrunk order
    in_flight_share = None  # spreads by construction

    def __init__(self, num_arms: int, reward_bound: float, **kwargs: Any) -> None:
        super().__init__(num_arms, reward_bound, **kwargs)
        self._all = np.arange(self.num_arms, dtype=np.int64)

    def _select(self, max_pulls: int) -> tuple[IntArray, IntArray]:
        arms = self._all if self.available_.all() else self._pullable()
        return self._spread(arms, max_pulls)
