"""Recommendation rules: how a policy names an arm at an arbitrary moment (docs/policies.md)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from graspbandit.service.policies.shrinkage import shrunk_scores
from graspbandit.workers.errors import ValidationError

__all__ = ["RECOMMENDATION_RULES", "rule_scores"]

RECOMMENDATION_RULES = ("mean", "lcb", "most_pulled", "shrunk")
"""How an arm is named at an arbitrary moment (see ``docs/policies.md``):

``mean``         highest empirical mean among active arms that have been pulled;
``lcb``          highest lower confidence bound among active arms;
``most_pulled``  most completed pulls among active arms (ties: higher mean);
``shrunk``       highest empirical-Bayes score among active pulled arms: the
                 mean shrunk towards the pooled mean, ``(n μ̂ + n0 μ̄) / (n + n0)``,
                 less one posterior sd (:func:`~.shrinkage.shrunk_scores`), so one
                 lucky pull does not outrank a well-supported better arm.
"""


def rule_scores(
    rule: str,
    pulls: NDArray[np.int64],
    means: NDArray[np.float64],
    m2: NDArray[np.float64],
    lower: NDArray[np.float64],
    reward_bound: float,
) -> NDArray[np.float64]:
    """Every arm's score under ``rule``, shape (K,) (before masking inactive arms); arms
    never pulled score -1 under ``mean`` and ``shrunk`` (below any reward)."""
    if rule == "mean":
        return np.where(pulls > 0, means, -1.0)
    if rule == "lcb":
        return lower.copy()
    if rule == "most_pulled":
        return pulls + 0.5 * means / reward_bound
    if rule == "shrunk":
        return shrunk_scores(pulls, means, m2, reward_bound)
    raise ValidationError("recommend", f"unknown rule {rule!r}")
