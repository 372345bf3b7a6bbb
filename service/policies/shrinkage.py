"""The ``shrunk`` recommendation rule: an empirical-Bayes score per arm (issue #15)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["SHRINK_WEIGHT_RANGE", "shrunk_scores"]

SHRINK_WEIGHT_RANGE = (1.0, 1000.0)
"""Bounds of the prior weight ``n0`` (pseudo-pulls) of the ``shrunk`` rule."""


def shrunk_scores(
    pulls: NDArray[np.int64],
    means: NDArray[np.float64],
    m2: NDArray[np.float64],
    reward_bound: float,
) -> NDArray[np.float64]:
    """The ``shrunk`` rule's score, shape (K,); arms never pulled get -1.

    An empirical-Bayes normal model of the arms' true means: each pulled
    arm's mean is pulled towards the pooled mean ``μ̄`` of all rewards with
    a prior weight ``n0 = σ² / τ²`` pseudo-pulls, and the score is that
    shrunk mean less one posterior standard deviation
    ``sqrt(σ² / (n + n0))``. ``σ²`` is the pooled within-arm variance,
    ``τ²`` the DerSimonian–Laird (pull-weighted, so one lucky pull barely
    moves it) between-arm variance, ``n0`` clipped to
    :data:`SHRINK_WEIGHT_RANGE`. An arm with many pulls keeps its own
    mean; one with a single lucky pull scores near ``μ̄``.
    """

    n = pulls.astype(np.float64)
    seen = n > 0
    out = np.full(pulls.size, -1.0)
    if not seen.any():
        return out
    ns, mu = n[seen], means[seen]
    total = float(ns.sum())
    pooled = float((ns * mu).sum() / total)
    dof = float((ns - 1.0).sum())
    sigma2 = float(m2[seen].sum() / dof) if dof > 0 else reward_bound**2 / 4
    lo, hi = SHRINK_WEIGHT_RANGE
    n0 = lo
    spread = total - float((ns * ns).sum()) / total
    if ns.size > 1 and sigma2 > 0 and spread > 0:
        q = float((ns * (mu - pooled) ** 2).sum())
        tau2 = (q - (ns.size - 1) * sigma2) / spread
        n0 = min(max(sigma2 / max(tau2, sigma2 / hi), lo), hi)
    out[seen] = (ns * mu + n0 * pooled) / (ns + n0) - np.sqrt(max(sigma2, 0.0) / (ns + n0))
    return out
