"""The policy protocol: a seeded, serialisable decision object with no I/O.

A :class:`Policy` is asked for pulls (:meth:`Policy.actions`), told what came
back (:meth:`Policy.update`, :meth:`Policy.update_many`) and asked for its
answer (:meth:`Policy.recommendation`, :meth:`Policy.top_k`,
:meth:`Policy.confidence_reached`). It knows nothing of workers, clocks or
networks; the coordinator (:mod:`graspbandit.service.coordinator`) drives it.

State kept per arm (all arrays of shape (K,)):

``stats_``      the reward statistics (:class:`~.stats.ArmStats`), read as
                ``pulls_`` (completed pulls), ``means_`` (mean reward) and
                ``m2_`` (sum of squared deviations, Chan et al.'s pairwise
                merge);
``in_flight_``  pulls handed out by :meth:`actions` and not yet returned;
``active_``     the active set;
``available_``  arms that may be pulled now (all by default; see
                :meth:`Policy.withhold` and :meth:`Policy.make_available`):
                ``actions`` only hands out arms that are active *and*
                available, and the recommendation is among available arms;
``lower_``, ``upper_``  the policy's confidence interval of each arm, from
                :attr:`Policy.bound` (a running intersection when
                ``valid_bounds``).

Pulls in flight count towards an arm's *virtual* pulls (``pulls_ +
in_flight_``), which is what allocation rules spread over, so that parallel
workers asking at the same time do not all pull the same arm. Results may
arrive in any order and at any delay; results for arms nobody asked for are
accepted too (prior data).

:meth:`Policy.checkpoint` returns a JSON-serialisable dict holding every piece
of state, the numpy ``Generator`` state included; :meth:`Policy.restore`
rebuilds a policy whose future behaviour is identical, bit for bit (and reads
the version-1 checkpoints of earlier releases).

Extension points for a new policy (subclass, decorate with :func:`register`):

* ``_select(max_pulls)`` — the allocation rule (required); a policy with an
  initial phase sets :attr:`Policy.n_init` and calls
  :meth:`Policy._initial_pulls` first;
* ``_after_update(arms)`` — eliminations, rounds, stopping state;
* ``bound`` — the :class:`~.bounds.Bound` every interval comes from (set it in
  ``__init__``; default the anytime empirical-Bernstein bound);
* ``_extra_state`` / ``_load_extra_state`` — policy-specific checkpoint state;
* ``in_flight_share`` — the in-flight cap on a batch (:mod:`.inflight`; None: off);
* constructor parameters: keyword-only, each stored on the attribute of the
  same name; :meth:`Policy.params` reads them from the signatures.
"""

from __future__ import annotations

import inspect
import math
import numbers
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspbandit.service.policies.bounds import DEFAULT_EXPONENT, Bound, EmpiricalBernstein
from graspbandit.service.policies.checks import (
    REWARD_SLACK,
    array_field,
    check_float,
    check_int,
    in_reward_range,
)
from graspbandit.service.policies.inflight import cap_in_flight
from graspbandit.service.policies.recommend import RECOMMENDATION_RULES, rule_scores
from graspbandit.service.policies.shrinkage import shrunk_scores
from graspbandit.service.policies.stats import ArmStats
from graspbandit.workers.errors import ValidationError

__all__ = [
    "CHECKPOINT_VERSION",
    "RECOMMENDATION_RULES",
    "REWARD_SLACK",
    "Policy",
    "arm_table",
    "get_policy_class",
    "in_reward_range",
    "make_policy",
    "policy_names",
    "register",
    "restore_policy",
]

CHECKPOINT_VERSION = 2
"""Version of :meth:`Policy.checkpoint`; 1 (pulls under the key ``counts``) is still read."""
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


def restore_policy(checkpoint: dict[str, Any]) -> Policy:
    """Rebuild any policy from :meth:`Policy.checkpoint` output."""
    return Policy.restore(checkpoint)


