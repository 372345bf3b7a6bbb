"""Elimination policies: the paper's ``successive_elimination`` and ``anytime_elimination``.

Both pull uniformly over the active set (lowest virtual count first) and drop
arms after updates; they differ only in the intervals used to drop them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from graspbandit.service.policies.base import IntArray, Policy, check_float, check_int, register
from graspbandit.service.policies.bounds import DEFAULT_Z, NormalBound

__all__ = ["AnytimeElimination", "SuccessiveElimination"]


@register
class SuccessiveElimination(Policy):
    """The paper's successive elimination, kept faithful on purpose (SPEC §6).

    ``n_init`` pulls per arm, then uniform over the active set (pulls in flight
    count; while the last initial pulls are out it asks for nothing more); after every
    update, once every arm has ``n_init`` completed pulls, drop each active arm
    i with ``μ̂_i + C_i < μ̂_b - C_b`` where b is the active arm with the highest
    mean and ``C = z·σ̂/√n`` (σ̂ with ddof = 1). These normal intervals are not
    valid over many arms and times, and with zero-inflated rewards two zeros
    give ``C = 0``: the benchmark measures how often this discards the best arm.
    ``valid_bounds`` is False, so no confidence target is supported.

    Recommendation: highest mean in the active set.

    Parameters
    ----------
    n_init : int
        Pulls per arm before any elimination, ≥ 2 (default 2, the paper's).
    z : float
        Normal quantile of the intervals (default 1.96, 95 %).
    **kwargs
        See :class:`~graspbandit.service.policies.base.Policy`.
    """

    name = "successive_elimination"
    default_recommend = "mean"  # even pulls over the active set: the shrunk order
    in_flight_share = None  # spreads by construction
    valid_bounds = False

    def __init__(
        self,
        num_arms: int,
        reward_bound: float,
        *,
        n_init: int = 2,
        z: float = DEFAULT_Z,
        **kwargs: Any,
    ) -> None:
        super().__init__(num_arms, reward_bound, **kwargs)
        self.n_init = check_int(n_init, "policy.n_init", 2)
        self.z = check_float(z, "policy.z", 0.0, float("inf"), low_open=True)
        self.bound = NormalBound(self.reward_bound, self.z)  # reported intervals, both paths
        self.initialised_ = False

    def _select(self, max_pulls: int) -> tuple[IntArray, IntArray]:
        act = self._pullable()
        if self.initialised_ or not self.available_.all():
            return self._spread(act, max_pulls)
        # Before the first elimination only the n_init pulls: one pull at a time the paper
        # pulls no arm past them until it has eliminated, and pulls sent past them while the
        # last initial results are in flight go mostly to arms that elimination then drops.
        # Arms still withheld (set-up not done) keep the workers on the available ones.
        return self._initial_pulls(act, max_pulls)

    def _after_update(self, arms: IntArray) -> None:
        if not self.initialised_:
            if int(self.pulls_.min()) < self.n_init:
                return
            self.initialised_ = True
        act = np.flatnonzero(self.active_)
        if act.size < 2:
            return
        n = self.pulls_[act]
        mu = self.means_[act]
        c = self.z * np.sqrt(self.m2_[act] / ((n - 1) * n))
        b = int(np.argmax(mu))
        drop = mu + c < mu[b] - c[b]
        if drop.any():
            self.active_[act[drop]] = False

    def _extra_state(self) -> dict[str, Any]:
        return {"initialised": self.initialised_}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        self.initialised_ = bool(state["initialised"])


@register
class AnytimeElimination(Policy):
    """Successive elimination with valid anytime bounds.

    Uniform over the active set; after every update drop each active arm whose
    empirical-Bernstein upper bound is below the highest lower bound. On the
    event (probability ≥ 1 - delta) that all intervals hold at all times, the
    best arm is never dropped. Stops on the confidence target
    (``epsilon``/``epsilon_rel``) or when one arm is left.

    Recommendation: highest mean in the active set.
    """

    name = "anytime_elimination"
    default_recommend = "mean"  # even pulls over the active set: the shrunk order
    in_flight_share = None  # spreads by construction

    def _select(self, max_pulls: int) -> tuple[IntArray, IntArray]:
        return self._spread(self._pullable(), max_pulls)

    def _after_update(self, arms: IntArray) -> None:
        self._eliminate_dominated(arms)
