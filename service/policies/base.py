"""The policy protocol: a seeded, serialisable decision object with no I/O.

A :class:`Policy` is asked for pulls (:meth:`Policy.actions`), told what came
back (:meth:`Policy.update`, :meth:`Policy.update_many`) and asked for its
answer (:meth:`Policy.recommendation`, :meth:`Policy.intervals`,
:meth:`Policy.confidence_reached`). It knows nothing of workers, clocks or
networks; the coordinator (:mod:`graspbandit.service.coordinator`) drives it.

State kept per arm (all arrays of shape (K,)):

``counts_``     completed pulls;
``in_flight_``  pulls handed out by :meth:`actions` and not yet returned;
``means_``      mean reward;
``m2_``         sum of squared deviations from the mean (Chan et al.'s
                pairwise update: stable, and independent of the order in which
                batches arrive up to rounding);
``active_``     the active set;
``lower_``, ``upper_``  the policy's confidence interval of each arm.

Pulls in flight count towards an arm's *virtual* count (``counts_ +
in_flight_``), which is what allocation rules spread over, so that parallel
workers asking at the same time do not all pull the same arm. Results may
arrive in any order and at any delay; results for arms nobody asked for are
accepted too (prior data).

:meth:`snapshot` returns a JSON-serialisable dict holding every piece of state,
the numpy ``Generator`` state included; :meth:`Policy.restore` rebuilds a policy
whose future behaviour is identical, bit for bit.
"""

from __future__ import annotations

import math
import numbers
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspbandit.service.policies.bounds import DEFAULT_EXPONENT, EmpiricalBernstein
from graspbandit.workers.errors import ValidationError

__all__ = [
    "RECOMMENDATION_RULES",
    "SNAPSHOT_VERSION",
    "Policy",
    "get_policy_class",
    "make_policy",
    "policy_names",
    "register",
    "restore_policy",
]

SNAPSHOT_VERSION = 1
RECOMMENDATION_RULES = ("mean", "lcb", "most_pulled")
"""How an arm is named at an arbitrary moment (see ``docs/policies.md``):

``mean``         highest empirical mean among active arms that have been pulled;
``lcb``          highest lower confidence bound among active arms;
``most_pulled``  most completed pulls among active arms (ties: higher mean).
"""

# Rewards may exceed the bound by float32 rounding of stored tables.
_REWARD_SLACK = 1e-6

_REGISTRY: dict[str, type[Policy]] = {}

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


def register(cls: type[Policy]) -> type[Policy]:
    """Class decorator: make ``cls`` constructible by its API name ``cls.name``."""
    if not cls.name or cls.name in _REGISTRY:
        raise ValueError(f"policy name {cls.name!r} is empty or taken")
    _REGISTRY[cls.name] = cls
    return cls


def policy_names() -> list[str]:
    """API names of the registered policies."""
    return sorted(_REGISTRY)


