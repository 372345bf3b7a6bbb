"""The coordinator core: one job's asyncio loop between a policy and a sampler.

:class:`Coordinator` keeps up to ``max_in_flight`` batches of at most
``batch_size`` pulls (or, with ``max_batch_size`` set, the sampler's
``preferred_batch_size`` between the two, and with ``batch_growth`` no more than that
multiple of the samples completed) running against a
:class:`~graspbandit.service.sampling.Sampler`,
feeds every batch that comes back (in whatever order) to the policy, asks the
policy for the next batch, and stops on the first of (checked in this order
when several hold at once):

``cancelled``   :meth:`Coordinator.cancel` was called (or the task was cancelled);
``confidence``  the policy certified an arm for its (epsilon, delta) target;
``single_arm``  the active set has one arm left;
``budget``      the job's sample budget is spent (no pull beyond it is asked for);
``deadline``    the wall-clock deadline passed (batches still out are abandoned);
``exhausted``   the policy has nothing left to pull and nothing is in flight;
``failed``      a batch failed ``max_retries + 1`` times (:class:`SamplerError`).

Batch ``i`` is always sampled with ``batch_seed(job_seed, i)``, so a retried
batch returns the same rewards, and a job resumed from :meth:`Coordinator.checkpoint`
re-dispatches its unfinished batches with their original seeds.

With ``JobConfig.overlap_setup``, a sampler with a ``prepare(order, ready)``
coroutine (the local backend, the Ray pool) builds its arms' line distributions
while the job samples: the coordinator sends pulls only for the arms built so
far and parks the others'
(:mod:`~graspbandit.service.availability`).

Subscribers (:meth:`Coordinator.subscribe`) receive :class:`Answer` objects —
the anytime answer — at most every ``snapshot_interval_s`` and always at the
end; :meth:`Coordinator.answer` gives the answer now. Each subscriber holds
only the latest answer: a slow reader misses intermediate ones, it never
slows sampling.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspbandit.service.answers import Answer, ArmSummary, StopReason
from graspbandit.service.availability import ArmSetup
from graspbandit.service.job_config import JobConfig
from graspbandit.service.policies import (
    REWARD_SLACK,
    Policy,
    in_reward_range,
    make_policy,
    restore_policy,
)
from graspbandit.service.sampling import Sampler, SamplerError, batch_seed, policy_seed
from graspbandit.service.subscriptions import Subscription
from graspbandit.workers.errors import ValidationError

__all__ = [
    "Answer",
    "ArmSummary",
    "Coordinator",
    "JobConfig",
    "StopReason",
    "Subscription",
    "make_job_policy",
    "run_job",
]

log = logging.getLogger(__name__)

CHECKPOINT_VERSION = 2
"""Version of :meth:`Coordinator.checkpoint`; 1 (batch pulls under ``counts``) is still read."""


@dataclass
class _Batch:
    index: int
    arms: NDArray[np.int64]  # (A,) distinct arms
    pulls: NDArray[np.int64]  # (A,) pulls of each
    attempt: int = 0
    errors: list[str] = field(default_factory=list)

    @property
    def size(self) -> int:
        """Pulls in the batch."""
        return int(self.pulls.sum())

    def to_dict(self) -> dict[str, Any]:
        return {"batch": self.index, "arms": self.arms.tolist(), "pulls": self.pulls.tolist()}


def make_job_policy(name: str, sampler: Sampler, config: JobConfig, **params: Any) -> Policy:
    """Build policy ``name`` for a job: seeded from the job seed, sized from the sampler.

    A policy that plans around a budget (``sequential_halving``) is given the
    job's budget unless ``params`` sets one.
    """
    params.setdefault("seed", policy_seed(config.seed))
    if name == "sequential_halving" and config.budget is not None:
        params.setdefault("budget", config.budget)
    return make_policy(name, sampler.num_arms, sampler.reward_bound, **params)


class Coordinator:
    """Runs one job: a policy driven against a sampler (see the module docstring).

    Parameters
    ----------
    policy : Policy
    sampler : Sampler
        Must have ``num_arms == policy.num_arms`` and a reward bound no larger
        than the policy's.
    config : JobConfig
    clock : callable
        Monotonic seconds (injectable for tests).
    elapsed_s : float
        Seconds the job already spent before this coordinator runs (the queue,
        the shape fit): counted against ``deadline_s`` and in ``elapsed_s``.
    """

    def __init__(
        self,
        policy: Policy,
        sampler: Sampler,
        config: JobConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        elapsed_s: float = 0.0,
    ) -> None:
        config = JobConfig() if config is None else config
        if sampler.num_arms != policy.num_arms:
            raise ValidationError(
                "sampler", f"has {sampler.num_arms} arms, the policy {policy.num_arms}"
            )
        if sampler.reward_bound > policy.reward_bound * (1 + REWARD_SLACK):
            raise ValidationError(
                "sampler",
                f"reward bound {sampler.reward_bound} exceeds the policy's {policy.reward_bound}",
            )
        targeted = config.stop_on_confidence and policy.has_target and policy.valid_bounds
        if config.budget is None and config.deadline_s is None and not targeted:
            raise ValidationError(
                "job",
                "needs a budget, a deadline or a confidence target "
                "(epsilon/epsilon_rel on a policy with valid bounds)",
            )
        self.policy = policy
        self.sampler = sampler
        self.config = config
        self._clock = clock
        self._next_batch = 0
        self._queued: list[_Batch] = []  # unfinished batches of a checkpoint, to re-send
        self._pending: dict[asyncio.Future[Any], _Batch] = {}
        self._samples = 0
        self._batches = 0
        self._retries = 0
        self._elapsed_before = float(elapsed_s)
        self._started: float | None = None
        self.setup = ArmSetup(policy.num_arms, lambda: self.elapsed_s)
        self.first_batch_s: float | None = None  # elapsed_s when the first batch went out
        self._subscribers: list[Subscription] = []
        self._seq = 0
        self._last_publish = -math.inf
        self._cancel_requested = False
        self._wakeup: asyncio.Event | None = None
        self._running = False
        self.latest: Answer | None = None  # the last answer published
        self.final: Answer | None = None  # the answer at the stop

    # ------------------------------------------------------------ public API
    def subscribe(self) -> Subscription:
        """A new subscription; it first holds the latest answer, if any."""
        sub = Subscription()
        if self.latest is not None:
            sub.offer(self.latest)
        self._subscribers.append(sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        with contextlib.suppress(ValueError):
            self._subscribers.remove(sub)

    def cancel(self) -> None:
        """Ask the job to stop (reason ``cancelled``); call from the job's event loop."""
        self._cancel_requested = True
        if self._wakeup is not None:
            self._wakeup.set()

    @property
    def elapsed_s(self) -> float:
        if self._started is None:
            return self._elapsed_before
        return self._elapsed_before + (self._clock() - self._started)

    @property
    def samples(self) -> int:
        return self._samples

    def answer(self) -> Answer:
        """The anytime answer now: the final one once stopped, else one made from the
        policy's current state (not published; ``seq`` is the last published one's)."""
        if self.final is not None:
            return self.final
        return self._make_answer(None, None, seq=self._seq)

    async def run(self) -> Answer:
        """Run the job to its stop; returns the final answer.

        Raises
        ------
        SamplerError
            A batch failed more than ``max_retries`` times (after the final
            answer, reason ``failed``, was published).
        asyncio.CancelledError
            If the task running this was cancelled (final answer: ``cancelled``).
        """
        if self._running or self.final is not None:
            raise RuntimeError("a Coordinator runs once; resume from a checkpoint instead")
        self._running = True
        self._wakeup = asyncio.Event()
        if self._cancel_requested:
            self._wakeup.set()
        waker = asyncio.ensure_future(self._wakeup.wait())
        self._started = self._clock()
        reason: StopReason | None = None
        error: SamplerError | None = None
        try:
            if self.config.overlap_setup:
                self.setup.start(self.sampler, self.policy, self.config.setup_order)
            self._publish(force=True)
            while True:
                reason = self._stop_reason()
                if reason is not None:
                    break
                self._fill()
                if not self._pending and not self.setup.running:
                    reason = StopReason.EXHAUSTED
                    break
                timeout = None
                if self.config.deadline_s is not None:
                    timeout = max(0.0, self.config.deadline_s - self.elapsed_s)
                setup = self.setup.waiters()  # an arm became ready, the set-up ended
                done, _ = await asyncio.wait(
                    [*self._pending, waker, *setup],
                    timeout=timeout,
                    return_when=asyncio.FIRST_COMPLETED,
                )
                self.setup.after_wait(setup)
                for fut in done:
                    if fut in self._pending:
                        self._complete(fut)
                self._publish()
        except SamplerError as exc:
            reason, error = StopReason.FAILED, exc
        except Exception as exc:  # a bug in a policy or sampler: report it, then re-raise
            await self._abandon()
            await self.setup.stop()
            waker.cancel()
            self._finish(StopReason.FAILED, SamplerError(f"{type(exc).__name__}: {exc}"))
            raise
        except asyncio.CancelledError:
            reason = StopReason.CANCELLED
            await self._abandon()
            await self.setup.stop()
            waker.cancel()
            self._finish(reason, None)
            raise
        await self._abandon()
        await self.setup.stop()
        waker.cancel()
        final = self._finish(reason, error)
        if error is not None:
            raise error
        return final

    def checkpoint(self) -> dict[str, Any]:
        """JSON-serialisable state to resume this job with :meth:`from_checkpoint`.

        Unfinished batches (out now, or abandoned at the stop) are listed so a
        resumed job re-sends them with their seeds; the policy still counts
        them in flight.
        """
        unfinished = sorted([*self._queued, *self._pending.values()], key=lambda b: b.index)
        next_batch = self._next_batch
        parked = self.setup.peek()
        if parked is not None:  # pulls parked for set-up: one more batch, re-sent on resume
            unfinished.append(_Batch(next_batch, *parked))
            next_batch += 1
        return {
            "version": CHECKPOINT_VERSION,
            "config": self.config.to_dict(),
            "policy": self.policy.checkpoint(),
            "next_batch": next_batch,
            "unfinished": [b.to_dict() for b in unfinished],
            "samples": self._samples,
            "batches": self._batches,
            "retries": self._retries,
            "elapsed_s": self.elapsed_s,
            "seq": self._seq,
        }

    @classmethod
    def from_checkpoint(
        cls,
        checkpoint: dict[str, Any],
        sampler: Sampler,
        config: JobConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> Coordinator:
        """Resume a job; ``config`` may change limits (not the seed)."""
        if checkpoint.get("version") not in (1, CHECKPOINT_VERSION):
            raise ValidationError(
                "checkpoint.version", f"unsupported version {checkpoint.get('version')!r}"
            )
        saved = JobConfig(**checkpoint["config"])
        if config is not None and config.seed != saved.seed:
            raise ValidationError("job.seed", "a resumed job keeps its seed")
        coord = cls(restore_policy(checkpoint["policy"]), sampler, config or saved, clock=clock)
        coord._next_batch = int(checkpoint["next_batch"])
        coord._queued = [
            _Batch(
                int(b["batch"]),
                np.asarray(b["arms"], dtype=np.int64),
                np.asarray(b["pulls"] if "pulls" in b else b["counts"], dtype=np.int64),
            )
            for b in checkpoint["unfinished"]
        ]
        coord._samples = int(checkpoint["samples"])
        coord._batches = int(checkpoint["batches"])
        coord._retries = int(checkpoint["retries"])
        coord._elapsed_before = float(checkpoint["elapsed_s"])
        coord._seq = int(checkpoint["seq"])
        return coord

    # ------------------------------------------------------------- internals
    def _stop_reason(self) -> StopReason | None:
        cfg = self.config
        if self._cancel_requested:
            return StopReason.CANCELLED
        if cfg.stop_on_confidence and self.policy.confidence_reached():
            return StopReason.CONFIDENCE
        if cfg.stop_on_single_arm and self.policy.num_active == 1:
            return StopReason.SINGLE_ARM
        if cfg.budget is not None and self._samples >= cfg.budget:
            return StopReason.BUDGET
        if cfg.deadline_s is not None and self.elapsed_s >= cfg.deadline_s:
            return StopReason.DEADLINE
        return None

    def _out(self) -> int:
        return sum(b.size for b in self._pending.values())

    def _fill(self) -> None:
        cfg = self.config
        while len(self._pending) < cfg.max_in_flight:
            if self._queued:
                self._launch(self._queued.pop(0))
                continue
            size = self._batch_size()
            ready = self.setup.take(size)  # parked pulls of arms now ready
            if ready is not None:
                self._launch(_Batch(self._next_batch, *ready))
                self._next_batch += 1
                continue
            if self.setup.saturated(size):
                return
            room = size
            if cfg.budget is not None:
                room = min(room, cfg.budget - self._samples - self._out() - self.setup.parked_pulls)
            if room <= 0:
                return
            acts = self.policy.actions(room)
            if acts.shape[0] == 0:
                return
            arms, pulls = self.setup.park(acts[:, 0].copy(), acts[:, 1].copy())
            if arms.size == 0:
                continue  # all parked; saturated() ends this
            batch = _Batch(self._next_batch, arms, pulls)
            self._next_batch += 1
            self._launch(batch)

    def _batch_size(self) -> int:
        """Pulls of the next batch: ``batch_size``, or the sampler's preferred size clamped
        to ``[batch_size, max_batch_size]`` and, with ``batch_growth``, to
        ``batch_growth`` times the samples completed (never below ``batch_size``)."""
        cfg = self.config
        if cfg.max_batch_size is None:
            return cfg.batch_size
        preferred = self.sampler.preferred_batch_size
        if preferred is None:
            return cfg.batch_size
        size = min(cfg.max_batch_size, max(cfg.batch_size, int(preferred)))
        if cfg.batch_growth is not None:
            size = min(size, max(cfg.batch_size, math.ceil(cfg.batch_growth * self._samples)))
        return size

    def _launch(self, batch: _Batch) -> None:
        if self.first_batch_s is None:
            self.first_batch_s = self.elapsed_s
        seed = batch_seed(self.config.seed, batch.index)
        fut = asyncio.ensure_future(self.sampler.sample(batch.arms, batch.pulls, seed))
        self._pending[fut] = batch

    def _complete(self, fut: asyncio.Future[Any]) -> None:
        batch = self._pending.pop(fut)
        problem: str | None = None
        rewards: list[NDArray[np.float64]] = []
        if fut.cancelled():
            problem = "the sampler cancelled the batch"
        elif fut.exception() is not None:
            exc = fut.exception()
            problem = f"{type(exc).__name__}: {exc}"
        else:
            rewards, problem = self._check(batch, fut.result())
        if problem is None:
            self.policy.update_many(batch.arms, rewards)
            self._samples += batch.size
            self._batches += 1
            return
        batch.errors.append(problem)
        if batch.attempt >= self.config.max_retries:
            raise SamplerError(
                f"batch {batch.index} failed {batch.attempt + 1} time(s): {'; '.join(batch.errors)}"
            )
        batch.attempt += 1
        self._retries += 1
        log.warning(
            "batch %d failed (%s); retry %d with the same seed", batch.index, problem, batch.attempt
        )
        self._launch(batch)

    def _check(self, batch: _Batch, result: Any) -> tuple[list[NDArray[np.float64]], str | None]:
        try:
            rewards = [np.asarray(r, dtype=np.float64).ravel() for r in result]
        except (TypeError, ValueError) as exc:
            return [], f"malformed rewards ({exc})"
        if len(rewards) != batch.arms.size:
            return [], f"{len(rewards)} reward arrays for {batch.arms.size} arms"
        sizes = np.fromiter((r.size for r in rewards), dtype=np.int64, count=len(rewards))
        wrong = np.flatnonzero(sizes != batch.pulls)
        if wrong.size:
            i = int(wrong[0])
            return [], f"arm {int(batch.arms[i])}: {sizes[i]} rewards for {batch.pulls[i]} pulls"
        # One pass over the whole batch; the per-arm search only runs on a bad batch.
        b = self.policy.reward_bound
        flat = np.concatenate(rewards) if rewards else np.empty(0)
        if not in_reward_range(flat, b):
            for arm, r in zip(batch.arms.tolist(), rewards, strict=True):
                if not in_reward_range(r, b):
                    return [], f"arm {arm}: rewards outside [0, {b}]"
        return rewards, None

    async def _abandon(self) -> None:
        futs = list(self._pending)
        for fut in futs:
            fut.cancel()
        if futs:
            await asyncio.gather(*futs, return_exceptions=True)

    def _make_answer(
        self, reason: StopReason | None, error: str | None, seq: int | None = None
    ) -> Answer:
        """An answer from the policy's state; a new ``seq`` unless one is given."""
        p = self.policy

        def summary(arm: int) -> ArmSummary:
            return ArmSummary(
                arm=int(arm),
                mean=float(p.means_[arm]),
                lower=float(p.lower_[arm]),
                upper=float(p.upper_[arm]),
                pulls=int(p.pulls_[arm]),
                active=bool(p.active_[arm]),
                positives=int(p.stats_.positives[arm]),
                fc_pulls=int(p.stats_.fc_pulls[arm]),
            )

        if seq is None:
            self._seq += 1
            seq = self._seq
        best, top = p.recommendation(), p.top_k(self.config.top_k).tolist()
        order = self.config.setup_order
        if order is not None and not p.pulls_.any():  # no evidence yet: the best guess
            best, top = order[0], list(order[: self.config.top_k])
        return Answer(
            seq=seq,
            recommendation=summary(best),
            samples=self._samples,
            in_flight=p.total_in_flight,
            active=p.num_active,
            top_k=tuple(summary(a) for a in top),
            elapsed_s=self.elapsed_s,
            batches=self._batches,
            retries=self._retries,
            stop_reason=reason,
            error=error,
        )

    def _publish(self, force: bool = False) -> None:
        now = self._clock()
        if not force and now - self._last_publish < self.config.snapshot_interval_s:
            return
        self._last_publish = now
        self._offer(self._make_answer(None, None))

    def _offer(self, answer: Answer) -> None:
        self.latest = answer
        for sub in self._subscribers:
            sub.offer(answer)

    def _finish(self, reason: StopReason, error: SamplerError | None) -> Answer:
        # The pending map is now the set of abandoned batches: keep them for checkpoint().
        parked = self.setup.drain()
        if parked is not None:  # pulls that waited for set-up: unfinished too
            self._queued.append(_Batch(self._next_batch, *parked))
            self._next_batch += 1
        self._queued = sorted([*self._queued, *self._pending.values()], key=lambda b: b.index)
        self._pending = {}
        self._elapsed_before = self.elapsed_s
        self._started = None
        self._running = False
        final = self._make_answer(reason, None if error is None else str(error))
        self.final = final
        self._offer(final)
        log.info(
            "job stopped: %s after %d samples, %.3f s", reason.value, self._samples, final.elapsed_s
        )
        return final


async def run_job(policy: Policy, sampler: Sampler, config: JobConfig | None = None) -> Answer:
    """Run one job to its stop and return the final answer."""
    return await Coordinator(policy, sampler, config).run()
