"""The pool's decisions, with no Ray and no clock: which pieces go to which actor, when.

:class:`Scheduler` keeps every job's pending pieces and every actor's state
and answers one question, :meth:`Scheduler.next_call`: *actor k has a free
slot — what should its next call carry?* The rules:

- **Slots**: an actor has at most ``max_calls`` calls in flight (one running,
  the rest queued behind it in the actor, so it never idles between calls).
  While a job with shorter calls is open, a job with longer ones leaves every
  actor's last slot to it: a plan's next batch then waits for at most the
  call running, not for a queue of other jobs' calls.
- **Size**: a call carries pieces until their estimated cost reaches its
  budget: the call length of the job that supplies its first piece
  (``target_call_s`` unless the job asked for longer calls) but no more than
  the shortest call length of any job in the pool: while a plan with a short
  deadline is open, a long job's calls are as short as the plan's, so the
  plan's pieces never queue behind long calls — or, when
  little work is waiting, the waiting work split evenly over the free slots
  (never below a quarter of the target) — so one batch is shared by every
  idle actor instead of filling one actor's call. Cost = samples × the
  job's measured seconds per sample + arms to build × its measured build
  seconds per arm (exponentially weighted, per job), so call sizes follow
  the measured sample cost.
- **Affinity**: each block has a *home* actor — rendezvous hashing of
  ``(affinity key, block)`` over the healthy actors, with bounded load (no
  actor gets more than ``ceil(blocks / actors)`` homes) — and a set of actors
  that already ran it. Pieces go to their owners, so an arm's line
  distributions are built in about one actor of the cluster. Jobs with the
  same spec share an affinity key (and the actors' state), so a job re-planning
  the same grasps finds them built. When an actor is unhealthy its blocks get
  new homes among the others; a restarted actor is forgotten as an owner.
- **Stealing**: an actor with nothing of its own may take a piece of a block
  whose owners are all busy (every slot taken) *and* whose least-loaded owner
  has more work queued than the thief needs to build and sample the piece
  plus one call — so a steal happens only when it finishes the piece sooner
  than waiting would. The thief becomes an owner of the block. This keeps
  every core busy when the active set has shrunk to a few arms whose blocks
  live on one actor, or when one actor straggles; the price (a duplicate
  build) is counted.
- **Fairness**: jobs are served round-robin by call: the job that supplied the
  first piece of a call goes to the back of the line. Calls have about the
  same duration, so jobs share the pool's time about equally, and a small job
  submitted behind a large one gets every other call — it finishes first.
"""

from __future__ import annotations

import hashlib
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from graspbandit.workers.pool.pieces import SeedKey

__all__ = ["DEFAULT_BUILD_S", "DEFAULT_SEC_PER_SAMPLE", "PieceTask", "Scheduler"]

DEFAULT_SEC_PER_SAMPLE = 2e-6
"""Prior cost of one sample (two-line grasps, 50 points per line) until measured."""

DEFAULT_BUILD_S = 5e-3
"""Prior cost of building one arm's line distributions until measured."""

_DECAY = 0.7  # weight of the past in the cost estimates, per call
_OVERSHOOT = 1.5  # a call may exceed its budget by this factor to take one more piece
_MIN_SHARE = 0.25  # smallest call budget, as a share of target_call_s


@dataclass(eq=False)
class PieceTask:
    """One piece waiting for, or out on, an actor.

    Attributes
    ----------
    job : str
    request : int
        The batch it belongs to (pool-wide id).
    index : int
        Its position in the batch's piece list.
    block : int
    arms, counts : ndarray of int64, shape (A_p,)
    seed : SeedKey or numpy.random.SeedSequence
        The piece's seed (the pool ships :data:`~graspbandit.workers.pool.pieces.SeedKey`).
    done : bool
        Its rewards were delivered (later copies are discarded).
    sends : int
        Times it was sent to an actor.
    samples : int
        ``counts.sum()``.
    """

    job: str
    request: int
    index: int
    block: int
    arms: NDArray[np.int64]
    counts: NDArray[np.int64]
    seed: SeedKey | np.random.SeedSequence
    done: bool = False
    sends: int = 0

    samples: int = field(init=False)

    def __post_init__(self) -> None:
        # Read many times per call by the scheduler's cost sums: computed once.
        self.samples = int(self.counts.sum())

    @property
    def key(self) -> tuple[int, int]:
        return (self.request, self.index)