def get_policy_class(name: str) -> type[Policy]:
    """The class registered under ``name``; :class:`ValidationError` if none."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValidationError(
            "policy", f"unknown policy {name!r}; choose one of {', '.join(policy_names())}"
        ) from None


def make_policy(name: str, num_arms: int, reward_bound: float, **params: Any) -> Policy:
    """Build the policy registered under ``name`` with explicit parameters."""
    return get_policy_class(name)(num_arms, reward_bound, **params)


def restore_policy(snapshot: dict[str, Any]) -> Policy:
    """Rebuild any policy from :meth:`Policy.snapshot` output."""
    return Policy.restore(snapshot)


def check_int(value: Any, field: str, minimum: int) -> int:
    """``value`` as an int ≥ ``minimum``, or :class:`ValidationError` naming ``field``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValidationError(field, f"must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_float(
    value: Any,
    field: str,
    low: float,
    high: float,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """``value`` as a finite float in the given interval, or :class:`ValidationError`."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValidationError(field, f"must be a finite number, got {value!r}")
    v = float(value)
    if v < low or v > high or (low_open and v == low) or (high_open and v == high):
        lb, hb = "(" if low_open else "[", ")" if high_open else "]"
        raise ValidationError(field, f"must lie in {lb}{low}, {high}{hb}, got {v}")
    return v


class Policy(ABC):
    """Base class of every bandit policy (SPEC §6).

    Parameters
    ----------
    num_arms : int
        K ≥ 1.
    reward_bound : float
        ``b``: every reward lies in ``[0, b]`` (``sqrt(1 + mu²)``, SPEC §5).
    seed : int, SeedSequence or None
        Seeds the policy's ``numpy.random.Generator`` (tie-breaks, sampling).
    delta : float
        Failure probability of the anytime intervals (policies with
        ``valid_bounds``), default 0.05.
    epsilon : float or None
        Confidence target, absolute: stop once the recommendation is certified
        ``epsilon``-good, ``E[Q_rec] ≥ max E[Q] - epsilon``, w.p. ≥ ``1 - delta``.
    epsilon_rel : float or None
        Confidence target, relative: ``E[Q_rec] ≥ (1 - epsilon_rel) max E[Q]``.
        With neither ``epsilon`` nor ``epsilon_rel`` there is no target.
    recommend : str or None
        Recommendation rule, one of :data:`RECOMMENDATION_RULES`; default the
        policy's :attr:`default_recommend`.
    exponent : float
        ``s`` of the union bound over sample counts (:mod:`.bounds`).
    """

    name: ClassVar[str] = ""
    valid_bounds: ClassVar[bool] = True
    """Whether :attr:`lower_`/:attr:`upper_` hold for all arms and times w.p. ≥ 1 - delta."""
    default_recommend: ClassVar[str] = "mean"

    def __init__(
        self,
        num_arms: int,
        reward_bound: float,
        *,
        seed: Any = None,
        delta: float = 0.05,
        epsilon: float | None = None,
        epsilon_rel: float | None = None,
        recommend: str | None = None,
        exponent: float = DEFAULT_EXPONENT,
    ) -> None:
        self.num_arms = check_int(num_arms, "policy.num_arms", 1)
        self.reward_bound = check_float(
            reward_bound, "policy.reward_bound", 0.0, math.inf, low_open=True
        )
        self.delta = check_float(delta, "policy.delta", 0.0, 1.0, low_open=True, high_open=True)
        self.epsilon = (
            None if epsilon is None else check_float(epsilon, "policy.epsilon", 0.0, math.inf)
        )
        self.epsilon_rel = (
            None
            if epsilon_rel is None
            else check_float(epsilon_rel, "policy.epsilon_rel", 0.0, 1.0, high_open=True)
        )
        recommend = self.default_recommend if recommend is None else recommend
        if recommend not in RECOMMENDATION_RULES:
            raise ValidationError(
                "policy.recommend",
                f"must be one of {', '.join(RECOMMENDATION_RULES)}, got {recommend!r}",
            )
        self.recommend = recommend
        self.exponent = check_float(exponent, "policy.exponent", 1.0, math.inf, low_open=True)
        self._params: dict[str, Any] = {
            "delta": self.delta,
            "epsilon": self.epsilon,
            "epsilon_rel": self.epsilon_rel,
            "recommend": self.recommend,
            "exponent": self.exponent,
        }
        self.bernstein = EmpiricalBernstein(
            self.num_arms, self.reward_bound, self.delta, self.exponent
        )
        K = self.num_arms
        self.rng_ = np.random.default_rng(seed)
        self.counts_: IntArray = np.zeros(K, dtype=np.int64)
        self.in_flight_: IntArray = np.zeros(K, dtype=np.int64)
        self.means_: FloatArray = np.zeros(K)
        self.m2_: FloatArray = np.zeros(K)
        self.active_: NDArray[np.bool_] = np.ones(K, dtype=bool)
        self.lower_: FloatArray = np.zeros(K)
        self.upper_: FloatArray = np.full(K, self.reward_bound)
        self.certified_: int | None = None
        self.best_lower_ = 0.0  # max of lower_, kept for cheap elimination

    # ------------------------------------------------------------------ hooks
    @abstractmethod
    def _select(self, max_pulls: int) -> tuple[IntArray, IntArray]:
        """Choose up to ``max_pulls`` pulls: ``(arms (A,), counts (A,))``, arms unique."""

    def _after_update(self, arms: IntArray) -> None:  # noqa: B027 - optional hook
        """Called after the statistics of ``arms`` changed (eliminations, rounds)."""

    def _fresh_intervals(self, arms: IntArray) -> tuple[FloatArray, FloatArray]:
        """Intervals of ``arms`` from their current statistics (default: anytime EB)."""
        n = self.counts_[arms]
        var = np.where(n >= 2, self.m2_[arms] / np.maximum(n - 1, 1), 0.0)
        r = self.bernstein.radius(n, var)
        mu = self.means_[arms]
        b = self.reward_bound
        return np.clip(mu - r, 0.0, b), np.clip(mu + r, 0.0, b)

    def _extra_state(self) -> dict[str, Any]:
        """Policy-specific state for :meth:`snapshot` (JSON-serialisable)."""
        return {}

    def _load_extra_state(self, state: dict[str, Any]) -> None:  # noqa: B027 - optional hook
        """Inverse of :meth:`_extra_state`."""

    # ------------------------------------------------------------- decisions
    def actions(self, max_pulls: int) -> IntArray:
        """Next pulls, at most ``max_pulls`` in total; they are marked in flight.

        Returns
        -------
        ndarray of int64, shape (A, 2)
            Rows ``(arm, count)`` with distinct arms and ``count ≥ 1``. May be
            empty when the policy is waiting for results (e.g. the end of a
            sequential-halving round).
        """
        max_pulls = check_int(max_pulls, "max_pulls", 0)
        if max_pulls == 0:
            return np.empty((0, 2), dtype=np.int64)
        arms, counts = self._select(max_pulls)
        if arms.size > 1:
            keep = counts > 0
            arms, counts = arms[keep], counts[keep]
            if int(counts.sum()) > max_pulls or np.unique(arms).size != arms.size:
                raise AssertionError(f"{self.name}: _select broke its contract")
        elif arms.size == 1 and not 0 < counts[0] <= max_pulls:
            raise AssertionError(f"{self.name}: _select broke its contract")
        self.in_flight_[arms] += counts
        out = np.empty((arms.size, 2), dtype=np.int64)
        out[:, 0] = arms
        out[:, 1] = counts
        return out

    def release(self, arm: int, count: int) -> None:
        """Forget ``count`` in-flight pulls of ``arm`` that will never return."""
        arm = self._check_arm(arm)
        self.in_flight_[arm] = max(0, int(self.in_flight_[arm]) - int(count))

    def update(self, arm: int, rewards: ArrayLike) -> None:
        """Record the rewards of pulls of one arm (any order, any delay).

        Parameters
        ----------
        arm : int
        rewards : array_like of shape (k,)
            Rewards in ``[0, b]``.
        """
        arm = self._check_arm(arm)
        r = self._check_rewards(rewards)
        k = r.size
        if k == 0:
            return
        if k == 1:
            mb, m2b = float(r[0]), 0.0
        else:
            mb = float(r.sum() / k)
            m2b = float(np.square(r - mb).sum())
        na = int(self.counts_[arm])
        n = na + k
        ma = float(self.means_[arm])
        d = mb - ma
        self.means_[arm] = ma + d * (k / n)
        self.m2_[arm] = float(self.m2_[arm]) + m2b + d * d * (na * k / n)
        self.counts_[arm] = n
        self.in_flight_[arm] = max(0, int(self.in_flight_[arm]) - k)
        self._refresh_one(arm)
        self._after_update(np.array([arm], dtype=np.int64))

    def update_many(self, arms: ArrayLike, rewards: Sequence[ArrayLike]) -> None:
        """Record a batch: ``rewards[i]`` are the rewards of ``arms[i]`` (arms may repeat).

        Parameters
        ----------
        arms : array_like of int, shape (A,)
        rewards : sequence of A array_likes, the i-th of shape (k_i,)
        """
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
        lengths = np.array([p.size for p in parts], dtype=np.int64)
        flat = self._check_rewards(np.concatenate(parts))
        if flat.size == 0:
            return
        some = lengths > 0
        arms, lengths = arms[some], lengths[some]
        if np.unique(arms).size == arms.size:
            # The usual case (one entry per arm, as actions() hands them out):
            # contiguous segments, no sort over the rewards.
            uniq = arms
            starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
            nb = lengths.astype(np.float64)
            mb = np.add.reduceat(flat, starts) / nb
            dev = flat - np.repeat(mb, lengths)
            m2b = np.add.reduceat(dev * dev, starts)
        else:
            owner = np.repeat(arms, lengths)
            uniq, inv = np.unique(owner, return_inverse=True)
            nb = np.bincount(inv).astype(np.float64)
            mb = np.bincount(inv, weights=flat) / nb
            dev = flat - mb[inv]
            m2b = np.bincount(inv, weights=dev * dev)
        na = self.counts_[uniq].astype(np.float64)
        n = na + nb
        ma = self.means_[uniq]
        d = mb - ma
        self.means_[uniq] = ma + d * (nb / n)
        self.m2_[uniq] = self.m2_[uniq] + m2b + d * d * (na * nb / n)
        nbi = nb.astype(np.int64)
        self.counts_[uniq] += nbi
        self.in_flight_[uniq] = np.maximum(self.in_flight_[uniq] - nbi, 0)
        self._refresh(uniq)
        self._after_update(uniq)

    def _fresh_interval_one(self, arm: int) -> tuple[float, float]:
        """Scalar :meth:`_fresh_intervals` for the one-arm hot path (no numpy overhead)."""
        n = int(self.counts_[arm])
        var = float(self.m2_[arm]) / (n - 1) if n >= 2 else 0.0
        r = self.bernstein.radius_one(n, var)
        mu = float(self.means_[arm])
        b = self.reward_bound
        return min(max(mu - r, 0.0), b), min(max(mu + r, 0.0), b)

    def _refresh_one(self, arm: int) -> None:
        lo, hi = self._fresh_interval_one(arm)
        if self.valid_bounds:
            lo = max(lo, float(self.lower_[arm]))
            hi = min(hi, float(self.upper_[arm]))
            if lo > hi:
                lo = hi = min(max(float(self.means_[arm]), 0.0), self.reward_bound)
        self.lower_[arm] = lo
        self.upper_[arm] = hi

    def _refresh(self, arms: IntArray) -> None:
        lo, hi = self._fresh_intervals(arms)
        if self.valid_bounds:
            # Running intersection: every past interval holds on the same event.
            lo = np.maximum(lo, self.lower_[arms])
            hi = np.minimum(hi, self.upper_[arms])
            crossed = lo > hi  # only on the failure event; keep an honest point
            if crossed.any():
                mid = np.clip(self.means_[arms][crossed], 0.0, self.reward_bound)
                lo[crossed] = mid
                hi[crossed] = mid
        self.lower_[arms] = lo
        self.upper_[arms] = hi

    # --------------------------------------------------------------- answers
    def scores(self, rule: str | None = None) -> FloatArray:
        """Ranking score of every arm under a recommendation rule, shape (K,).

        Inactive arms score ``-inf``; active arms never pulled score -1 under
        ``mean`` (below any reward).
        """
        rule = self.recommend if rule is None else rule
        if rule == "mean":
            s = np.where(self.counts_ > 0, self.means_, -1.0)
        elif rule == "lcb":
            s = self.lower_.copy()
        elif rule == "most_pulled":
            s = self.counts_ + 0.5 * self.means_ / self.reward_bound
        else:
            raise ValidationError("recommend", f"unknown rule {rule!r}")
        return np.where(self.active_, s, -np.inf)

    def recommendation(self, rule: str | None = None) -> int:
        """The arm named now: the certified arm once the confidence target is met, else
        the best arm under ``rule`` (default :attr:`recommend`)."""
        if self.certified_ is not None and rule is None:
            return self.certified_
        s = self.scores(rule)
        i = int(np.argmax(s))
        tied = s == s[i]
        if np.count_nonzero(tied) > 1:  # e.g. all lower bounds still 0: prefer the higher mean
            i = int(np.argmax(np.where(tied, self.means_, -np.inf)))
        return i

    def top_k(self, k: int, rule: str | None = None) -> IntArray:
        """The ``k`` best arms under ``rule``, best first, shape (min(k, K),)."""
        s = self.scores(rule)
        k = min(int(k), self.num_arms)
        if k <= 0:
            return np.empty(0, dtype=np.int64)
        part = np.argpartition(-s, k - 1)[:k] if k < self.num_arms else np.arange(k)
        order = np.lexsort((part, -self.means_[part], -s[part]))
        top = part[order].astype(np.int64)
        rec = self.recommendation(rule)
        if rec in top and top[0] != rec:  # the certified arm (or a tie) comes first
            top = np.concatenate([[rec], top[top != rec]])
        return top

    def intervals(self) -> tuple[FloatArray, FloatArray]:
        """Confidence intervals ``(lower (K,), upper (K,))`` (copies)."""
        return self.lower_.copy(), self.upper_.copy()

    @property
    def has_target(self) -> bool:
        """Whether a confidence target (``epsilon`` or ``epsilon_rel``) was set."""
        return self.epsilon is not None or self.epsilon_rel is not None

    def _certifies(self, arm: int) -> bool:
        if self.num_arms == 1:
            return True
        others = self.upper_.copy()
        others[arm] = -np.inf
        top = float(others.max())
        lo = float(self.lower_[arm])
        if self.epsilon is not None and lo >= top - self.epsilon:
            return True
        return self.epsilon_rel is not None and lo >= (1.0 - self.epsilon_rel) * top

    def confidence_reached(self) -> bool:
        """Whether an arm is certified to meet the confidence target (valid bounds only).

        Checks the recommendation and the arm with the highest lower bound; the
        first that passes becomes :attr:`certified_` and the recommendation.
        """
        if self.certified_ is not None:
            return True
        if not (self.valid_bounds and self.has_target):
            return False
        for arm in dict.fromkeys((self.recommendation(), int(np.argmax(self.lower_)))):
            if self._certifies(arm):
                self.certified_ = arm
                return True
        return False

    @property
    def num_active(self) -> int:
        """Size of the active set."""
        return int(self.active_.sum())

    @property
    def total_pulls(self) -> int:
        """Completed pulls over all arms."""
        return int(self.counts_.sum())

    @property
    def total_in_flight(self) -> int:
        """Pulls handed out and not yet returned."""
        return int(self.in_flight_.sum())

    # -------------------------------------------------------- serialisation
    def params(self) -> dict[str, Any]:
        """Constructor parameters (without the seed), JSON-serialisable."""
        return dict(self._params)

    def snapshot(self) -> dict[str, Any]:
        """Every piece of state as a JSON-serialisable dict (see :meth:`restore`)."""
        state = {
            "counts": self.counts_.tolist(),
            "in_flight": self.in_flight_.tolist(),
            "means": self.means_.tolist(),
            "m2": self.m2_.tolist(),
            "active": self.active_.tolist(),
            "lower": self.lower_.tolist(),
            "upper": self.upper_.tolist(),
            "certified": self.certified_,
            "best_lower": self.best_lower_,
            "rng": self.rng_.bit_generator.state,
        }
        state.update(self._extra_state())
        return {
            "policy": self.name,
            "version": SNAPSHOT_VERSION,
            "num_arms": self.num_arms,
            "reward_bound": self.reward_bound,
            "params": self.params(),
            "state": state,
        }

    @classmethod
    def restore(cls, snapshot: dict[str, Any]) -> Policy:
        """Rebuild a policy from :meth:`snapshot`; it behaves identically from here on."""
        try:
            target = get_policy_class(snapshot["policy"])
            if snapshot.get("version") != SNAPSHOT_VERSION:
                raise ValidationError(
                    "snapshot.version", f"unsupported version {snapshot.get('version')!r}"
                )
            if not issubclass(target, cls):
                raise ValidationError(
                    "snapshot.policy", f"{snapshot['policy']!r} is not a {cls.__name__}"
                )
            obj = target(snapshot["num_arms"], snapshot["reward_bound"], **snapshot["params"])
            st = snapshot["state"]
            K = obj.num_arms
            obj.counts_ = _array(st["counts"], np.int64, K, "counts")
            obj.in_flight_ = _array(st["in_flight"], np.int64, K, "in_flight")
            obj.means_ = _array(st["means"], np.float64, K, "means")
            obj.m2_ = _array(st["m2"], np.float64, K, "m2")
            obj.active_ = _array(st["active"], bool, K, "active")
            obj.lower_ = _array(st["lower"], np.float64, K, "lower")
            obj.upper_ = _array(st["upper"], np.float64, K, "upper")
            obj.certified_ = None if st["certified"] is None else int(st["certified"])
            obj.best_lower_ = float(st["best_lower"])
            rng_state = st["rng"]
            bitgen = getattr(np.random, rng_state["bit_generator"])()
            bitgen.state = rng_state
            obj.rng_ = np.random.Generator(bitgen)
            obj._load_extra_state(st)
        except (KeyError, TypeError, AttributeError) as exc:
            raise ValidationError("snapshot", f"malformed policy snapshot ({exc!r})") from None
        return obj

    # ---------------------------------------------------------------- helpers
    def _check_arm(self, arm: Any) -> int:
        if (
            isinstance(arm, bool)
            or not isinstance(arm, numbers.Integral)
            or not 0 <= arm < self.num_arms
        ):
            raise ValidationError(
                "arm", f"must be an arm index in [0, {self.num_arms}), got {arm!r}"
            )
        return int(arm)

    def _check_rewards(self, rewards: ArrayLike) -> FloatArray:
        r = np.asarray(rewards, dtype=np.float64).ravel()
        if r.size == 0:
            return r
        lo, hi = float(r.min()), float(r.max())
        slack = _REWARD_SLACK * self.reward_bound
        if (
            not (math.isfinite(lo) and math.isfinite(hi))
            or lo < -slack
            or hi > self.reward_bound + slack
        ):
            raise ValidationError(
                "rewards",
                f"must be finite and lie in [0, {self.reward_bound}], got range [{lo}, {hi}]",
            )
        if lo < 0.0 or hi > self.reward_bound:
            r = np.clip(r, 0.0, self.reward_bound)
        return r

    def _virtual(self, arms: IntArray) -> IntArray:
        return self.counts_[arms] + self.in_flight_[arms]

    def _spread(self, arms: IntArray, total: int) -> tuple[IntArray, IntArray]:
        """Water-fill ``total`` pulls over ``arms``, lowest virtual count first.

        The result makes the virtual counts of ``arms`` as even as possible;
        ties are broken at random. Returns ``(arms (A,), counts (A,))``.
        """
        E = arms.size
        if E == 0 or total <= 0:
            return np.empty(0, np.int64), np.empty(0, np.int64)
        v = self._virtual(arms)
        if total == 1:
            low = np.flatnonzero(v == v.min())
            pick = int(low[0]) if low.size == 1 else int(low[self.rng_.integers(low.size)])
            return arms[pick : pick + 1], np.ones(1, np.int64)
        order = np.lexsort((self.rng_.random(E), v))
        vs = v[order]
        level = (total + np.cumsum(vs)) // np.arange(1, E + 1)
        k = int(np.count_nonzero(vs <= level))  # a prefix: see docs/policies.md
        give = int(level[k - 1]) - vs[:k]
        give[: total - int(give.sum())] += 1
        return arms[order[:k]], give

    def _eliminate_dominated(self, touched: IntArray) -> None:
        """Deactivate arms whose upper bound is below the best lower bound (valid bounds).

        Intervals only shrink (running intersection), so unless the best lower
        bound rose, only the arms just updated can have become dominated.
        """
        best = float(self.lower_[touched].max())
        if best > self.best_lower_:
            self.best_lower_ = best
            drop = self.active_ & (self.upper_ < best)
        else:
            drop = np.zeros(self.num_arms, dtype=bool)
            drop[touched] = self.active_[touched] & (self.upper_[touched] < self.best_lower_)
        if drop.any():
            self.active_[drop] = False


def _array(values: Any, dtype: Any, size: int, field: str) -> np.ndarray:
    arr = np.asarray(values, dtype=dtype)
    if arr.shape != (size,):
        raise ValidationError(f"snapshot.state.{field}", f"must have {size} entries")
    return arr


def aggregate(picks: IntArray) -> tuple[IntArray, IntArray]:
    """Distinct arms of a pull list and how often each occurs: ``(arms, counts)``."""
    if picks.size == 1:
        return picks.astype(np.int64), np.ones(1, dtype=np.int64)
    arms, counts = np.unique(picks, return_counts=True)
    return arms.astype(np.int64), counts.astype(np.int64)
