"""The pool's counting: actors' work, jobs' deliveries, open batches, lost calls.

:class:`Ledger` is the bookkeeping of :class:`~graspbandit.workers.pool.pool.SamplerPool`
without its Ray shell: what each actor slot completed, what each job was
delivered, which batch requests are open and which of their pieces came back.
The pool tells it what happened (a call answered, a call was lost, a batch was
submitted or abandoned) and it says which batches are complete. It is where
"every piece is delivered exactly once" is decided: a piece that comes back
for a batch already complete, failed or abandoned, or a second time, is
discarded and counted.

No Ray, no event loop: a batch's future is anything with ``done``,
``set_result`` and ``set_exception`` (an ``asyncio.Future`` in the pool), and
the clock is handed in.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from graspbandit.workers.pool.pieces import Piece
from graspbandit.workers.pool.scheduler import PieceTask
from graspbandit.workers.pool.stats import ActorStats, JobStats, PoolStats
from graspbandit.workers.pool.worker import CallReport, JobReport

__all__ = ["ActorCounters", "BatchFuture", "JobCounters", "Ledger", "Request"]


class BatchFuture(Protocol):
    """Where a batch's rewards go (``asyncio.Future`` in the pool)."""

    def done(self) -> bool: ...

    def set_result(self, result: Any, /) -> None: ...

    def set_exception(self, exception: BaseException, /) -> None: ...


@dataclass
class ActorCounters:
    """What one actor slot completed, and who holds the slot now."""

    aid: int
    pid: int = -1
    node_id: str = ""
    calls: int = 0
    pieces: int = 0
    samples: int = 0
    busy_s: float = 0.0
    cpu_s: float = 0.0
    minor_faults: int = 0
    restarts: int = 0


@dataclass
class JobCounters:
    """What the pool did for one open job (read out as :class:`JobStats`)."""

    samples: int = 0
    batches: int = 0
    pieces: int = 0
    calls: int = 0
    resent: int = 0
    duplicates: int = 0
    sample_s: float = 0.0
    build_s: float = 0.0
    first_submit: float | None = None
    first_result: float | None = None
    last_result: float | None = None
    busy_by_actor: dict[int, float] = field(default_factory=dict)  # actor seconds, by slot
    samples_by_node: dict[str, int] = field(default_factory=dict)  # delivered samples, by node
    arm_to_builds: dict[int, int] = field(default_factory=dict)  # times each arm was built
    requests: set[int] = field(default_factory=set)  # ids of its open batches


@dataclass
class Request:
    """One open batch: its pieces and the rewards of those that came back.

    Attributes
    ----------
    rid : int
        Pool-wide id (:attr:`PieceTask.request`).
    job_id : str
    num_entries : int
        Entries of the batch (``A``).
    pieces : list of Piece
        As :func:`~graspbandit.workers.pool.pieces.plan_pieces` cut it.
    future : BatchFuture
    results : list
        ``results[p]``: piece ``p``'s rewards by entry, None until delivered.
    remaining : int
        Pieces not delivered yet.
    samples : int
        Samples of the whole batch.
    """

    rid: int
    job_id: str
    num_entries: int
    pieces: list[Piece]
    future: BatchFuture
    results: list[list[NDArray[np.float64]] | None]
    remaining: int
    samples: int


