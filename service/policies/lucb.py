"""``lucb``: LUCB-style sampling with valid anytime bounds (fixed confidence)."""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from graspbandit.service.policies.base import FloatArray, IntArray, Policy, check_int, register
from graspbandit.service.policies.stats import aggregate

__all__ = ["LUCB"]


@register
class LUCB(Policy):
    """LUCB on the anytime empirical-Bernstein intervals (Kalyanakrishnan et al. 2012).

    After ``n_init`` pulls per arm, each pull goes to one of two arms: the
    leader ``h`` (highest mean) and the challenger ``l`` (highest upper bound
    among the other active arms) — whichever has the wider interval (the
    UGapE choice, which lets one batch hold many pulls). For batches and pulls
    in flight, intervals are recomputed as if pending pulls had returned with
    the same variance, so a batch spreads over successive challengers. Arms
    whose upper bound falls below the best lower bound leave the active set.
    Stops on the confidence target or when one arm is left; built for
    fixed-confidence identification, not for fast anytime answers.

    Recommendation: ``shrunk`` (the base default since #15: its pulls are uneven, and one
    lucky pull of a challenger must not outrank the leader).

    Parameters
    ----------
    n_init : int
        Pulls per arm before the leader/challenger rule (default 2: the
        empirical-Bernstein interval needs two samples).
    **kwargs
        See :class:`~graspbandit.service.policies.base.Policy`.
    """

    name = "lucb"

    def __init__(
        self, num_arms: int, reward_bound: float, *, n_init: int = 2, **kwargs: Any
    ) -> None:
        super().__init__(num_arms, reward_bound, **kwargs)
        self.n_init = check_int(n_init, "policy.n_init", 1)

    def _after_update(self, arms: IntArray) -> None:
        self._eliminate_dominated(arms)

    def _select(self, max_pulls: int) -> tuple[IntArray, IntArray]:
        return select_pairwise(self, max_pulls, self._leader_challenger)

    def _leader_challenger(self, act: IntArray, total: int, earlier: list[IntArray]) -> IntArray:
        if total == 1 and not earlier and not self.in_flight_.any():
            # Sequential hot path: the cached intervals are the current ones.
            mu = self.means_[act]
            h = int(np.argmax(np.where(self.pulls_[act] > 0, mu, -1.0)))
            upper = self.upper_[act]
            width_h = upper[h] - self.lower_[act[h]]
            upper[h] = -math.inf
            c = int(np.argmax(upper))
            pick = h if width_h >= upper[c] - self.lower_[act[c]] else c
            return act[pick : pick + 1]
        extra = np.zeros(self.num_arms, dtype=np.int64)
        for p in earlier:
            np.add.at(extra, p, 1)
        n = self.pulls_[act]
        pending = self.in_flight_[act] + extra[act]
        nv = (n + pending).astype(np.float64)
        var = np.where(n >= 2, self.m2_[act] / np.maximum(n - 1, 1), 0.0)
        mu = self.means_[act]
        upper = self.upper_[act]  # fancy indexing: copies
        lower = self.lower_[act]
        hall = np.flatnonzero(pending)
        if hall.size:  # pending pulls counted as returned with the same variance
            lower[hall], upper[hall] = self._pending_intervals(
                mu[hall], var[hall], lower[hall], upper[hall], n[hall], nv[hall]
            )
        h = int(np.argmax(np.where(n > 0, mu, -1.0)))
        # Only pulled arms' bounds change, and they only shrink, so after t pulls the
        # challenger is still among the top t + 1 upper bounds of the other arms.
        others = upper.copy()
        others[h] = -math.inf
        k = min(total + 1, act.size - 1)
        top = np.argpartition(-others, k - 1)[:k] if k < act.size else np.arange(act.size)
        top = top[top != h]
        idx = [h, *top.tolist()]
        cu = upper[idx].tolist()
        cl = lower[idx].tolist()
        cn = nv[idx].tolist()
        cv = var[idx].tolist()
        cm = mu[idx].tolist()
        c0 = n[idx].astype(np.float64).tolist()  # completed pulls
        arms_idx = act[idx]
        l0 = self.lower_[arms_idx].tolist()  # intervals of the completed pulls
        u0 = self.upper_[arms_idx].tolist()
        out = np.empty(total, dtype=np.int64)
        # The challenger is the highest upper bound (ties: first); only a pulled arm's
        # bound changes, and only down, so a heap finds it in O(log K), not O(K), per pull.
        heap = [(-u, j) for j, u in enumerate(cu) if j > 0]
        heapq.heapify(heap)
        for t in range(total):
            c = heap[0][1]
            pick = 0 if cu[0] - cl[0] >= cu[c] - cl[c] else c
            out[t] = act[idx[pick]]
            cn[pick] += 1.0
            lo, hi = self._pending_interval_one(
                cm[pick], cv[pick], l0[pick], u0[pick], c0[pick], cn[pick]
            )
            cu[pick] = min(cu[pick], hi)
            cl[pick] = max(cl[pick], lo)
            if pick:  # its upper bound only went down: the heap's top is still right
                heapq.heapreplace(heap, (-cu[pick], pick))
        return out

    # How an interval would shrink if the pending pulls came back with the same mean
    # and variance; a policy with another bound overrides both (``lucb_betting``).
    def _pending_intervals(
        self, mu: FloatArray, var: FloatArray, lo: FloatArray, hi: FloatArray, n: Any, nv: Any
    ) -> tuple[FloatArray, FloatArray]:
        r = self.bound.radius(nv, var)
        b = self.reward_bound
        return np.maximum(lo, np.maximum(mu - r, 0.0)), np.minimum(hi, np.minimum(mu + r, b))

    def _pending_interval_one(
        self, mu: float, var: float, lo: float, hi: float, n: float, nv: float
    ) -> tuple[float, float]:
        r = self.bound.radius_one(nv, var)
        return max(lo, mu - r, 0.0), min(hi, mu + r, self.reward_bound)


def select_pairwise(
    policy: Policy,
    max_pulls: int,
    rule: Callable[[IntArray, int, list[IntArray]], IntArray],
) -> tuple[IntArray, IntArray]:
    """``_select`` of the two-arm rules (LUCB, EB-TCε): every pullable arm's initial
    pulls first, then ``rule(pullable, pulls_left, earlier_picks)`` for the rest (all
    of them on the one arm left, when only one is)."""
    act = policy._pullable()  # active and available (arms still in set-up are not)
    if act.size == 0:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    picks: list[IntArray] = []
    arms, counts = policy._initial_pulls(act, max_pulls)
    if arms.size:
        max_pulls -= int(counts.sum())
        picks.append(np.repeat(arms, counts))
    if max_pulls > 0 and act.size == 1:
        picks.append(np.full(max_pulls, act[0], dtype=np.int64))
    elif max_pulls > 0:
        picks.append(rule(act, max_pulls, picks))
    if not picks:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    return aggregate(np.concatenate(picks))
