"""What a sampler actor does, as a plain class (the Ray actor is a thin subclass).

:class:`SamplerWorker` holds, per job, a :class:`GraspEvaluator` rebuilt from the
job's :class:`~graspbandit.workers.pool.pieces.JobSpec` on first use and a
least-recently-used set of the arms whose line distributions it keeps, bounded
in bytes (``LineCache.nbytes``). A call runs a list of pieces of one or more
jobs and reports their rewards with the time spent building and sampling.

Evicting arms never changes rewards: a draw depends only on the lines it asks
for and its seed (:func:`graspbandit.workers.lines.sample_contacts`).
"""

from __future__ import annotations

import logging
import os
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspbandit.workers.evaluator import GraspEvaluator, LineCache
from graspbandit.workers.heap import keep_freed_memory, minor_faults, release_freed_memory
from graspbandit.workers.pool.pieces import (
    JobSpec,
    SeedKey,
    pull_piece,
    seed_from_key,
    seed_key,
)

__all__ = [
    "CallReport",
    "JobReport",
    "JobWork",
    "MemoryReport",
    "SamplerWorker",
    "WorkerInfo",
    "rss_bytes",
]

log = logging.getLogger(__name__)

_EVICT_TO = 0.75  # after an eviction the cache holds at most this share of its bound


def _seed_tuple(seed: np.random.SeedSequence | SeedKey) -> SeedKey:
    return seed if isinstance(seed, tuple) else seed_key(seed)


@dataclass(frozen=True)
class JobWork:
    """The pieces of one job in a call, packed into a few arrays (cheap to ship).

    ``spec`` is a :class:`JobSpec` or a one-element list holding its object
    reference (nested, so Ray does not fetch it on every call: the actor
    fetches it only when it does not hold the job yet).

    Attributes
    ----------
    job_id : str
    state : str
        Key under which the actor holds the evaluator and line cache
        (:attr:`JobSpec.state_key`: jobs with the same spec share them).
    spec : JobSpec or list
    keys : ndarray of int64, shape (P, 2)
        Opaque to the actor, echoed back (the driver's request and piece ids).
    offsets : ndarray of int64, shape (P + 1,)
        Piece ``p`` samples entries ``offsets[p]:offsets[p+1]`` of ``arms``/``counts``.
    arms, counts : ndarray of int64, shape (E,)
    seeds : list of SeedKey
        ``(entropy, spawn_key, pool_size)`` of each piece's ``SeedSequence``
        (plain tuples: pickled by the fast path, no per-object reducer).
    """

    job_id: str
    state: str
    spec: Any
    keys: NDArray[np.int64]
    offsets: NDArray[np.int64]
    arms: NDArray[np.int64]
    counts: NDArray[np.int64]
    seeds: list[SeedKey]

    @classmethod
    def pack(
        cls,
        job_id: str,
        spec: Any,
        pieces: list[
            tuple[
                tuple[int, int],
                NDArray[np.int64],
                NDArray[np.int64],
                np.random.SeedSequence | SeedKey,
            ]
        ],
        *,
        state: str | None = None,
    ) -> JobWork:
        """Pack ``(key, arms, counts, seed)`` of each piece (``state`` defaults to the job).

        A seed is a ``SeedSequence`` or its :data:`~graspbandit.workers.pool.pieces.SeedKey`.
        """
        sizes = [len(p[1]) for p in pieces]
        return cls(
            job_id=job_id,
            state=job_id if state is None else state,
            spec=spec,
            keys=np.asarray([p[0] for p in pieces], dtype=np.int64).reshape(-1, 2),
            offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
            arms=(
                np.concatenate([p[1] for p in pieces]).astype(np.int64)
                if pieces
                else np.empty(0, np.int64)
            ),
            counts=(
                np.concatenate([p[2] for p in pieces]).astype(np.int64)
                if pieces
                else np.empty(0, np.int64)
            ),
            seeds=[_seed_tuple(p[3]) for p in pieces],
        )

    def __len__(self) -> int:
        return len(self.seeds)

    def piece(self, p: int) -> tuple[NDArray[np.int64], NDArray[np.int64], np.random.SeedSequence]:
        """Arms, counts and seed of piece ``p``."""
        lo, hi = int(self.offsets[p]), int(self.offsets[p + 1])
        return self.arms[lo:hi], self.counts[lo:hi], seed_from_key(self.seeds[p])

    def split(self, values: NDArray[np.float64]) -> list[list[NDArray[np.float64]]]:
        """Rewards by piece and entry from the flat ``values`` a :class:`JobReport` holds.

        Views into ``values``, cut by plain slicing (``np.split`` costs about
        a microsecond more per entry, and the driver runs this once per call).
        """
        ends = np.cumsum(self.counts).tolist()
        starts = [0, *ends[:-1]] if ends else []
        per_entry = [values[a:b] for a, b in zip(starts, ends, strict=True)]
        offsets = self.offsets.tolist()
        return [per_entry[offsets[p] : offsets[p + 1]] for p in range(len(self))]


