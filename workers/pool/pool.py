"""The Ray actor pool: :class:`SamplerPool` (shared) and :class:`RaySampler` (one job).

A :class:`SamplerPool` owns N sampler actors (``num_cpus=1`` each, restarted
on death) and one :class:`~graspbandit.workers.pool.scheduler.Scheduler`. A job
is opened with :meth:`SamplerPool.open_job`: its
:class:`~graspbandit.workers.pool.pieces.JobSpec` (the fitted GPIS, the plans
and the quality parameters) is put into the object store once — once per
distinct spec: jobs with the same spec (a robot re-planning the same grasps)
share it, and the actors' evaluators and line caches with it; a spec no job
uses any more is dropped from the actors ``retain_s`` later — and a
:class:`RaySampler` — the coordinator's
:class:`~graspbandit.service.sampling.Sampler` — is returned. Each batch the
coordinator sends is cut into pieces (:func:`~graspbandit.workers.pool.pieces.plan_pieces`),
the pieces are packed into actor calls by the scheduler, and the batch's
future resolves when its last piece is back.

Faults: a call that fails because its actor died or became unreachable
(``RayActorError``), or that does not come back within ``call_timeout_s``, is
*lost*: its pieces go back to the front of the queue and run on whichever
actor is healthy, with the same seeds, so the rewards are the same. The actor
is left out until a probe call answers (Ray restarts it; a permanently dead
actor is replaced). A piece delivered twice is counted once. The coordinator
never sees the fault, only the time it cost.

All of this runs on the asyncio event loop of the caller; a pool serves one
event loop at a time.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import pickle
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import ray
from numpy.typing import ArrayLike, NDArray
from ray.exceptions import ActorDiedError, RayActorError

from graspbandit.workers.errors import GraspBanditError, ValidationError
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.pool.pieces import (
    DEFAULT_PIECE_SAMPLES,
    JobSpec,
    assemble,
    piece_seed_key,
    plan_pieces,
)
from graspbandit.workers.pool.scheduler import PieceTask, Scheduler
from graspbandit.workers.pool.settings import PoolSettings, connect
from graspbandit.workers.pool.worker import (
    CallReport,
    JobWork,
    MemoryReport,
    SamplerWorker,
    WorkerInfo,
)

__all__ = [
    "ActorStats",
    "JobStats",
    "PoolError",
    "PoolStats",
    "RaySampler",
    "SamplerPool",
    "suggested_batch",
]

log = logging.getLogger(__name__)

_PROBE_BACKOFF_S = (0.05, 2.0)


class PoolError(GraspBanditError, RuntimeError):
    """A batch the pool cannot sample (the job ended, the pool closed, a worker error)."""


class SamplerActor(SamplerWorker):
    """The Ray actor: a :class:`SamplerWorker` that fetches specs from the object store."""

    def _resolve(self, spec: Any) -> JobSpec:
        if isinstance(spec, list) and len(spec) == 1 and isinstance(spec[0], ray.ObjectRef):
            spec = ray.get(spec[0])
        return super()._resolve(spec)

    def _node_id(self) -> str:
        return ray.get_runtime_context().get_node_id()


_RemoteActor = ray.remote(SamplerActor)


# ------------------------------------------------------------------ statistics
@dataclass(frozen=True)
class ActorStats:
    """One actor slot of the pool.

    Attributes
    ----------
    aid : int
        Slot index (stable across restarts and replacements).
    pid : int
        Process of the current incarnation.
    node_id : str
    healthy : bool
    calls, pieces, samples : int
        Completed by this slot.
    busy_s : float
        Seconds the actor spent in calls (building and sampling), as it measured.
    cpu_s : float
        CPU seconds of the actor process in those calls (less than ``busy_s``
        when other processes took its core).
    minor_faults : int
        Page faults of the actor process in those calls (near zero when its
        heap keeps freed buffers: ``PoolSettings.heap_trim_mb``).
    restarts : int
        Incarnations after the first (Ray restarts and replacements).
    max_in_flight : int
        Most calls it had out at once.
    """

    aid: int
    pid: int
    node_id: str
    healthy: bool
    calls: int
    pieces: int
    samples: int
    busy_s: float
    cpu_s: float
    restarts: int
    max_in_flight: int
    minor_faults: int = 0


@dataclass(frozen=True)
class PoolStats:
    """The pool at one moment.

    Attributes
    ----------
    actors : tuple of ActorStats
    wall_s : float
        Seconds since the pool started.
    lost_calls : int
        Calls that failed or timed out (their pieces were re-sent).
    resent_pieces : int
    discarded_pieces : int
        Results that came back for pieces already delivered or abandoned.
    """

    actors: tuple[ActorStats, ...]
    wall_s: float
    lost_calls: int
    resent_pieces: int
    discarded_pieces: int

    def utilisation(self, since: PoolStats | None = None) -> list[float]:
        """Busy share of each actor since ``since`` (default: since the pool started)."""
        wall = self.wall_s - (since.wall_s if since is not None else 0.0)
        before = {a.aid: a.busy_s for a in since.actors} if since is not None else {}
        return [
            (a.busy_s - before.get(a.aid, 0.0)) / wall if wall > 0 else 0.0 for a in self.actors
        ]


@dataclass
class _JobCounters:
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
    busy_by_actor: dict[int, float] = field(default_factory=dict)
    samples_by_node: dict[str, int] = field(default_factory=dict)
    builds: dict[int, int] = field(default_factory=dict)  # arm -> times built


@dataclass(frozen=True)
class JobStats:
    """What the pool did for one job.

    Attributes
    ----------
    samples, batches, pieces : int
        Delivered to the coordinator (each exactly once).
    resent_pieces : int
        Pieces sent again after a lost call.
    duplicate_pieces : int
        Results discarded because the piece was already delivered.
    arms_built : int
        Distinct arms whose line distributions were built somewhere.
    builds : int
        Arm builds over all actors (a rebuild after an eviction or a restart counts).
    duplicate_build_ratio : float
        ``builds / arms_built``: 1 means every arm's set-up was paid once in the cluster.
    sample_s, build_s : float
        Actor seconds spent sampling and building for this job.
    busy_by_actor : dict of int to float
        Actor seconds per slot.
    samples_by_node : dict of str to int
    first_result_s : float or None
        From the first batch submitted to the first batch delivered.
    wall_s : float or None
        From the first batch submitted to the last delivered.
    spec_bytes : int
        Pickled size of the job spec (what each actor holds besides its cache).
    state_key : str
        The actors hold this job's evaluator and line cache under this key
        (shared with every open job with the same spec).
    """

    job_id: str
    samples: int
    batches: int
    pieces: int
    calls: int
    resent_pieces: int
    duplicate_pieces: int
    arms_built: int
    builds: int
    duplicate_build_ratio: float
    sample_s: float
    build_s: float
    busy_by_actor: dict[int, float]
    samples_by_node: dict[str, int]
    first_result_s: float | None
    wall_s: float | None
    spec_bytes: int
    state_key: str

    def utilisation(self, num_actors: int) -> float:
        """Share of ``num_actors`` actors' time this job kept busy over its wall time."""
        if not self.wall_s:
            return 0.0
        return (self.sample_s + self.build_s) / (num_actors * self.wall_s)