def arm_table(checkpoint: dict[str, Any]) -> dict[str, list[Any]]:
    """Every arm's ``mean``, ``lower``, ``upper``, ``pulls``, ``active``, ``positives`` and
    ``fc_pulls`` (lists of K) from a :meth:`Policy.checkpoint` of any version, without
    rebuilding the policy."""
    st = checkpoint["state"]
    pulls = st["pulls"] if "pulls" in st else st["counts"]
    zeros = [0] * len(pulls)  # checkpoints from before #15: P(force closure) unknown
    return {
        "mean": st["means"],
        "lower": st["lower"],
        "upper": st["upper"],
        "pulls": pulls,
        "active": st["active"],
        "positives": st.get("positives", zeros),
        "fc_pulls": st.get("fc_pulls", zeros),
    }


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
    default_recommend: ClassVar[str] = "shrunk"
    """Rules that spread pulls evenly over the active set keep ``mean`` (SPEC §6 Batching)."""
    n_init: int = 0
    """Pulls per arm of the initial phase (:meth:`_initial_pulls`); 0: none."""
    in_flight_share: ClassVar[float | None] = 1.0
    """The in-flight cap of :meth:`actions` (:mod:`.inflight`): an arm's pulls in flight
    stay ≤ ``max(1, share · completed pulls)``; None for rules that spread by construction."""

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
        # Every interval's source, in both update paths; a subclass may replace it.
        self.bound: Bound = EmpiricalBernstein(
            self.num_arms, self.reward_bound, self.delta, self.exponent
        )
        K = self.num_arms
        self.rng_ = np.random.default_rng(seed)
        self.stats_ = ArmStats(K)
        self.in_flight_: IntArray = np.zeros(K, dtype=np.int64)
        self.active_: NDArray[np.bool_] = np.ones(K, dtype=bool)
        self.available_: NDArray[np.bool_] = np.ones(K, dtype=bool)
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

    def _extra_state(self) -> dict[str, Any]:
        """Policy-specific state for :meth:`checkpoint` (JSON-serialisable)."""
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
        if max_pulls == 0 or not (self.active_ & self.available_).any():
            return np.empty((0, 2), dtype=np.int64)
        arms, counts = self._select(max_pulls)
        if arms.size > 1:
            keep = counts > 0
            arms, counts = arms[keep], counts[keep]
            if int(counts.sum()) > max_pulls or np.unique(arms).size != arms.size:
                raise AssertionError(f"{self.name}: _select broke its contract")
        elif arms.size == 1 and not 0 < counts[0] <= max_pulls:
            raise AssertionError(f"{self.name}: _select broke its contract")
        if arms.size and not self.available_[arms].all():
            raise AssertionError(f"{self.name}: _select chose an arm that is not available")
        if self.in_flight_share is not None and arms.size and int(counts.sum()) > 1:
            arms, counts = cap_in_flight(self, arms, counts)
        self.in_flight_[arms] += counts
        out = np.empty((arms.size, 2), dtype=np.int64)
        out[:, 0] = arms
        out[:, 1] = counts
        return out

    def withhold(self, arms: ArrayLike) -> None:
        """Mark ``arms`` not yet pullable (e.g. their line set-up is still running).

        Pulls of them already in flight still count when they return, and their
        statistics are kept; :meth:`actions` hands out none until
        :meth:`make_available`, and no recommendation names them meanwhile.
        """
        idx = self._check_arms(arms)
        self.available_[idx] = False
        self._availability_changed()

    def make_available(self, arms: ArrayLike) -> None:
        """Mark ``arms`` pullable from now on (idempotent; every arm is by default)."""
        idx = self._check_arms(arms)
        self.available_[idx] = True
        self._availability_changed()

    def _availability_changed(self) -> None:  # noqa: B027 - optional hook
        """Called after :attr:`available_` changed (cached candidate sets)."""

    def _pullable(self) -> IntArray:
        """Arms that are active and available, ascending, shape (A,)."""
        return np.flatnonzero(self.active_ & self.available_)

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
        self.stats_.add(arm, r)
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
        uniq, added = self.stats_.add_many(arms, lengths, flat)
        self.in_flight_[uniq] = np.maximum(self.in_flight_[uniq] - added, 0)
        self._refresh(uniq)
        self._after_update(uniq)

    # The interval refresh, once: both paths take intervals from ``self.bound``
    # (``interval_one`` is ``intervals`` in scalar maths, for the one-arm hot
    # path), then intersect them with the past ones when the bounds are valid.
    def _refresh_one(self, arm: int) -> None:
        s = self.stats_
        lo, hi = self.bound.interval_one(int(s.pulls[arm]), float(s.means[arm]), float(s.m2[arm]))
        if self.valid_bounds:
            lo = max(lo, float(self.lower_[arm]))
            hi = min(hi, float(self.upper_[arm]))
            if lo > hi:
                lo = hi = min(max(float(self.means_[arm]), 0.0), self.reward_bound)
        self.lower_[arm] = lo
        self.upper_[arm] = hi

    def _refresh(self, arms: IntArray) -> None:
        s = self.stats_
        lo, hi = self.bound.intervals(s.pulls[arms], s.means[arms], s.m2[arms])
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

        Inactive and unavailable arms score ``-inf``; active arms never pulled
        score -1 under ``mean`` (below any reward).
        """
        rule = self.recommend if rule is None else rule
        s = rule_scores(rule, self.pulls_, self.means_, self.m2_, self.lower_, self.reward_bound)
        return np.where(self.active_ & self.available_, s, -np.inf)

    def shrunk_means(self) -> FloatArray:
        """The ``shrunk`` rule's score, shape (K,): :func:`~.shrinkage.shrunk_scores`."""
        return shrunk_scores(self.pulls_, self.means_, self.m2_, self.reward_bound)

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
    def pulls_(self) -> IntArray:
        """Completed pulls per arm, shape (K,) (a view of :attr:`stats_`)."""
        return self.stats_.pulls

    @property
    def means_(self) -> FloatArray:
        """Mean reward per arm, shape (K,) (a view of :attr:`stats_`)."""
        return self.stats_.means

    @property
    def m2_(self) -> FloatArray:
        """Sum of squared deviations per arm, shape (K,) (a view of :attr:`stats_`)."""
        return self.stats_.m2

    def arm_table(self) -> dict[str, list[Any]]:
        """Every arm's ``mean``, ``lower``, ``upper``, ``pulls``, ``active``, ``positives``
        (pulls with Q > 0) and ``fc_pulls`` (pulls counted there) (lists of K)."""
        return {
            "mean": self.means_.tolist(),
            "lower": self.lower_.tolist(),
            "upper": self.upper_.tolist(),
            "pulls": self.pulls_.tolist(),
            "active": self.active_.tolist(),
            "positives": self.stats_.positives.tolist(),
            "fc_pulls": self.stats_.fc_pulls.tolist(),
        }

    @property
    def num_active(self) -> int:
        """Size of the active set."""
        return int(self.active_.sum())

    @property
    def total_pulls(self) -> int:
        """Completed pulls over all arms."""
        return int(self.pulls_.sum())

    @property
    def total_in_flight(self) -> int:
        """Pulls handed out and not yet returned."""
        return int(self.in_flight_.sum())

    # -------------------------------------------------------- serialisation
    @classmethod
    def param_names(cls) -> tuple[str, ...]:
        """Names of the constructor parameters, base class first (without ``seed``).

        Read from the keyword-only parameters of every ``__init__`` in the MRO,
        so a parameter is recorded by declaring it; each must be stored, once
        validated, on the attribute of the same name.
        """
        names: dict[str, None] = {}
        for klass in reversed(cls.__mro__):
            init = klass.__dict__.get("__init__")
            if init is None or not issubclass(klass, Policy):
                continue
            for p in inspect.signature(init).parameters.values():
                if p.kind is p.KEYWORD_ONLY and p.name != "seed":
                    names[p.name] = None
        return tuple(names)

    def params(self) -> dict[str, Any]:
        """Constructor parameters (without the seed), JSON-serialisable."""
        return {name: getattr(self, name) for name in self.param_names()}

    def checkpoint(self) -> dict[str, Any]:
        """Every piece of state as a JSON-serialisable dict (see :meth:`restore`)."""
        state = {
            "pulls": self.pulls_.tolist(),
            "in_flight": self.in_flight_.tolist(),
            "means": self.means_.tolist(),
            "m2": self.m2_.tolist(),
            "positives": self.stats_.positives.tolist(),
            "fc_pulls": self.stats_.fc_pulls.tolist(),
            "active": self.active_.tolist(),
            "available": self.available_.tolist(),
            "lower": self.lower_.tolist(),
            "upper": self.upper_.tolist(),
            "certified": self.certified_,
            "best_lower": self.best_lower_,
            "rng": self.rng_.bit_generator.state,
        }
        state.update(self._extra_state())
        return {
            "policy": self.name,
            "version": CHECKPOINT_VERSION,
            "num_arms": self.num_arms,
            "reward_bound": self.reward_bound,
            "params": self.params(),
            "state": state,
        }

    @classmethod
    def restore(cls, checkpoint: dict[str, Any]) -> Policy:
        """Rebuild a policy from :meth:`checkpoint`; it behaves identically from here on.

        Reads version 2 and the version-1 checkpoints of earlier releases (whose
        state names the pulls ``counts``).
        """
        try:
            target = get_policy_class(checkpoint["policy"])
            version = checkpoint.get("version")
            if version not in (1, CHECKPOINT_VERSION):
                raise ValidationError("checkpoint.version", f"unsupported version {version!r}")
            if not issubclass(target, cls):
                raise ValidationError(
                    "checkpoint.policy", f"{checkpoint['policy']!r} is not a {cls.__name__}"
                )
            obj = target(checkpoint["num_arms"], checkpoint["reward_bound"], **checkpoint["params"])
            st = checkpoint["state"]
            K = obj.num_arms
            pulls = "pulls" if version == CHECKPOINT_VERSION else "counts"
            obj.stats_.pulls = array_field(st[pulls], np.int64, K, pulls)
            obj.in_flight_ = array_field(st["in_flight"], np.int64, K, "in_flight")
            obj.stats_.means = array_field(st["means"], np.float64, K, "means")
            obj.stats_.m2 = array_field(st["m2"], np.float64, K, "m2")
            if "positives" in st:  # else (before #15): counted afresh from here on
                obj.stats_.positives = array_field(st["positives"], np.int64, K, "positives")
                obj.stats_.fc_pulls = array_field(st["fc_pulls"], np.int64, K, "fc_pulls")
            obj.active_ = array_field(st["active"], bool, K, "active")
            if st.get("available") is not None:  # absent before availability (all available)
                obj.available_ = array_field(st["available"], bool, K, "available")
            obj.lower_ = array_field(st["lower"], np.float64, K, "lower")
            obj.upper_ = array_field(st["upper"], np.float64, K, "upper")
            obj.certified_ = None if st["certified"] is None else int(st["certified"])
            obj.best_lower_ = float(st["best_lower"])
            rng_state = st["rng"]
            bitgen = getattr(np.random, rng_state["bit_generator"])()
            bitgen.state = rng_state
            obj.rng_ = np.random.Generator(bitgen)
            obj._load_extra_state(st)
        except (KeyError, TypeError, AttributeError) as exc:
            raise ValidationError("checkpoint", f"malformed policy checkpoint ({exc!r})") from None
        return obj

    # ---------------------------------------------------------------- helpers
    def _check_arms(self, arms: ArrayLike) -> IntArray:
        idx = np.asarray(arms).ravel()
        if idx.size == 0:
            return idx.astype(np.int64)
        if idx.dtype == bool or not np.issubdtype(idx.dtype, np.integer):
            raise ValidationError("arms", "must be integer arm indices")
        if idx.min() < 0 or idx.max() >= self.num_arms:
            raise ValidationError("arms", f"arm indices must lie in [0, {self.num_arms})")
        return idx.astype(np.int64)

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
        if not in_reward_range(r, self.reward_bound):
            raise ValidationError(
                "rewards",
                f"must be finite and lie in [0, {self.reward_bound}], got range [{lo}, {hi}]",
            )
        if lo < 0.0 or hi > self.reward_bound:
            r = np.clip(r, 0.0, self.reward_bound)
        return r

    def _virtual(self, arms: IntArray) -> IntArray:
        return self.pulls_[arms] + self.in_flight_[arms]

    def _initial_pulls(self, act: IntArray, max_pulls: int) -> tuple[IntArray, IntArray]:
        """The shared prologue: pulls bringing the arms ``act`` to :attr:`n_init` virtual pulls.

        At most ``max_pulls``, spread lowest first (:meth:`_spread`); empty once
        every arm of ``act`` has ``n_init`` pulls done or in flight. Returns
        ``(arms (A,), counts (A,))``.
        """
        short = act[self._virtual(act) < self.n_init]
        if not short.size:
            return short, short
        need = int((self.n_init - self._virtual(short)).sum())
        return self._spread(short, min(max_pulls, need))

    def _spread(
        self, arms: IntArray, total: int, virtual: IntArray | None = None
    ) -> tuple[IntArray, IntArray]:
        """Water-fill ``total`` pulls over ``arms``, lowest virtual count first.

        The result makes the virtual counts of ``arms`` (``virtual``, default
        pulls done and in flight) as even as possible; ties are broken at
        random. Returns ``(arms (A,), counts (A,))``.
        """
        E = arms.size
        if E == 0 or total <= 0:
            return np.empty(0, np.int64), np.empty(0, np.int64)
        v = self._virtual(arms) if virtual is None else virtual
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