@dataclass(frozen=True)
class JobReport:
    """What a call did for one job.

    Attributes
    ----------
    job_id : str
    values : ndarray of float64, shape (sum(counts),)
        Every reward of the job's work, entry after entry, piece after piece
        (one buffer to ship; :meth:`JobWork.split` cuts it up again).
    sample_s, build_s : float
        Seconds spent drawing samples and building line distributions.
    samples : int
    built_arms : ndarray of int64
        Arms whose lines this call built.
    evicted_arms : int
        Arms dropped from the cache by this call.
    cache_bytes : int
        The job's cache after the call.
    """

    job_id: str
    values: NDArray[np.float64]
    sample_s: float
    build_s: float
    samples: int
    built_arms: NDArray[np.int64]
    evicted_arms: int
    cache_bytes: int


@dataclass(frozen=True)
class CallReport:
    """The answer to one call: per-job reports, wall and CPU seconds, who answered.

    ``minor_faults`` counts the page faults of the actor process during the
    call: near zero once a worker is warm (module ``graspbandit.workers.heap``).
    """

    jobs: list[JobReport]
    busy_s: float
    cpu_s: float
    pid: int
    node_id: str
    minor_faults: int = 0


@dataclass(frozen=True)
class WorkerInfo:
    """Who an actor is; ``heap_kept`` says whether its heap thresholds are fixed."""

    pid: int
    node_id: str
    jobs: int
    heap_kept: bool = False


@dataclass(frozen=True)
class MemoryReport:
    """Memory of one actor process.

    Attributes
    ----------
    pid : int
    node_id : str
    rss_bytes : int
        Resident set size of the process.
    cache_bytes : dict of str to int
        Line-distribution cache of each job state held (by state key).
    cached_arms : dict of str to int
    """

    pid: int
    node_id: str
    rss_bytes: int
    cache_bytes: dict[str, int] = field(default_factory=dict)
    cached_arms: dict[str, int] = field(default_factory=dict)


def rss_bytes(pid: int | None = None) -> int:
    """Resident set size of process ``pid`` (default: this one), bytes."""
    pid = os.getpid() if pid is None else pid
    try:
        import psutil

        return int(psutil.Process(pid).memory_info().rss)
    except ImportError:  # pragma: no cover - psutil ships with ray[default]
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    return 0  # pragma: no cover


class _JobCache:
    """One job's evaluator and the LRU order of the arms it has built."""

    def __init__(self, spec: JobSpec, cache_bytes: int) -> None:
        self.evaluator: GraspEvaluator = spec.evaluator()
        self.cache_bytes = cache_bytes
        self.lru: OrderedDict[int, None] = OrderedDict()  # arm ids, least recent first

    def _line_ids(self, arms: list[int]) -> NDArray[np.intp]:
        ev = self.evaluator
        if not arms:
            return np.empty(0, np.intp)
        return np.concatenate(
            [np.arange(ev.line_start[a], ev.line_start[a] + ev.arm_lines[a]) for a in arms]
        ).astype(np.intp)

    def prepare(self, arms: NDArray[np.int64]) -> NDArray[np.int64]:
        """Build the arms of ``arms`` not cached (one batched build); returns them."""
        wanted = np.unique(arms).tolist()
        new = [a for a in wanted if a not in self.lru]
        self.evict(protect=set(wanted), incoming=len(new))
        if new:
            self.evaluator.prepare(np.asarray(new, dtype=np.intp))
        for a in wanted:
            self.lru[a] = None
            self.lru.move_to_end(a)
        return np.asarray(new, dtype=np.int64)

    def evict(self, protect: set[int], incoming: int = 0) -> int:
        """Drop least recently used arms until the cache fits its bound; returns how many."""
        cache = self.evaluator.cache
        if cache.dist is None or not self.lru:
            return 0
        rows = cache.dist.factor.shape[0]
        per_line = cache.nbytes / max(rows, 1)
        ev = self.evaluator
        mean_lines = rows / len(self.lru)
        projected = cache.nbytes + incoming * mean_lines * per_line
        if projected <= self.cache_bytes:
            return 0
        target = _EVICT_TO * self.cache_bytes
        drop: list[int] = []
        for arm in self.lru:
            if projected <= target:
                break
            if arm in protect:
                continue
            drop.append(arm)
            projected -= ev.arm_lines[arm] * per_line
        if not drop:
            return 0
        for arm in drop:
            del self.lru[arm]
        keep = self._line_ids(list(self.lru))
        fresh = LineCache()
        if keep.size:
            fresh.add(keep, cache.dist.take(cache.rows(keep)))
        ev.cache = fresh
        log.debug("evicted %d arms, cache now %d bytes", len(drop), fresh.nbytes)
        return len(drop)


