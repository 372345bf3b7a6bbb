"""``eb_tc`` (EB-TCε, Jourdan, Degenne & Kaufmann 2023) and ``lucb_betting``, on betting CSs.

Both policies take their intervals from :class:`~.betting.BettingCS` (valid for
all arms and times, no union over sample counts) instead of the
empirical-Bernstein :class:`~.bounds.Bound`; :class:`BettingIntervals` is the
mixin that feeds every reward to the capital processes in arrival order and
refreshes ``lower_``/``upper_`` from them in both update paths.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from graspbandit.service.policies.base import (
    IntArray,
    Policy,
    check_float,
    check_int,
    register,
)
from graspbandit.service.policies.betting import BETS, DEFAULT_GRID, UNIONS, BettingCS
from graspbandit.service.policies.lucb import LUCB, select_pairwise
from graspbandit.service.policies.zero_inflated import ZeroInflatedCS
from graspbandit.workers.errors import ValidationError

__all__ = ["EBTC", "BettingIntervals", "LUCBBetting"]


class BettingIntervals(Policy):
    """Abstract base (first in the bases, before another policy): intervals from betting CSs.

    Parameters
    ----------
    grid : int, default=1000
        Grid points of the capital processes (:class:`~.betting.BettingCS`).
    bets : {"hybrid", "grapa", "plugin"}, default="hybrid"
        The bets of the capital processes (:mod:`~.betting`).
    union : {"lower", "both"}, default="lower"
        ``"lower"``: the union over arms on the lower bounds only, which is all
        the certificate needs (each upper bound then holds w.p. ≥ 1 − δ/2 by
        itself); ``"both"``: every interval at once w.p. ≥ 1 − δ.
    zero_inflated : bool, default=False
        Model ``P(Q > 0)`` × the positive part (:class:`~.zero_inflated.ZeroInflatedCS`):
        measured wider than the plain CS (docs/policies.md, "Zero rewards"), so off.
    """

    def __init__(
        self,
        num_arms: int,
        reward_bound: float,
        *,
        grid: int = DEFAULT_GRID,
        bets: str = "hybrid",
        union: str = "lower",
        zero_inflated: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(num_arms, reward_bound, **kwargs)
        self.grid = check_int(grid, "policy.grid", 16)
        if bets not in BETS:
            raise ValidationError("policy.bets", f"must be one of {', '.join(BETS)}, got {bets!r}")
        if union not in UNIONS:
            raise ValidationError(
                "policy.union", f"must be one of {', '.join(UNIONS)}, got {union!r}"
            )
        if not isinstance(zero_inflated, bool):
            raise ValidationError(
                "policy.zero_inflated", f"must be a boolean, got {zero_inflated!r}"
            )
        self.bets = bets
        self.union = union
        self.zero_inflated = zero_inflated
        cs = ZeroInflatedCS if zero_inflated else BettingCS
        self.cs_ = cs(
            self.num_arms, self.reward_bound, self.delta, self.grid, bets=bets, union=union
        )

    def update(self, arm: int, rewards: ArrayLike) -> None:
        arm = self._check_arm(arm)
        r = self._check_rewards(rewards)
        if r.size:
            self.cs_.add(arm, r)
        super().update(arm, r)

    def update_many(self, arms: ArrayLike, rewards: Sequence[ArrayLike]) -> None:
        arms = np.asarray(arms, dtype=np.int64).ravel()
        if len(rewards) != arms.size:
            raise ValidationError(
                "rewards", f"got {len(rewards)} reward arrays for {arms.size} arms"
            )
        if arms.size == 0:
            return
        if arms.min() < 0 or arms.max() >= self.num_arms:
            raise ValidationError("arms", f"arm indices must lie in [0, {self.num_arms})")
        parts = [np.asarray(r, dtype=np.float64).ravel() for r in rewards]
        flat = self._check_rewards(np.concatenate(parts))  # raises before any state changes
        lengths = np.array([p.size for p in parts], dtype=np.int64)
        self.cs_.add_many(arms, lengths, flat)
        super().update_many(arms, np.split(flat, np.cumsum(lengths)[:-1]))

    def _refresh_one(self, arm: int) -> None:
        self.lower_[arm] = self.cs_.lower_[arm]
        self.upper_[arm] = self.cs_.upper_[arm]

    def _refresh(self, arms: IntArray) -> None:
        self.lower_[arms] = self.cs_.lower_[arms]
        self.upper_[arms] = self.cs_.upper_[arms]

    def _extra_state(self) -> dict[str, Any]:
        st = super()._extra_state()
        st["betting"] = self.cs_.state()
        return st

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        super()._load_extra_state(state)
        self.cs_.load_state(state["betting"])


@register
class LUCBBetting(BettingIntervals, LUCB):
    """``lucb`` with betting-CS intervals (isolates the gain of the bound from the rule)."""

    name = "lucb_betting"

    # Pending pulls: the betting interval's sides shrink as sqrt(n / n_virtual) about
    # the mean (the CS width's rate), so one request spreads over successive challengers.
    def _pending_intervals(self, mu, var, lo, hi, n, nv):  # type: ignore[no-untyped-def]
        f = np.sqrt(np.maximum(n, 1.0) / np.maximum(nv, 1.0))
        lo2 = np.where(n > 0, mu - (mu - lo) * f, lo)
        hi2 = np.where(n > 0, mu + (hi - mu) * f, hi)
        return np.maximum(lo, lo2), np.minimum(hi, hi2)

    def _pending_interval_one(self, mu, var, lo, hi, n, nv):  # type: ignore[no-untyped-def]
        if n <= 0:
            return lo, hi
        f = math.sqrt(n / nv)
        return max(lo, mu - (mu - lo) * f), min(hi, mu + (hi - mu) * f)


@register
class EBTC(BettingIntervals):
    """EB-TCε: empirical-best leader, transportation-cost challenger, β-tracking.

    Leader ``l`` = highest mean among pulled active arms. Challenger = the
    active arm with the smallest Gaussian transportation cost with slack ε,
    taken optimistically (upper bound ``U_j`` for the challenger's mean; ties
    at 0 go to the fewest virtual pulls),

        TC_j = (μ̂_l + ε − U_j)₊² / (v_l / n_l + v_j / n_j),   v = (b²/4 + m2) / (n + 1),

    on virtual pulls ``n`` (completed + in flight + chosen earlier in the same
    request, so one request of P pulls spreads over successive challengers);
    ε is the job's ``epsilon``, or ``epsilon_rel · μ̂_l``, or 0. The leader is
    pulled when it has been pulled as leader fewer than ``beta`` times the
    number of times it led (tracking, per leader, as in the paper), else the
    challenger. Stops when the betting intervals certify the target
    (``lower_r ≥ max_{j≠r} upper_j − ε``): valid on the 1 − δ event of the
    CSs, whatever the sampling rule, so no GLR threshold is needed. Arms whose
    upper bound is below the best lower bound leave the active set.

    Parameters
    ----------
    beta : float, default=0.5
        Target fraction of leader pulls.
    n_init : int, default=1
        Pulls per arm before the rule.
    **kwargs
        See :class:`BettingIntervals` and :class:`~.base.Policy`.
    """

    name = "eb_tc"
    default_recommend = "shrunk"  # as top_two_thompson: no lucky one-pull arm named

    def __init__(
        self,
        num_arms: int,
        reward_bound: float,
        *,
        beta: float = 0.5,
        n_init: int = 1,
        **kwargs: Any,
    ) -> None:
        super().__init__(num_arms, reward_bound, **kwargs)
        self.beta = check_float(beta, "policy.beta", 0.0, 1.0, low_open=True, high_open=True)
        self.n_init = check_int(n_init, "policy.n_init", 1)
        self.led_ = np.zeros(self.num_arms, dtype=np.int64)  # times each arm was leader
        self.led_pulls_ = np.zeros(self.num_arms, dtype=np.int64)  # ... and pulled as such

    def _after_update(self, arms: IntArray) -> None:
        self._eliminate_dominated(arms)

    def _slack(self, leader_mean: float) -> float:
        if self.epsilon is not None:
            return self.epsilon
        if self.epsilon_rel is not None:
            return self.epsilon_rel * leader_mean
        return 0.0

    def _select(self, max_pulls: int) -> tuple[IntArray, IntArray]:
        return select_pairwise(self, max_pulls, self._top_two)

    def _top_two(self, act: IntArray, total: int, earlier: list[IntArray]) -> IntArray:
        n_done = self.pulls_[act]
        nv = (n_done + self.in_flight_[act]).astype(np.float64)
        for p in earlier:
            nv += np.bincount(np.searchsorted(act, p), minlength=act.size)
        nv = np.maximum(nv, 1.0)
        mu = self.means_[act]
        b = self.reward_bound
        v = (0.25 * b * b + self.m2_[act]) / (n_done + 1.0)
        h = int(np.argmax(np.where(n_done > 0, mu, -math.inf)))
        # Optimistic challenger: an arm's upper bound stands in for its mean, so an
        # arm whose first pulls were all zero, but whose interval still blocks the
        # certificate, is not starved (with empirical means it never would be pulled).
        gap = np.maximum(mu[h] + self._slack(float(mu[h])) - self.upper_[act], 0.0)
        gap2 = gap * gap
        lead = act[h]
        out = np.empty(total, dtype=np.int64)
        w = v / nv
        for t in range(total):
            tc = gap2 / (w[h] + w)
            tc[h] = math.inf
            c = int(np.argmin(tc))
            if tc[c] == 0.0:  # several blocking arms: the least pulled (virtually) first
                zero = np.flatnonzero(tc == 0.0)
                c = int(zero[np.argmin(nv[zero])])
            self.led_[lead] += 1
            if self.led_pulls_[lead] < self.beta * self.led_[lead]:
                self.led_pulls_[lead] += 1
                pick = h
            else:
                pick = c
            out[t] = act[pick]
            nv[pick] += 1.0
            w[pick] = v[pick] / nv[pick]
        return out

    def _extra_state(self) -> dict[str, Any]:
        st = super()._extra_state()
        st["led"] = self.led_.tolist()
        st["led_pulls"] = self.led_pulls_.tolist()
        return st

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        super()._load_extra_state(state)
        self.led_ = np.asarray(state["led"], dtype=np.int64)
        self.led_pulls_ = np.asarray(state["led_pulls"], dtype=np.int64)