# -------------------------------------------------------------------- internals
@dataclass
class _Slot:
    aid: int
    handle: Any
    pid: int = -1
    node_id: str = ""
    calls: int = 0
    pieces: int = 0
    samples: int = 0
    busy_s: float = 0.0
    cpu_s: float = 0.0
    minor_faults: int = 0
    restarts: int = 0
    probing: bool = False
    generation: int = 0  # bumps when the actor is replaced by a new one


@dataclass
class _State:
    """One distinct spec on the pool: its object reference and the jobs using it."""

    key: str
    ref: Any
    spec_bytes: int
    jobs: set[str] = field(default_factory=set)
    idle_since: float | None = None
    retain_s: float = 0.0


@dataclass
class _PoolJob:
    job_id: str
    spec: JobSpec
    state: _State
    counters: _JobCounters = field(default_factory=_JobCounters)
    requests: set[int] = field(default_factory=set)

    @property
    def ref(self) -> Any:
        return self.state.ref


@dataclass
class _Request:
    rid: int
    job_id: str
    num_entries: int
    pieces: list[Any]
    tasks: list[PieceTask]
    future: asyncio.Future[list[NDArray[np.float64]]]
    results: list[list[NDArray[np.float64]] | None]
    remaining: int

    @property
    def samples(self) -> int:
        return sum(t.samples for t in self.tasks)


