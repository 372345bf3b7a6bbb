"""``sequential_halving``: sequential halving with sample reuse, for fixed budgets."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from graspbandit.service.policies.base import IntArray, Policy, check_int, register

__all__ = ["SequentialHalving"]


@register
class SequentialHalving(Policy):
    """Sequential halving (Karnin et al. 2013) that reuses earlier samples.

    With budget T and ``R = ceil(log2 K)`` rounds, round r brings every arm of
    the active set ``S_r`` to ``t_r = Σ_{s ≤ r} floor(T / (|S_s| R))`` completed
    pulls (samples from earlier rounds count), then keeps the ``ceil(|S_r|/2)``
    arms with the highest means. The total never exceeds T. Without a budget
    (``budget=None``) it runs the doubling trick: phases with budgets
    ``initial_budget · 2^p``, each restarting from all arms and reusing every
    sample, so it has an answer at any time.

    While a round waits for pulls in flight, further requests go to the rounds
    ahead: by current mean, the top half to the next round's target, the top
    quarter to the one after, and so on (likely survivors, whose samples are
    reused; spread evenly before any result is back), so parallel workers
    never idle and a large batch closes several rounds; with a fixed budget,
    never beyond it (results nobody asked for, e.g. prior data, still count
    towards it). May return no pulls when the budget is spent.

    Recommendation: highest mean in the active set (the last survivor at the
    end of a fixed budget).

    Parameters
    ----------
    budget : int or None
        Total pulls T (fixed-budget mode), or None for the doubling trick.
    initial_budget : int or None
        First phase budget of the doubling trick, default ``2 K R``.
    **kwargs
        See :class:`~graspbandit.service.policies.base.Policy`.
    """

    name = "sequential_halving"
    default_recommend = "mean"  # even pulls over the active set: the shrunk order
    in_flight_share = None  # spreads by construction

    def __init__(
        self,
        num_arms: int,
        reward_bound: float,
        *,
        budget: int | None = None,
        initial_budget: int | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(num_arms, reward_bound, **kwargs)
        K = self.num_arms
        self.rounds = max(1, math.ceil(math.log2(K))) if K > 1 else 1
        self.budget = None if budget is None else check_int(budget, "policy.budget", 1)
        self.initial_budget = (
            2 * K * self.rounds
            if initial_budget is None
            else check_int(initial_budget, "policy.initial_budget", 1)
        )
        self.phase_ = 0
        self.round_ = 0
        self.target_ = self._increment(K)

    @property
    def phase_budget(self) -> int:
        """Budget T of the current phase."""
        if self.budget is not None:
            return self.budget
        return self.initial_budget * 2**self.phase_

    def _increment(self, size: int, budget: int | None = None) -> int:
        T = self.phase_budget if budget is None else budget
        return max(1, T // (size * self.rounds))

    def _levels(self, act: IntArray, order: IntArray) -> Iterator[tuple[IntArray, int]]:
        """The rounds ahead as ``(arms, target)``, on the active arms ranked by ``order``:
        the current phase's from the round after this one; without a budget, then the later
        phases of the doubling trick with their doubled budgets (each restarts from every
        arm, and the arms active now are its likely survivors)."""
        size, target = act.size, self.target_
        while size > 1:
            size = math.ceil(size / 2)
            target += self._increment(size)
            yield order[:size], target
        if self.budget is None:
            budget = self.phase_budget
            while True:
                budget *= 2
                size, target = self.num_arms, self._increment(self.num_arms, budget)
                yield order, target
                while size > 1:
                    size = math.ceil(size / 2)
                    target += self._increment(size, budget)
                    yield order[:size], target

    def _select(self, max_pulls: int) -> tuple[IntArray, IntArray]:
        if self.budget is not None:  # speculative pulls must not overspend either
            max_pulls = min(max_pulls, self.budget - self.total_pulls - self.total_in_flight)
            if max_pulls <= 0:
                return np.empty(0, np.int64), np.empty(0, np.int64)
        act = self._pullable()
        v = self._virtual(act)
        short = act[v < self.target_]
        if short.size:
            need = int((self.target_ - self._virtual(short)).sum())
            arms, counts = self._spread(short, min(max_pulls, need))
            rest = max_pulls - int(counts.sum())
            if rest == 0:
                return arms, counts
            granted = np.zeros(self.num_arms, dtype=np.int64)
            granted[arms] += counts
            more_arms, more = self._speculate(act, rest, granted)
            granted[more_arms] += more
            nz = np.flatnonzero(granted)
            return nz.astype(np.int64), granted[nz]
        return self._speculate(act, max_pulls, np.zeros(self.num_arms, dtype=np.int64))

    def _speculate(self, act: IntArray, total: int, granted: IntArray) -> tuple[IntArray, IntArray]:
        """Pulls past the current round (``granted``: pulls already given in this request,
        shape (K,)): the rounds ahead, on the arms likely to reach them.

        Ranked by current mean (ties at random), the top half is brought to the next
        round's target, the top quarter to the one after, and so on to the last arm; without
        a budget, on into the doubling trick's next phases (the active arms to the next
        phase's first target, then halving again); with one, what is left goes to the top
        two. A round is then often closed with its survivors' pulls already back, and
        several rounds close on one batch. Before any result is back the means rank
        nothing, so the pulls are spread evenly over the active set.
        """
        if int(self.pulls_[act].max()) == 0:
            return self._spread(act, total, virtual=self._virtual(act) + granted[act])
        order = act[np.lexsort((self.rng_.random(act.size), -self.means_[act]))]
        extra = np.zeros(self.num_arms, dtype=np.int64)
        left = total
        for top, target in self._levels(act, order):
            if left <= 0:
                break
            top = top[self.available_[top]]
            v = self._virtual(top) + granted[top] + extra[top]
            need = int(np.clip(target - v, 0, None).sum())
            if need:
                arms, counts = self._spread(top, min(left, need), virtual=v)
                extra[arms] += counts
                left -= int(counts.sum())
        if left > 0:  # a fixed budget's last round: the rest to its likely survivors
            top = order[:2]
            v = self._virtual(top) + granted[top] + extra[top]
            arms, counts = self._spread(top, left, virtual=v)
            extra[arms] += counts
        nz = np.flatnonzero(extra)
        return nz.astype(np.int64), extra[nz]

    def _after_update(self, arms: IntArray) -> None:
        while True:
            act = np.flatnonzero(self.active_)
            if int(self.pulls_[act].min()) < self.target_:
                return
            if act.size == 1:
                if self.budget is not None:
                    return  # fixed budget spent: the survivor is the answer
                self.phase_ += 1
                self.round_ = 0
                self.active_[:] = True
                self.target_ = self._increment(self.num_arms)
                continue
            keep = math.ceil(act.size / 2)
            order = np.lexsort((self.rng_.random(act.size), -self.means_[act]))
            self.active_[act[order[keep:]]] = False
            self.round_ += 1
            self.target_ += self._increment(keep)

    def _extra_state(self) -> dict[str, Any]:
        return {"phase": self.phase_, "round": self.round_, "target": self.target_}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        self.phase_ = int(state["phase"])
        self.round_ = int(state["round"])
        self.target_ = int(state["target"])