class SamplerWorker:
    """The state and work of one sampler actor (no Ray in here but :meth:`_resolve`).

    Job state (an evaluator and its line cache) is held by *state key*
    (:attr:`JobWork.state`), so jobs with the same spec share it.

    Parameters
    ----------
    cache_bytes : int
        Bound of one state's line-distribution cache, bytes.
    max_jobs : int
        States held at once; the least recently used is dropped beyond it.
    heap_mb : tuple of float or None
        ``(trim, mmap)`` thresholds to fix for this process, MiB
        (:func:`~graspbandit.workers.heap.keep_freed_memory`); None leaves
        glibc's adaptive ones. A process-wide setting: pass it only where the
        worker owns its process (the pool's actors do).
    """

    def __init__(
        self, cache_bytes: int, max_jobs: int = 8, *, heap_mb: tuple[float, float] | None = None
    ) -> None:
        self.cache_bytes = int(cache_bytes)
        self.max_jobs = int(max_jobs)
        self._jobs: OrderedDict[str, _JobCache] = OrderedDict()
        self.heap_kept = keep_freed_memory(*heap_mb) if heap_mb is not None else False

    # -------------------------------------------------------------- hooks
    def _resolve(self, spec: Any) -> JobSpec:
        """The job spec behind ``spec`` (the Ray actor fetches object references)."""
        if isinstance(spec, JobSpec):
            return spec
        raise TypeError(f"cannot resolve a job spec from {type(spec).__name__}")

    def _node_id(self) -> str:
        return "local"

    # --------------------------------------------------------------- API
    def info(self) -> WorkerInfo:
        return WorkerInfo(
            pid=os.getpid(), node_id=self._node_id(), jobs=len(self._jobs), heap_kept=self.heap_kept
        )

    def _job(self, state: str, spec: Any) -> _JobCache:
        job = self._jobs.get(state)
        if job is None:
            job = _JobCache(self._resolve(spec), self.cache_bytes)
            self._jobs[state] = job
            while len(self._jobs) > self.max_jobs:
                old = self._jobs.popitem(last=False)[0]  # the state itself is freed here
                log.info("dropped job state %s (more than %d held)", old, self.max_jobs)
                self._released()
        self._jobs.move_to_end(state)
        return job

    def run(self, work: list[JobWork]) -> CallReport:
        """Sample every piece of ``work``; rewards come back in the pieces' order."""
        t0 = time.perf_counter()
        c0 = time.process_time()
        f0 = minor_faults()
        reports = []
        for jw in work:
            job = self._job(jw.state, jw.spec)
            tb = time.perf_counter()
            held = len(job.lru)
            built = job.prepare(jw.arms)
            evicted = max(0, held + built.size - len(job.lru))
            ts = time.perf_counter()
            parts: list[NDArray[np.float64]] = []
            for p in range(len(jw)):
                arms, counts, seed = jw.piece(p)
                parts.extend(pull_piece(job.evaluator, arms, counts, seed))
            te = time.perf_counter()
            reports.append(
                JobReport(
                    job_id=jw.job_id,
                    values=np.concatenate(parts) if parts else np.empty(0),
                    sample_s=te - ts,
                    build_s=ts - tb,
                    samples=int(jw.counts.sum()),
                    built_arms=built,
                    evicted_arms=evicted,
                    cache_bytes=job.evaluator.cache.nbytes,
                )
            )
        return CallReport(
            jobs=reports,
            busy_s=time.perf_counter() - t0,
            cpu_s=time.process_time() - c0,
            pid=os.getpid(),
            node_id=self._node_id(),
            minor_faults=minor_faults() - f0,
        )

    def end_job(self, state: str) -> bool:
        """Drop a job state (by state key); returns whether it was held."""
        held = self._jobs.pop(state, None) is not None
        if held:
            self._released()
        return held

    def _released(self) -> None:
        """A job state went: hand its freed memory back (the heap would keep it)."""
        if self.heap_kept:
            release_freed_memory()

    def memory(self) -> MemoryReport:
        return MemoryReport(
            pid=os.getpid(),
            node_id=self._node_id(),
            rss_bytes=rss_bytes(),
            cache_bytes={j: c.evaluator.cache.nbytes for j, c in self._jobs.items()},
            cached_arms={j: len(c.lru) for j, c in self._jobs.items()},
        )