@dataclass
class _Cost:
    """Exponentially weighted ratio of seconds to units (samples or arms)."""

    prior: float
    seconds: float = 0.0
    units: float = 0.0

    def add(self, seconds: float, units: float) -> None:
        if units <= 0:
            return
        self.seconds = _DECAY * self.seconds + seconds
        self.units = _DECAY * self.units + units

    @property
    def value(self) -> float:
        return self.seconds / self.units if self.units > 0 else self.prior


@dataclass
class _Actor:
    aid: int
    healthy: bool = True
    max_in_flight: int = 0
    outstanding: deque[float] = field(default_factory=deque)  # estimated s of each call out
    built: dict[str, set[int]] = field(default_factory=dict)  # state -> arms it holds

    @property
    def in_flight(self) -> int:
        return len(self.outstanding)


@dataclass
class _Job:
    job_id: str
    num_blocks: int
    state: str  # what the actors hold for it (shared by jobs with the same spec)
    affinity: str  # what its blocks' homes hash (state and how arms are blocked)
    sample_cost: _Cost
    build_cost: _Cost
    call_s: float  # the call length this job's calls aim at
    pending: list[PieceTask] = field(default_factory=list)


@dataclass
class _Affinity:
    state: str
    num_blocks: int
    owners: dict[int, set[int]] = field(default_factory=dict)  # block -> actors
    homes: list[int] = field(default_factory=list)
    homes_epoch: int = -1


def _budget(target: float, share: float) -> float:
    """Seconds of work for a call: ``target``, or the waiting work's ``share`` per free slot
    when that is less (never below ``_MIN_SHARE`` of the target)."""
    return min(target, max(_MIN_SHARE * target, share))


