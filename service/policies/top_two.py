"""``top_two_thompson``: top-two Thompson sampling for fixed budgets and deadlines."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from graspbandit.service.policies.base import (
    FloatArray,
    IntArray,
    Policy,
    check_float,
    check_int,
    register,
)
from graspbandit.service.policies.stats import aggregate
from graspbandit.workers.errors import ValidationError

__all__ = ["PRIORS", "TopTwoThompson"]

PRIORS = ("bound", "max_reward")
_Z = 6.0  # candidate-set margin, in posterior standard deviations
_DRAW_ROWS = 4096  # posterior draws per round of a capped batch
_CAP_ROUNDS = 64  # rounds of capped draws before the rest is water-filled
_FANTASY_ROUNDS = 64  # a batch is drawn in this many parts, each seeing the ones before


@register
class TopTwoThompson(Policy):
    """Top-two Thompson sampling (Russo 2016) with a posterior for bounded rewards.

    Posterior of arm i: the Gaussian approximation of non-parametric Thompson
    sampling for bounded rewards (Riou & Honda 2020): a Dirichlet weighting of
    the arm's n rewards plus an optimistic pseudo-reward ``u`` of weight ``w``,
    whose mean and variance are::

        m_i = (n μ̂ + w u) / (n + w)
        v_i = (m2 + n w (u - μ̂)² / (n + w)) / ((n + w) (n + w + 1 + f_i))

    with ``f_i`` the arm's pulls in flight (a pending pull shrinks the spread as
    if it had come back, so a batch does not pile on one uncertain arm). The
    pseudo-reward keeps every arm's posterior wide until it has been pulled
    enough, so a grasp whose first pulls all failed is not starved for ever.
    ``prior="max_reward"`` uses the largest reward seen so far in the job,
    ``prior="bound"`` the a-priori bound ``b`` (conservative: 4-6× the samples
    on easy objects in the benchmark).

    Each pull: draw θ from the posterior; the leader is ``argmax θ``; with
    probability ``beta`` pull it, otherwise pull the challenger, the argmax of
    a fresh draw with the leader excluded. After ``n_init`` pulls per arm.
    Draws are made over a *candidate set*: the active arms with
    ``m_i + 6 sd_i ≥ max_j (m_j - 6 sd_j)`` (spreads without pulls in flight,
    so a superset for any), rebuilt every ``candidate_refresh`` selections and
    whenever an arm outside it is updated; an arm left out would win a draw
    with probability below 1e-9. ``candidate_refresh=0`` draws over all
    active arms.

    Arms whose valid upper bound is below the best valid lower bound leave the
    active set; the valid intervals also give the confidence target, though
    this rule rarely meets it (it does not pull bad arms enough to certify
    them — use ``lucb`` for fixed confidence).

    Recommendation: ``recommend`` rule, default ``shrunk`` (highest
    empirical-Bayes shrunk mean among active arms, so an arm with one lucky
    pull does not outrank a well-supported one); see ``docs/policies.md``.

    Parameters
    ----------
    beta : float
        Probability of pulling the leader, in (0, 1), default 0.5.
    n_init : int
        Pulls per arm before Thompson sampling (default 1).
    prior : {"max_reward", "bound"}
        The optimistic pseudo-reward ``u``.
    prior_weight : float
        Its weight ``w`` > 0 (default 0.25, from the benchmark).
    candidate_refresh : int
        Selections between candidate-set rebuilds (default 16; 0: no set).
    batch_share : float
        An arm's pulls in flight may not exceed ``max(1, batch_share ·
        completed pulls)`` (default 16; 1, the default before, left the first
        informed batch of a job no room and cost 5.4× the samples at batch
        1,024); see :meth:`_capped_draws` and docs/policies.md "Batching".
    **kwargs
        See :class:`~graspbandit.service.policies.base.Policy`.
    """

    name = "top_two_thompson"
    in_flight_share = None  # its own cap: _capped_draws
    default_recommend = "shrunk"

    def __init__(
        self,
        num_arms: int,
        reward_bound: float,
        *,
        beta: float = 0.5,
        n_init: int = 1,
        prior: str = "max_reward",
        prior_weight: float = 0.25,
        candidate_refresh: int = 16,
        batch_share: float = 16.0,
        **kwargs: Any,
    ) -> None:
        super().__init__(num_arms, reward_bound, **kwargs)
        self.beta = check_float(beta, "policy.beta", 0.0, 1.0, low_open=True, high_open=True)
        self.n_init = check_int(n_init, "policy.n_init", 1)
        if prior not in PRIORS:
            raise ValidationError(
                "policy.prior", f"must be one of {', '.join(PRIORS)}, got {prior!r}"
            )
        self.prior = prior
        self.prior_weight = check_float(
            prior_weight, "policy.prior_weight", 0.0, 1e6, low_open=True
        )
        self.candidate_refresh = check_int(candidate_refresh, "policy.candidate_refresh", 0)
        self.batch_share = check_float(batch_share, "policy.batch_share", 0.0, 1e6, low_open=True)
        self.candidates_: IntArray | None = None
        self.candidate_age_ = 0
        self._candidate_set: set[int] = set()
        self.max_reward_ = 0.0
        self.initialised_ = False  # every arm has n_init completed pulls
        # Derived posterior terms (rebuilt from the state whenever u changes).
        self._cache_u: float | None = None
        self._post_m = self._post_a = self._post_den = self._post_sd0 = np.zeros(0)

    def _after_update(self, arms: IntArray) -> None:
        self._eliminate_dominated(arms)
        if self.candidates_ is not None and (
            not self._candidate_set.issuperset(arms.tolist())
            or not self.active_[self.candidates_].all()
        ):
            self.candidates_ = None  # an outsider moved, or a candidate left the active set

    def _availability_changed(self) -> None:
        self.candidates_ = None

    def update(self, arm: int, rewards: Any) -> None:
        super().update(arm, rewards)
        u = self._u()
        self._track_max([rewards])
        if self._cache_u == u == self._u():  # patch one arm; same ops as the full rebuild
            m, a, den, sd0 = _terms(
                float(self.pulls_[arm]),
                float(self.means_[arm]),
                float(self.m2_[arm]),
                u,
                self.prior_weight,
                math.sqrt,
            )
            self._post_m[arm], self._post_a[arm] = m, a
            self._post_den[arm], self._post_sd0[arm] = den, sd0
        else:
            self._cache_u = None

    def update_many(self, arms: Any, rewards: Any) -> None:
        super().update_many(arms, rewards)
        self._track_max(rewards)
        self._cache_u = None

    def _track_max(self, rewards: Any) -> None:
        # Called after validation, so every value is finite and within [0, b].
        for r in rewards:
            r = np.asarray(r, dtype=np.float64)
            if r.size:
                self.max_reward_ = max(self.max_reward_, min(float(r.max()), self.reward_bound))

    def _u(self) -> float:
        return self.reward_bound if self.prior == "bound" else max(self.max_reward_, 1e-12)

    def _posterior_terms(self) -> None:
        u = self._u()
        if self._cache_u != u:
            self._post_m, self._post_a, self._post_den, self._post_sd0 = _terms(
                self.pulls_.astype(np.float64),
                self.means_,
                self.m2_,
                u,
                self.prior_weight,
                np.sqrt,
            )
            self._cache_u = u
            self.candidates_ = None

    def candidates(self) -> IntArray:
        """Active arms that can win a posterior draw (see the class docstring)."""
        self._posterior_terms()
        if self.candidate_refresh == 0:
            return self._pullable()
        if self.candidates_ is None or self.candidate_age_ >= self.candidate_refresh:
            act = self._pullable()
            m, sd = self._post_m[act], self._post_sd0[act]
            threshold = float((m - _Z * sd).max())
            self.candidates_ = act[m + _Z * sd >= threshold]
            self._candidate_set = set(self.candidates_.tolist())
            self.candidate_age_ = 0
        self.candidate_age_ += 1
        return self.candidates_

    def posterior(
        self, arms: IntArray, pending: IntArray | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """Posterior mean and standard deviation of ``arms``, shapes (A,), (A,).

        ``pending`` (A,) adds pulls not yet recorded as in flight.
        """
        self._posterior_terms()
        whole = arms.size == self.num_arms
        m = self._post_m if whole else self._post_m[arms]
        f = self.in_flight_ if whole else self.in_flight_[arms]
        if pending is not None:
            f = f + pending
        if not f.any():
            return m, (self._post_sd0 if whole else self._post_sd0[arms])
        a = self._post_a if whole else self._post_a[arms]
        den = self._post_den if whole else self._post_den[arms]
        return m, np.sqrt(a / (den + f))

    def _select(self, max_pulls: int) -> tuple[IntArray, IntArray]:
        if max_pulls == 1 and self.initialised_ and self.num_active > 1:
            # The sequential hot path; draws the same random numbers as the general one.
            act = self.candidates()
            if act.size == 1:
                return act.copy(), np.ones(1, dtype=np.int64)
            m, sd = self.posterior(act)
            lead = int(np.argmax(m + sd * self.rng_.standard_normal(act.size)))
            pick = lead
            if self.rng_.random() >= self.beta:
                theta2 = m + sd * self.rng_.standard_normal(act.size)
                theta2[lead] = -np.inf
                pick = int(np.argmax(theta2))
            return act[pick : pick + 1], np.ones(1, dtype=np.int64)
        act = self._pullable()
        picks: list[IntArray] = []
        if not self.initialised_:
            self.initialised_ = int(self.pulls_.min()) >= self.n_init
            arms, counts = self._initial_pulls(act, max_pulls)
            if arms.size:
                max_pulls -= int(counts.sum())
                picks.append(np.repeat(arms, counts))
        if max_pulls > 0 and act.size == 1:
            picks.append(np.full(max_pulls, act[0], dtype=np.int64))
        elif max_pulls > 0:
            act = self.candidates()
            pending = None
            if picks:  # the initial pulls just chosen count as in flight
                extra = np.zeros(self.num_arms, dtype=np.int64)
                np.add.at(extra, picks[0], 1)
                pending = extra[act]
            picks.append(self._capped_draws(act, max_pulls, pending))
        if not picks:
            return np.empty(0, np.int64), np.empty(0, np.int64)
        return aggregate(np.concatenate(picks))

    def _draw(self, m: FloatArray, sd: FloatArray, n: int) -> IntArray:
        """``n`` top-two choices (indices into ``m``) from one posterior."""
        theta = m + sd * self.rng_.standard_normal((n, m.size))
        leaders = np.argmax(theta, axis=1)
        chosen = leaders.copy()
        tails = np.flatnonzero(self.rng_.random(n) >= self.beta)
        if tails.size and m.size > 1:
            theta2 = m + sd * self.rng_.standard_normal((tails.size, m.size))
            theta2[np.arange(tails.size), leaders[tails]] = -np.inf
            chosen[tails] = np.argmax(theta2, axis=1)
        return chosen

    def _capped_draws(self, act: IntArray, total: int, pending: IntArray | None) -> IntArray:
        """``total`` pulls over ``act``, no arm beyond its share of the batch.

        Without care every pull of a batch is drawn from the same posterior, so a
        large batch piles onto the current leader before any of its results can
        correct it. Two guards:

        * the batch is drawn in up to :data:`_FANTASY_ROUNDS` parts; before each
          part the pulls granted so far count as in flight, i.e. as virtual pulls
          at the posterior mean (the mean stays, the spread shrinks), so an arm an
          earlier part chose for its width wins fewer later draws;
        * an arm's pulls in flight (this batch included) may not exceed
          ``max(1, batch_share · completed pulls)``: draws beyond an arm's cap are
          drawn again without it; whatever no uncapped arm can take is
          water-filled over the candidates, lowest virtual count first.

        At batch size 1 neither binds (the sequential rule is unchanged).
        """
        m, sd = self.posterior(act, pending)
        base = self.in_flight_[act] + (0 if pending is None else pending)
        cap = np.maximum(1, np.floor(self.batch_share * self.pulls_[act]).astype(np.int64))
        room = np.maximum(cap - base, 0)
        got = np.zeros(act.size, dtype=np.int64)
        left = total
        open_ = np.flatnonzero(room > 0)
        part = -(-total // _FANTASY_ROUNDS)
        for _ in range(_CAP_ROUNDS + _FANTASY_ROUNDS):
            if left <= 0 or open_.size == 0:
                break
            n = min(left, _DRAW_ROWS, part)
            if got.any():  # the pulls granted so far: virtual pulls at the posterior mean
                m, sd = self.posterior(act, got if pending is None else pending + got)
            counts = np.bincount(self._draw(m[open_], sd[open_], n), minlength=open_.size)
            take = np.minimum(counts, room[open_] - got[open_])
            got[open_] += take
            left -= int(take.sum())
            open_ = open_[got[open_] < room[open_]]
        if left > 0:  # more pulls than the caps admit: explore the candidates evenly
            arms, give = self._spread(act, left, virtual=self.pulls_[act] + base + got)
            np.add.at(got, np.searchsorted(act, arms), give)
        return np.repeat(act, got)

    def _extra_state(self) -> dict[str, Any]:
        return {
            "max_reward": self.max_reward_,
            "initialised": self.initialised_,
            "candidates": None if self.candidates_ is None else self.candidates_.tolist(),
            "candidate_age": self.candidate_age_,
        }

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        self.max_reward_ = float(state["max_reward"])
        self.initialised_ = bool(state["initialised"])
        self._cache_u = self._u()  # rebuild the terms without dropping the candidates
        self._post_m, self._post_a, self._post_den, self._post_sd0 = _terms(
            self.pulls_.astype(np.float64),
            self.means_,
            self.m2_,
            self._cache_u,
            self.prior_weight,
            np.sqrt,
        )
        cand = state.get("candidates")  # absent in checkpoints from before the candidate set
        self.candidates_ = None if cand is None else np.asarray(cand, dtype=np.int64)
        self._candidate_set = set() if cand is None else {int(a) for a in cand}
        self.candidate_age_ = int(state.get("candidate_age", 0))


def _terms(
    n: Any, mu: Any, m2: Any, u: float, w: float, sqrt: Callable[[Any], Any]
) -> tuple[Any, Any, Any, Any]:
    """Posterior terms ``(m, a, den, sd0)`` with ``sd = sqrt(a / (den + f))``.

    Works on float arrays (``np.sqrt``) and on Python floats (``math.sqrt``)
    with the same correctly rounded operations in the same order, so a patched
    arm equals a rebuilt one bit for bit.
    """
    nw = n + w
    gap = u - mu
    m = u - n * gap / nw
    # m2 + n (μ̂ - m)² + w (u - m)² simplifies to m2 + n w (u - μ̂)² / (n + w).
    a = (m2 + w * n * gap * gap / nw) / nw
    den = nw + 1.0
    return m, a, den, sqrt(a / den)