class Ledger:
    """The counters of one pool (see the module docstring).

    Parameters
    ----------
    clock : callable, default=time.monotonic
        Seconds, for the pool's and the jobs' wall times.
    """

    def __init__(self, *, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self.started = clock()
        self.lost_calls = 0
        self.resent_pieces = 0
        self.discarded_pieces = 0
        self._actors: list[ActorCounters] = []  # indexed by slot (aid)
        self._job_to_counters: dict[str, JobCounters] = {}  # get an open job's counters
        self._rid_to_request: dict[int, Request] = {}  # get an open batch from its id
        self._rids = itertools.count()

    # -------------------------------------------------------------- actors
    def add_actor(self, aid: int, pid: int, node_id: str) -> None:
        """Slot ``aid`` (the next one) is held by process ``pid``."""
        if aid != len(self._actors):
            raise ValueError(f"actor slots are added in order: expected {len(self._actors)}")
        self._actors.append(ActorCounters(aid, pid, node_id))

    def actor(self, aid: int) -> ActorCounters:
        return self._actors[aid]

    def answered(self, aid: int, pid: int, node_id: str) -> bool:
        """Slot ``aid`` answered from ``pid``; True if that is a new incarnation.

        A new process counts a restart: whatever the old one had built is gone.
        """
        a = self._actors[aid]
        a.node_id = node_id
        if pid == a.pid:
            return False
        a.restarts += 1
        a.pid = pid
        return True

    def count_call(self, aid: int, report: CallReport) -> None:
        """Slot ``aid`` completed a call (its pieces are counted by :meth:`deliver`)."""
        a = self._actors[aid]
        a.calls += 1
        a.busy_s += report.busy_s
        a.cpu_s += report.cpu_s
        a.minor_faults += report.minor_faults

    # ---------------------------------------------------------------- jobs
    def open_job(self, job_id: str) -> None:
        if job_id in self._job_to_counters:
            raise ValueError(f"job {job_id} is already open")
        self._job_to_counters[job_id] = JobCounters()

    def is_open(self, job_id: str) -> bool:
        return job_id in self._job_to_counters

    def end_job(self, job_id: str) -> list[Request]:
        """Forget job ``job_id``; returns its open batches (now forgotten too)."""
        counters = self._job_to_counters.pop(job_id, None)
        if counters is None:
            return []
        return [r for rid in counters.requests if (r := self._rid_to_request.pop(rid, None))]

    # ------------------------------------------------------------- batches
    def submit(
        self, job_id: str, num_entries: int, pieces: list[Piece], future: BatchFuture
    ) -> Request:
        """Open a batch of job ``job_id`` cut into ``pieces``; its id is ``rid``."""
        counters = self._job_to_counters[job_id]
        req = Request(
            rid=next(self._rids),
            job_id=job_id,
            num_entries=num_entries,
            pieces=pieces,
            future=future,
            results=[None] * len(pieces),
            remaining=len(pieces),
            samples=sum(p.samples for p in pieces),
        )
        self._rid_to_request[req.rid] = req
        counters.requests.add(req.rid)
        if counters.first_submit is None:
            counters.first_submit = self._clock()
        return req

    def finish(self, rid: int) -> None:
        """Batch ``rid`` is done, failed or abandoned: later pieces of it are discarded."""
        req = self._rid_to_request.pop(rid, None)
        if req is not None and (counters := self._job_to_counters.get(req.job_id)) is not None:
            counters.requests.discard(rid)

    def open_requests(self, tasks: Iterable[PieceTask]) -> list[Request]:
        """The open batches ``tasks`` belong to, each once."""
        rids = dict.fromkeys(t.request for t in tasks)
        return [r for rid in rids if (r := self._rid_to_request.get(rid)) is not None]

    def resendable(self, tasks: Iterable[PieceTask]) -> list[PieceTask]:
        """Of a lost call's ``tasks``, those still wanted (not delivered, batch open)."""
        return [t for t in tasks if not t.done and t.request in self._rid_to_request]

    def count_lost(self, resent: Iterable[PieceTask], requeued: int) -> None:
        """A call was lost; ``resent`` of its pieces went back, ``requeued`` of them queued."""
        self.lost_calls += 1
        self.resent_pieces += requeued
        for t in resent:
            counters = self._job_to_counters.get(t.job)
            if counters is not None:
                counters.resent += 1

    def deliver(
        self,
        aid: int,
        node_id: str,
        tasks: list[PieceTask],
        report: JobReport,
        rewards: list[list[NDArray[np.float64]]],
    ) -> list[Request]:
        """One job's part of a call came back: ``rewards[i]`` are ``tasks[i]``'s.

        Counts the work and keeps each piece's rewards the first time they
        arrive for an open batch; returns the batches this completed (their
        ``results`` all set; the caller assembles them and settles the future).
        """
        a = self._actors[aid]
        a.pieces += len(tasks)
        a.samples += report.samples
        c = self._job_to_counters.get(report.job_id)
        if c is None:  # the job ended while the call was out
            self.discarded_pieces += len(tasks)
            return []
        c.calls += 1
        c.sample_s += report.sample_s
        c.build_s += report.build_s
        c.busy_by_actor[aid] = c.busy_by_actor.get(aid, 0.0) + report.sample_s + report.build_s
        for arm in report.built_arms.tolist():
            c.arm_to_builds[arm] = c.arm_to_builds.get(arm, 0) + 1
        complete = []
        for task, got in zip(tasks, rewards, strict=True):
            req = self._rid_to_request.get(task.request)
            if req is None or req.remaining == 0 or req.future.done():  # closed or complete
                self.discarded_pieces += 1
                continue
            if req.results[task.index] is not None:
                c.duplicates += 1
                self.discarded_pieces += 1
                continue
            req.results[task.index] = got
            req.remaining -= 1
            task.done = True
            c.pieces += 1
            c.samples_by_node[node_id] = c.samples_by_node.get(node_id, 0) + task.samples
            if req.remaining == 0:
                now = self._clock()
                c.samples += req.samples
                c.batches += 1
                if c.first_result is None:
                    c.first_result = now
                c.last_result = now
                complete.append(req)
        return complete

    # ---------------------------------------------------------- statistics
    def job_stats(self, job_id: str, *, spec_bytes: int, state_key: str) -> JobStats:
        """Open job ``job_id``'s statistics (``KeyError`` if it is not open)."""
        c = self._job_to_counters[job_id]
        builds = sum(c.arm_to_builds.values())
        start = c.first_submit
        first = None if c.first_result is None or start is None else c.first_result - start
        wall = None if c.last_result is None or start is None else c.last_result - start
        return JobStats(
            job_id=job_id,
            samples=c.samples,
            batches=c.batches,
            pieces=c.pieces,
            calls=c.calls,
            resent_pieces=c.resent,
            duplicate_pieces=c.duplicates,
            arms_built=len(c.arm_to_builds),
            builds=builds,
            duplicate_build_ratio=builds / len(c.arm_to_builds) if c.arm_to_builds else 1.0,
            sample_s=c.sample_s,
            build_s=c.build_s,
            busy_by_actor=dict(c.busy_by_actor),
            samples_by_node=dict(c.samples_by_node),
            first_result_s=first,
            wall_s=wall,
            spec_bytes=spec_bytes,
            state_key=state_key,
        )

    def pool_stats(
        self, healthy: Mapping[int, bool], max_in_flight: Mapping[int, int]
    ) -> PoolStats:
        """The pool's statistics; ``healthy`` and ``max_in_flight`` by slot, from the scheduler."""
        return PoolStats(
            actors=tuple(
                ActorStats(
                    aid=a.aid,
                    pid=a.pid,
                    node_id=a.node_id,
                    healthy=healthy[a.aid],
                    calls=a.calls,
                    pieces=a.pieces,
                    samples=a.samples,
                    busy_s=a.busy_s,
                    cpu_s=a.cpu_s,
                    restarts=a.restarts,
                    max_in_flight=max_in_flight[a.aid],
                    minor_faults=a.minor_faults,
                )
                for a in self._actors
            ),
            wall_s=self._clock() - self.started,
            lost_calls=self.lost_calls,
            resent_pieces=self.resent_pieces,
            discarded_pieces=self.discarded_pieces,
        )