def _rank(key: str, block: int, aid: int) -> int:
    digest = hashlib.blake2b(f"{key}/{block}/{aid}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


class Scheduler:
    """Pending pieces, actor slots, affinity and fairness (see the module docstring).

    Parameters
    ----------
    target_call_s : float
        Estimated seconds of work per call.
    max_calls : int
        Calls in flight per actor.
    """

    def __init__(self, target_call_s: float = 0.05, max_calls: int = 2) -> None:
        if target_call_s <= 0 or max_calls < 1:
            raise ValueError("target_call_s must be > 0 and max_calls >= 1")
        self.target_call_s = float(target_call_s)
        self.max_calls = int(max_calls)
        self.actors: dict[int, _Actor] = {}
        self.jobs: dict[str, _Job] = {}
        self._affinity: dict[str, _Affinity] = {}
        self._rr: deque[str] = deque()
        self._epoch = 0  # bumps whenever the healthy set changes
        self.sample_cost = _Cost(DEFAULT_SEC_PER_SAMPLE)  # pool-wide, seeds new jobs

    # ------------------------------------------------------------- actors
    def add_actor(self, aid: int) -> None:
        self.actors[aid] = _Actor(aid)
        self._epoch += 1

    def set_healthy(self, aid: int, healthy: bool) -> None:
        actor = self.actors[aid]
        if actor.healthy != healthy:
            actor.healthy = healthy
            self._epoch += 1

    def forget_actor(self, aid: int) -> None:
        """The actor lost its state (restarted or replaced): it owns nothing any more."""
        self.actors[aid].built.clear()
        for aff in self._affinity.values():
            for owners in aff.owners.values():
                owners.discard(aid)

    def forget_state(self, state: str) -> None:
        """The actors dropped a job state: nobody holds or owns any of it."""
        for actor in self.actors.values():
            actor.built.pop(state, None)
        for key in [k for k, a in self._affinity.items() if a.state == state]:
            if any(j.affinity == key for j in self.jobs.values()):
                self._affinity[key].owners.clear()
            else:
                del self._affinity[key]

    def healthy(self) -> list[int]:
        return sorted(a.aid for a in self.actors.values() if a.healthy)

    def free_actors(self) -> list[int]:
        """Healthy actors with a free slot, the least loaded first."""
        free = [a for a in self.actors.values() if a.healthy and a.in_flight < self.max_calls]
        return [a.aid for a in sorted(free, key=lambda a: (a.in_flight, a.aid))]

    def call_finished(self, aid: int) -> None:
        """A call of ``aid`` came back or was lost (an actor runs its calls in order)."""
        actor = self.actors[aid]
        if actor.outstanding:
            actor.outstanding.popleft()

    # --------------------------------------------------------------- jobs
    def add_job(
        self,
        job_id: str,
        num_blocks: int,
        *,
        state: str | None = None,
        affinity: str | None = None,
        call_s: float | None = None,
    ) -> None:
        """Register a job.

        Parameters
        ----------
        num_blocks : int
        state : str or None
            Key of what the actors build for it (default: the job id).
        affinity : str or None
            Key its blocks' homes hash (default: ``state``); jobs that share
            it share their blocks' owners.
        call_s : float or None
            Seconds of work per call for this job (default ``target_call_s``).
            Longer calls cost fewer driver wake-ups per sample; a job with a
            short deadline needs short ones to see results before it ends.
        """
        if call_s is not None and not call_s > 0:
            raise ValueError(f"call_s must be > 0, got {call_s}")
        if job_id in self.jobs:
            raise ValueError(f"job {job_id} is already registered")
        state = job_id if state is None else state
        affinity = state if affinity is None else affinity
        self.jobs[job_id] = _Job(
            job_id,
            int(num_blocks),
            state,
            affinity,
            _Cost(self.sample_cost.value),
            _Cost(DEFAULT_BUILD_S),
            self.target_call_s if call_s is None else float(call_s),
        )
        self._affinity.setdefault(affinity, _Affinity(state, int(num_blocks)))
        self._rr.append(job_id)

    def remove_job(self, job_id: str) -> list[PieceTask]:
        """Forget a job; returns its pieces that were still waiting."""
        job = self.jobs.pop(job_id, None)
        if job is None:
            return []
        self._rr.remove(job_id)
        return job.pending

    def enqueue(self, tasks: list[PieceTask]) -> None:
        for t in tasks:
            self.jobs[t.job].pending.append(t)

    def requeue(self, tasks: list[PieceTask]) -> int:
        """Put lost pieces back at the front of their jobs' queues; returns how many."""
        n = 0
        for t in reversed(tasks):
            job = self.jobs.get(t.job)
            if job is None or t.done:
                continue
            job.pending.insert(0, t)
            n += 1
        return n

    def drop_request(self, job_id: str, request: int) -> None:
        job = self.jobs.get(job_id)
        if job is not None:
            job.pending = [t for t in job.pending if t.request != request]

    def pending_samples(self, job_id: str | None = None) -> int:
        jobs = self.jobs.values() if job_id is None else [self.jobs[job_id]]
        return sum(t.samples for j in jobs for t in j.pending)

    def sec_per_sample(self, job_id: str) -> float:
        return self.jobs[job_id].sample_cost.value

    # ----------------------------------------------------------- affinity
    def home(self, job_id: str, block: int) -> int | None:
        """The home actor of a block (None when no actor is healthy)."""
        key = self.jobs[job_id].affinity
        aff = self._affinity[key]
        if aff.homes_epoch != self._epoch:
            aff.homes = self._assign(key, aff.num_blocks)
            aff.homes_epoch = self._epoch
        return aff.homes[block] if aff.homes else None

    def _assign(self, key: str, num_blocks: int) -> list[int]:
        healthy = self.healthy()
        if not healthy:
            return []
        cap = math.ceil(num_blocks / len(healthy))
        load = dict.fromkeys(healthy, 0)
        homes = []
        for b in range(num_blocks):
            for aid in sorted(healthy, key=lambda a, b=b: _rank(key, b, a), reverse=True):
                if load[aid] < cap:
                    homes.append(aid)
                    load[aid] += 1
                    break
        return homes

    def owners(self, job_id: str, block: int) -> set[int]:
        """Healthy actors a block's pieces may go to without stealing."""
        aff = self._affinity[self.jobs[job_id].affinity]
        out = {a for a in aff.owners.get(block, ()) if self.actors[a].healthy}
        home = self.home(job_id, block)
        if home is not None:
            out.add(home)
        return out

    def add_owner(self, job_id: str, block: int, aid: int) -> None:
        """Record that actor ``aid`` runs (and so builds) a block of this job's state."""
        self._affinity[self.jobs[job_id].affinity].owners.setdefault(block, set()).add(aid)

    # ----------------------------------------------------------- dispatch
    def _cost(self, job: _Job, task: PieceTask, actor: _Actor, planned: set[int]) -> float:
        """Estimated seconds of ``task`` on ``actor``; ``planned`` arms are built by then."""
        built = actor.built.get(job.state, set())
        new = {a for a in task.arms.tolist() if a not in built and a not in planned}
        planned.update(new)
        return task.samples * job.sample_cost.value + len(new) * job.build_cost.value

    def next_call(self, aid: int, *, steal: bool = False) -> list[PieceTask]:
        """Pieces for actor ``aid``'s next call (empty: nothing for it); takes a slot.

        Parameters
        ----------
        steal : bool
            Also take pieces of blocks whose owners are all busy.
        """
        actor = self.actors[aid]
        if not actor.healthy or actor.in_flight >= self.max_calls:
            return []
        share = self._waiting_share()
        cap = min(j.call_s for j in self.jobs.values()) if self.jobs else self.target_call_s
        # The last free slot is kept for the jobs with the shortest calls.
        reserve = self.max_calls > 1 and actor.in_flight >= self.max_calls - 1
        chosen: float | None = None  # the budget, once the call has its first piece
        spent = 0.0
        out: list[PieceTask] = []
        first: str | None = None
        backlog = self._backlogs() if steal else {}
        for job_id in list(self._rr):
            job = self.jobs[job_id]
            if reserve and job.call_s > cap:
                continue
            budget = chosen if chosen is not None else _budget(min(job.call_s, cap), share)
            keep: list[PieceTask] = []
            planned: set[int] = set()
            for t in job.pending:
                if t.done:
                    continue
                if spent >= budget:
                    keep.append(t)
                    continue
                owners = self.owners(job_id, t.block)
                mine = aid in owners
                if not mine and not (
                    steal and all(self.actors[o].in_flight >= self.max_calls for o in owners)
                ):
                    keep.append(t)
                    continue
                trial = set(planned)
                cost = self._cost(job, t, actor, trial)
                if (
                    not mine
                    and min((backlog.get(o, 0.0) for o in owners), default=math.inf)
                    <= cost + budget
                ):
                    keep.append(t)  # its owner gets to it sooner than a steal would
                    continue
                if out and spent + cost > budget * _OVERSHOOT:
                    keep.append(t)
                    continue
                planned = trial
                out.append(t)
                chosen = budget
                spent += cost
                if not mine:
                    share = t.samples * job.sample_cost.value / len(owners)
                    for o in owners:
                        backlog[o] = backlog.get(o, 0.0) - share
                self.add_owner(job_id, t.block, aid)
                if first is None:
                    first = job_id
            job.pending = keep
            if spent >= budget:
                break
        if first is not None:
            self._rr.remove(first)
            self._rr.append(first)
        if out:
            actor.outstanding.append(spent)
            actor.max_in_flight = max(actor.max_in_flight, actor.in_flight)
            for t in out:
                t.sends += 1
        return out

    def _waiting_share(self) -> float:
        """Estimated seconds of waiting work per free call slot."""
        slots = sum(self.max_calls - a.in_flight for a in self.actors.values() if a.healthy)
        waiting = sum(
            t.samples * j.sample_cost.value
            for j in self.jobs.values()
            for t in j.pending
            if not t.done
        )
        return waiting / max(slots, 1)

    def _backlogs(self) -> dict[int, float]:
        """Estimated seconds of work ahead of each healthy actor.

        Its calls out count in full but the running one, which counts half; a
        pending piece is shared evenly among its owners.
        """
        out = {
            a.aid: sum(a.outstanding) - (a.outstanding[0] / 2 if a.outstanding else 0.0)
            for a in self.actors.values()
            if a.healthy
        }
        for job in self.jobs.values():
            for t in job.pending:
                if t.done:
                    continue
                owners = self.owners(job.job_id, t.block)
                if not owners:
                    continue
                share = t.samples * job.sample_cost.value / len(owners)
                for o in owners:
                    out[o] += share
        return out

    def record(
        self,
        aid: int,
        job_id: str,
        *,
        samples: int,
        sample_s: float,
        built_arms: NDArray[np.int64],
        build_s: float,
        served_arms: NDArray[np.int64],
    ) -> None:
        """Learn from a finished call: costs, and which arms the actor now holds."""
        job = self.jobs.get(job_id)
        if job is None:
            return
        job.sample_cost.add(sample_s, samples)
        self.sample_cost.add(sample_s, samples)
        job.build_cost.add(build_s, built_arms.size)
        self.actors[aid].built.setdefault(job.state, set()).update(served_arms.tolist())