class SamplerPool:
    """N sampler actors shared by every job of this process (see the module docstring).

    Parameters
    ----------
    settings : PoolSettings or None
        Default: read from the environment (``GRASPBANDIT_RAY_*``).
    num_actors : int or None
        Overrides ``settings.num_actors``.

    Notes
    -----
    Connects to Ray if this process is not connected yet (:func:`connect`) and
    blocks until every actor answered (a few seconds on a cold cluster).
    """

    def __init__(
        self, settings: PoolSettings | None = None, *, num_actors: int | None = None
    ) -> None:
        self.settings = PoolSettings() if settings is None else settings
        connect(self.settings)
        n = num_actors or self.settings.num_actors or self._default_size()
        self.scheduler = Scheduler(self.settings.target_call_s, self.settings.max_calls_per_actor)
        self._slots = [_Slot(aid, self._spawn()) for aid in range(n)]
        try:
            infos: list[WorkerInfo] = ray.get(
                [s.handle.info.remote() for s in self._slots], timeout=self.settings.start_timeout_s
            )
        except ray.exceptions.GetTimeoutError:
            for slot in self._slots:
                with contextlib.suppress(Exception):
                    ray.kill(slot.handle, no_restart=True)
            raise PoolError(
                f"{n} sampler actors did not start within "
                f"{self.settings.start_timeout_s} s; the cluster has "
                f"{ray.available_resources()} free"
            ) from None
        for slot, info in zip(self._slots, infos, strict=True):
            slot.pid, slot.node_id = info.pid, info.node_id
            self.scheduler.add_actor(slot.aid)
        unkept = sum(not i.heap_kept for i in infos)
        if self.settings.heap_thresholds_mb is not None and unkept:
            log.warning(
                "%d of %d sampler actors could not fix their heap thresholds "
                "(not glibc?): they may re-fault their buffers on every piece",
                unkept,
                n,
            )
        self._jobs: dict[str, _PoolJob] = {}
        self._states: dict[str, _State] = {}
        self._requests: dict[int, _Request] = {}
        self._rids = itertools.count()
        self._tasks: set[asyncio.Future[Any]] = set()
        self._started = time.monotonic()
        self._lost_calls = 0
        self._resent = 0
        self._discarded = 0
        self._closed = False
        log.info(
            "sampler pool up: %d actors on %d node(s)", n, len({s.node_id for s in self._slots})
        )

    # ----------------------------------------------------------- lifecycle
    def _default_size(self) -> int:
        cpus = float(ray.cluster_resources().get("CPU", 1.0))
        per = self.settings.actor_cpus
        return max(1, int(cpus // per) if per > 0 else int(cpus))

    def _spawn(self) -> Any:
        s = self.settings
        return _RemoteActor.options(
            num_cpus=s.actor_cpus,
            resources=dict(s.actor_resources) or None,
            max_restarts=-1,
            max_task_retries=s.task_retries,
            scheduling_strategy="SPREAD" if s.spread else "DEFAULT",
            runtime_env={"env_vars": s.actor_env()},
            enable_task_events=s.task_events,
        ).remote(s.cache_bytes, s.max_jobs_per_actor, heap_mb=s.heap_thresholds_mb)

    @property
    def num_actors(self) -> int:
        return len(self._slots)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """End every job, stop the background tasks and kill the actors."""
        if self._closed:
            return
        for job_id in list(self._jobs):
            self.end_job(job_id)
        self.release_idle(older_than_s=0.0)
        self._closed = True
        for t in list(self._tasks):
            t.cancel()
        for slot in self._slots:
            with contextlib.suppress(Exception):
                ray.kill(slot.handle, no_restart=True)
        log.info("sampler pool closed")

    def __enter__(self) -> SamplerPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- jobs
    def open_job(
        self,
        job: GraspEvaluator | JobSpec,
        *,
        job_id: str | None = None,
        block_arms: int | None = None,
        piece_samples: int = DEFAULT_PIECE_SAMPLES,
        retain_s: float | None = None,
        deadline_s: float | None = None,
    ) -> RaySampler:
        """Register a job and put its spec into the object store (once per distinct spec).

        Parameters
        ----------
        job : GraspEvaluator or JobSpec
            The job's arms (an evaluator's line cache is not shipped).
        job_id : str or None
            Default: a fresh random id.
        block_arms, piece_samples : int
            How batches are cut (:mod:`~graspbandit.workers.pool.pieces`);
            ignored when ``job`` is a :class:`JobSpec`.
        retain_s : float or None
            How long the actors keep this spec's state once no open job uses it
            (default ``settings.retain_s``; 0 drops it when the job ends; the
            longest asked by any job that used the state applies).
        deadline_s : float or None
            The job's deadline: its calls aim at
            :meth:`PoolSettings.call_s_for` of it (``target_call_s`` for None),
            longer for jobs with time to spare (fewer wake-ups per sample).
        """
        if self._closed:
            raise PoolError("the pool is closed")
        spec = (
            job
            if isinstance(job, JobSpec)
            else JobSpec.from_evaluator(job, block_arms=block_arms, piece_samples=piece_samples)
        )
        job_id = uuid.uuid4().hex[:12] if job_id is None else str(job_id)
        if job_id in self._jobs:
            raise ValidationError("job_id", f"job {job_id} is already open")
        self.release_idle()
        key = spec.state_key
        state = self._states.get(key)
        if state is None:
            state = _State(key, ray.put(spec), len(pickle.dumps(spec, protocol=5)))
            self._states[key] = state
        state.jobs.add(job_id)
        state.idle_since = None
        # Kept as long as the most patient of the jobs that used it asked.
        state.retain_s = max(
            state.retain_s, self.settings.retain_s if retain_s is None else float(retain_s)
        )
        self._jobs[job_id] = _PoolJob(job_id, spec, state)
        self.scheduler.add_job(
            job_id,
            spec.num_blocks,
            state=key,
            affinity=f"{key}/{spec.block_arms}",
            call_s=self.settings.call_s_for(deadline_s),
        )
        log.info(
            "job %s opened: %d arms in %d blocks (state %s, %d job(s))",
            job_id,
            spec.num_arms,
            spec.num_blocks,
            key[:8],
            len(state.jobs),
        )
        return RaySampler(self, job_id, spec)

    def end_job(self, job_id: str) -> JobStats | None:
        """Forget a job: fail its open batches, drop its state in every actor.

        Returns the job's final statistics (None if it was not open).
        """
        job = self._jobs.pop(job_id, None)
        if job is None:
            return None
        final = self._job_stats(job)
        self.scheduler.remove_job(job_id)
        for rid in list(job.requests):
            req = self._requests.pop(rid, None)
            if req is not None and not req.future.done():
                req.future.set_exception(PoolError(f"job {job_id} ended"))
        state = job.state
        state.jobs.discard(job_id)
        if not state.jobs:
            state.idle_since = time.monotonic()
        log.info("job %s ended", job_id)
        self.release_idle()
        return final

    def release_idle(self, older_than_s: float | None = None) -> int:
        """Drop, in every actor, the specs no open job has used for their ``retain_s``.

        Parameters
        ----------
        older_than_s : float or None
            Drop those idle for at least this long instead (0: every idle spec).

        Returns
        -------
        int
            Specs dropped.
        """
        now = time.monotonic()
        dropped = 0
        for key, state in list(self._states.items()):
            if state.jobs or state.idle_since is None:
                continue
            limit = state.retain_s if older_than_s is None else older_than_s
            if now - state.idle_since < limit:
                continue
            del self._states[key]
            self.scheduler.forget_state(key)
            for slot in self._slots:
                with contextlib.suppress(Exception):
                    slot.handle.end_job.remote(key)  # fire and forget
            dropped += 1
            log.info("job state %s dropped from the actors", key[:8])
        return dropped

    def job_stats(self, job_id: str) -> JobStats:
        job = self._jobs.get(job_id)
        if job is None:
            raise ValidationError("job_id", f"no open job {job_id}")
        return self._job_stats(job)

    @staticmethod
    def _job_stats(job: _PoolJob) -> JobStats:
        c = job.counters
        builds = sum(c.builds.values())
        first = (
            None
            if c.first_result is None or c.first_submit is None
            else (c.first_result - c.first_submit)
        )
        wall = (
            None
            if c.last_result is None or c.first_submit is None
            else (c.last_result - c.first_submit)
        )
        return JobStats(
            job_id=job.job_id,
            samples=c.samples,
            batches=c.batches,
            pieces=c.pieces,
            calls=c.calls,
            resent_pieces=c.resent,
            duplicate_pieces=c.duplicates,
            arms_built=len(c.builds),
            builds=builds,
            duplicate_build_ratio=builds / len(c.builds) if c.builds else 1.0,
            sample_s=c.sample_s,
            build_s=c.build_s,
            busy_by_actor=dict(c.busy_by_actor),
            samples_by_node=dict(c.samples_by_node),
            first_result_s=first,
            wall_s=wall,
            spec_bytes=job.state.spec_bytes,
            state_key=job.state.key,
        )

    def stats(self) -> PoolStats:
        sched = self.scheduler.actors
        return PoolStats(
            actors=tuple(
                ActorStats(
                    aid=s.aid,
                    pid=s.pid,
                    node_id=s.node_id,
                    healthy=sched[s.aid].healthy,
                    calls=s.calls,
                    pieces=s.pieces,
                    samples=s.samples,
                    busy_s=s.busy_s,
                    cpu_s=s.cpu_s,
                    restarts=s.restarts,
                    max_in_flight=sched[s.aid].max_in_flight,
                    minor_faults=s.minor_faults,
                )
                for s in self._slots
            ),
            wall_s=time.monotonic() - self._started,
            lost_calls=self._lost_calls,
            resent_pieces=self._resent,
            discarded_pieces=self._discarded,
        )

    async def actor_info(self) -> list[WorkerInfo]:
        """Process and node of every actor (waits for restarting ones)."""
        refs = [s.handle.info.options(max_task_retries=-1).remote() for s in self._slots]
        return list(await asyncio.gather(*refs))

    async def memory(self) -> list[MemoryReport]:
        """Memory of every actor: RSS and the cache of each job it holds."""
        refs = [s.handle.memory.options(max_task_retries=-1).remote() for s in self._slots]
        return list(await asyncio.gather(*refs))

    def preferred_batch_size(self, job_id: str) -> int:
        """Pulls per coordinator batch that give every healthy actor one full call."""
        sps = self.scheduler.sec_per_sample(job_id)
        n = max(1, len(self.scheduler.healthy()))
        job = self.scheduler.jobs.get(job_id)
        call_s = job.call_s if job is not None else self.settings.target_call_s
        return max(1, int(n * call_s / sps))

    # ------------------------------------------------------------ sampling
    async def sample(
        self, job_id: str, arms: ArrayLike, counts: ArrayLike, seed: np.random.SeedSequence
    ) -> list[NDArray[np.float64]]:
        """Rewards of one batch of job ``job_id`` (what :meth:`RaySampler.sample` calls)."""
        job = self._jobs.get(job_id)
        if job is None or self._closed:
            raise PoolError(f"job {job_id} is not open in this pool")
        a = np.asarray(arms, dtype=np.int64).ravel()
        c = np.asarray(counts, dtype=np.int64).ravel()
        if a.size and (a.min() < 0 or a.max() >= job.spec.num_arms):
            raise ValidationError("arms", f"arm indices must lie in [0, {job.spec.num_arms})")
        pieces = plan_pieces(a, c, job.spec.block_arms, job.spec.piece_samples)
        if not pieces:
            return [np.empty(0) for _ in range(a.size)]
        rid = next(self._rids)
        tasks = [
            PieceTask(
                job_id,
                rid,
                i,
                p.block,
                a[p.entries],
                p.counts,
                piece_seed_key(seed, p.block, p.part),
            )
            for i, p in enumerate(pieces)
        ]
        loop = asyncio.get_running_loop()
        req = _Request(
            rid,
            job_id,
            a.size,
            pieces,
            tasks,
            loop.create_future(),
            [None] * len(pieces),
            len(pieces),
        )
        self._requests[rid] = req
        job.requests.add(rid)
        if job.counters.first_submit is None:
            job.counters.first_submit = time.monotonic()
        self.scheduler.enqueue(tasks)
        self._dispatch()
        try:
            return await req.future
        finally:
            # Done, failed or abandoned by the coordinator: waiting pieces are
            # dropped, and results still out will be discarded on arrival.
            self._requests.pop(rid, None)
            job.requests.discard(rid)
            if job_id in self.scheduler.jobs:
                self.scheduler.drop_request(job_id, rid)

    def _dispatch(self) -> None:
        """Fill every free actor slot; own pieces first, then stealing."""
        if self._closed:
            return
        while True:
            launched = False
            for steal in (False, True):
                for aid in self.scheduler.free_actors():
                    tasks = self.scheduler.next_call(aid, steal=steal)
                    if tasks:
                        self._launch(aid, tasks)
                        launched = True
                if launched:
                    break
            if not launched:
                return

    def _launch(self, aid: int, tasks: list[PieceTask]) -> None:
        slot = self._slots[aid]
        by_job: dict[str, list[PieceTask]] = {}
        for t in tasks:
            by_job.setdefault(t.job, []).append(t)
        work = [
            JobWork.pack(
                job_id,
                [self._jobs[job_id].ref],
                [(t.key, t.arms, t.counts, t.seed) for t in ts],
                state=self._jobs[job_id].state.key,
            )
            for job_id, ts in by_job.items()
        ]
        ref = slot.handle.run.remote(work)
        self._spawn_task(self._await_call(aid, slot.generation, by_job, work, ref))

    def _spawn_task(self, coro: Any) -> None:
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _await_call(
        self,
        aid: int,
        generation: int,
        by_job: dict[str, list[PieceTask]],
        work: list[JobWork],
        ref: Any,
    ) -> None:
        tasks = [t for ts in by_job.values() for t in ts]
        try:
            report: CallReport = await asyncio.wait_for(
                asyncio.wrap_future(ref.future()), self.settings.call_timeout_s
            )
        except RayActorError as exc:
            self._lost(
                aid,
                generation,
                tasks,
                f"{type(exc).__name__}: {str(exc).splitlines()[0]}",
                died=isinstance(exc, ActorDiedError),
            )
        except TimeoutError:
            self._lost(
                aid, generation, tasks, f"no answer in {self.settings.call_timeout_s} s", died=False
            )
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # the worker raised: the batch itself is bad
            self._fail(tasks, exc)
        else:
            self._deliver(aid, by_job, work, report)
        finally:
            if not self._closed:
                self.scheduler.call_finished(aid)
                self._dispatch()

    def _lost(
        self, aid: int, generation: int, tasks: list[PieceTask], why: str, *, died: bool
    ) -> None:
        self._lost_calls += 1
        alive = [t for t in tasks if not t.done and t.request in self._requests]
        n = self.scheduler.requeue(alive)
        self._resent += n
        for t in alive:
            job = self._jobs.get(t.job)
            if job is not None:
                job.counters.resent += 1
        log.warning("call to actor %d lost (%s); %d piece(s) re-sent", aid, why, n)
        slot = self._slots[aid]
        if generation != slot.generation:
            return  # a call to the actor this slot had before its replacement
        self.scheduler.set_healthy(aid, False)
        if not slot.probing:
            slot.probing = True
            self._spawn_task(self._probe(aid, replace=died))

    async def _probe(self, aid: int, *, replace: bool) -> None:
        """Wait until actor ``aid`` answers again (replacing it if it is gone for good)."""
        slot = self._slots[aid]
        delay = _PROBE_BACKOFF_S[0]
        try:
            while not self._closed:
                if replace:
                    log.warning("actor %d is dead; starting a replacement", aid)
                    slot.handle = self._spawn()
                    slot.generation += 1
                    replace = False
                try:
                    ref = slot.handle.info.options(max_task_retries=-1).remote()
                    info: WorkerInfo = await asyncio.wrap_future(ref.future())
                except ActorDiedError:
                    replace = True
                    continue
                except RayActorError:
                    await asyncio.sleep(delay)
                    delay = min(2 * delay, _PROBE_BACKOFF_S[1])
                    continue
                self._answered(slot, info.pid, info.node_id)
                self.scheduler.set_healthy(aid, True)
                log.info("actor %d is back (pid %d)", aid, slot.pid)
                self._dispatch()
                return
        finally:
            slot.probing = False

    def _answered(self, slot: _Slot, pid: int, node_id: str) -> None:
        if pid != slot.pid:
            # A new incarnation: whatever the old process had built is gone.
            slot.restarts += 1
            slot.pid = pid
            self.scheduler.forget_actor(slot.aid)
        slot.node_id = node_id

    def _fail(self, tasks: list[PieceTask], exc: BaseException) -> None:
        for rid in {t.request for t in tasks}:
            req = self._requests.get(rid)
            if req is not None and not req.future.done():
                req.future.set_exception(PoolError(f"a sampler actor failed: {exc}"))

    def _deliver(
        self, aid: int, by_job: dict[str, list[PieceTask]], work: list[JobWork], report: CallReport
    ) -> None:
        slot = self._slots[aid]
        self._answered(slot, report.pid, report.node_id)
        slot.calls += 1
        slot.busy_s += report.busy_s
        slot.cpu_s += report.cpu_s
        slot.minor_faults += report.minor_faults
        now = time.monotonic()
        for jw, jr in zip(work, report.jobs, strict=True):
            tasks = by_job[jw.job_id]
            self.scheduler.record(
                aid,
                jw.job_id,
                samples=jr.samples,
                sample_s=jr.sample_s,
                built_arms=jr.built_arms,
                build_s=jr.build_s,
                served_arms=np.unique(jw.arms),
            )
            slot.pieces += len(tasks)
            slot.samples += jr.samples
            job = self._jobs.get(jw.job_id)
            if job is None:
                self._discarded += len(tasks)
                continue
            c = job.counters
            c.calls += 1
            c.sample_s += jr.sample_s
            c.build_s += jr.build_s
            c.busy_by_actor[aid] = c.busy_by_actor.get(aid, 0.0) + jr.sample_s + jr.build_s
            for arm in jr.built_arms.tolist():
                c.builds[arm] = c.builds.get(arm, 0) + 1
            for task, rewards in zip(tasks, jw.split(jr.values), strict=True):
                req = self._requests.get(task.request)
                if req is None or req.future.done():
                    self._discarded += 1
                    continue
                if req.results[task.index] is not None:
                    c.duplicates += 1
                    self._discarded += 1
                    continue
                req.results[task.index] = rewards
                req.remaining -= 1
                task.done = True
                c.pieces += 1
                c.samples_by_node[report.node_id] = (
                    c.samples_by_node.get(report.node_id, 0) + task.samples
                )
                if req.remaining == 0:
                    out = assemble(req.num_entries, req.pieces, req.results)
                    c.samples += req.samples
                    c.batches += 1
                    if c.first_result is None:
                        c.first_result = now
                    c.last_result = now
                    req.future.set_result(out)


class RaySampler:
    """One job's :class:`~graspbandit.service.sampling.Sampler` on a :class:`SamplerPool`.

    Made by :meth:`SamplerPool.open_job`; :meth:`close` (or leaving an
    ``async with``/``with`` block) ends the job and drops its state in the actors.
    """

    def __init__(self, pool: SamplerPool, job_id: str, spec: JobSpec) -> None:
        self.pool = pool
        self.job_id = job_id
        self.spec = spec
        self._closed = False

    @property
    def num_arms(self) -> int:
        return self.spec.num_arms

    @property
    def reward_bound(self) -> float:
        return self.spec.reward_bound

    @property
    def preferred_batch_size(self) -> int:
        """Pulls per batch that give every healthy actor one full call (measured cost)."""
        return self.pool.preferred_batch_size(self.job_id)

    async def sample(
        self, arms: NDArray[np.int64], counts: NDArray[np.int64], seed: np.random.SeedSequence
    ) -> list[NDArray[np.float64]]:
        """Rewards of one batch: a list of A arrays, the i-th of shape (counts[i],)."""
        return await self.pool.sample(self.job_id, arms, counts, seed)

    def stats(self) -> JobStats:
        return self.pool.job_stats(self.job_id)

    def close(self) -> JobStats | None:
        """End the job; returns its final statistics (None if already closed)."""
        if self._closed:
            return None
        self._closed = True
        return self.pool.end_job(self.job_id)

    def __enter__(self) -> RaySampler:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    async def __aenter__(self) -> RaySampler:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()


def suggested_batch(sampler: RaySampler, *, floor: int = 1024) -> int:
    """A coordinator ``batch_size`` for ``sampler`` (at least ``floor``), rounded to 1024."""
    return max(floor, 1024 * math.ceil(sampler.preferred_batch_size / 1024))
