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
import logging
import math
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import ray
from numpy.typing import ArrayLike, NDArray
from ray.exceptions import ActorDiedError, RayActorError

from graspbandit.workers.errors import GraspBanditError, ValidationError
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.pool.ledger import Ledger
from graspbandit.workers.pool.pieces import (
    DEFAULT_PIECE_SAMPLES,
    JobSpec,
    Piece,
    assemble,
    piece_seed_key,
    plan_pieces,
)
from graspbandit.workers.pool.scheduler import PieceTask, Scheduler
from graspbandit.workers.pool.settings import PoolSettings, connect
from graspbandit.workers.pool.specs import SpecRetention
from graspbandit.workers.pool.stats import ActorStats, JobStats, PoolStats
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

PREPARE_ARMS = 8
"""Most arms of one set-up piece (:meth:`SamplerPool.prepare`): the first arms of a job
are ready after a few arms' set-up, not a whole block's."""

PREPARE_HEAD = 64
"""The first arms of an actor's set-up order that are built in exactly that order."""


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


# -------------------------------------------------------------------- internals
@dataclass
class _Slot:
    """One actor slot's Ray side (its counters are in the ledger)."""

    aid: int
    handle: Any
    probing: bool = False
    generation: int = 0  # bumps when the actor is replaced by a new one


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
        self.ledger = Ledger()  # started now: the pool's wall time counts from here
        for slot, info in zip(self._slots, infos, strict=True):
            self.ledger.add_actor(slot.aid, info.pid, info.node_id)
            self.scheduler.add_actor(slot.aid)
        unkept = sum(not i.heap_kept for i in infos)
        if self.settings.heap_thresholds_mb is not None and unkept:
            log.warning(
                "%d of %d sampler actors could not fix their heap thresholds "
                "(not glibc?): they may re-fault their buffers on every piece",
                unkept,
                n,
            )
        self._specs = SpecRetention(ray.put)
        self._job_to_spec: dict[str, JobSpec] = {}  # get an open job's spec from its id
        self._tasks: set[asyncio.Future[Any]] = set()  # background calls and probes
        self._closed = False
        log.info("sampler pool up: %d actors on %d node(s)", n, len({i.node_id for i in infos}))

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
        for job_id in list(self._job_to_spec):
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
        if job_id in self._job_to_spec:
            raise ValidationError("job_id", f"job {job_id} is already open")
        self.release_idle()
        kept = self._specs.acquire(
            job_id, spec, self.settings.retain_s if retain_s is None else float(retain_s)
        )
        self._job_to_spec[job_id] = spec
        self.ledger.open_job(job_id)
        self.scheduler.add_job(
            job_id,
            spec.num_blocks,
            state=kept.key,
            affinity=f"{kept.key}/{spec.block_arms}",
            call_s=self.settings.call_s_for(deadline_s),
        )
        log.info(
            "job %s opened: %d arms in %d blocks (state %s, %d job(s))",
            job_id,
            spec.num_arms,
            spec.num_blocks,
            kept.key[:8],
            len(kept.jobs),
        )
        return RaySampler(self, job_id, spec)

    def end_job(self, job_id: str) -> JobStats | None:
        """Forget a job: fail its open batches, drop its state in every actor.

        Returns the job's final statistics (None if it was not open).
        """
        if job_id not in self._job_to_spec:
            return None
        final = self.job_stats(job_id)
        del self._job_to_spec[job_id]
        self.scheduler.remove_job(job_id)
        for req in self.ledger.end_job(job_id):
            if not req.future.done():
                req.future.set_exception(PoolError(f"job {job_id} ended"))
        self._specs.release(job_id)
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
        expired = self._specs.expired(older_than_s)
        for key in expired:
            self.scheduler.forget_state(key)
            for slot in self._slots:
                with contextlib.suppress(Exception):
                    slot.handle.end_job.remote(key)  # fire and forget
            log.info("job state %s dropped from the actors", key[:8])
        return len(expired)

    def job_stats(self, job_id: str) -> JobStats:
        if job_id not in self._job_to_spec:
            raise ValidationError("job_id", f"no open job {job_id}")
        kept = self._specs.of_job(job_id)
        return self.ledger.job_stats(job_id, spec_bytes=kept.spec_bytes, state_key=kept.key)

    def stats(self) -> PoolStats:
        actors = self.scheduler.actors
        return self.ledger.pool_stats(
            healthy={aid: a.healthy for aid, a in actors.items()},
            max_in_flight={aid: a.max_in_flight for aid, a in actors.items()},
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
        spec = self._job_to_spec.get(job_id)
        if spec is None or self._closed:
            raise PoolError(f"job {job_id} is not open in this pool")
        a = np.asarray(arms, dtype=np.int64).ravel()
        c = np.asarray(counts, dtype=np.int64).ravel()
        if a.size and (a.min() < 0 or a.max() >= spec.num_arms):
            raise ValidationError("arms", f"arm indices must lie in [0, {spec.num_arms})")
        pieces = plan_pieces(a, c, spec.block_arms, spec.piece_samples)
        if not pieces:
            return [np.empty(0) for _ in range(a.size)]
        return await self._request(job_id, a, pieces, seed)

    async def prepare(
        self, job_id: str, order: ArrayLike, ready: Callable[[NDArray[np.int64]], None]
    ) -> None:
        """Build the line distributions of job ``job_id``'s arms in the actors ahead of their
        pulls (what :meth:`RaySampler.prepare` calls); ``ready(arms)`` is called as each
        chunk is built.

        The arms of ``order`` (then any it leaves out) go to the home actors of their
        blocks, where the blocks' later pieces go. Every actor works through its arms
        in ``order``'s order, one piece without samples (one call) at a time, and
        ``ready`` is told each piece's arms when they are built. Its first
        :data:`PREPARE_HEAD` arms go in exactly that order, as runs of consecutive arms
        of one block (at most :data:`PREPARE_ARMS`), so the most promising arms of an
        order that scatters them over many blocks (the nominal-quality order does) are
        pullable first; the rest go a block at a time, in chunks of
        :data:`PREPARE_ARMS`, blocks in the order their first arm appears (fewer,
        fuller calls). One call at a time leaves each actor a slot for sample pieces,
        so no actor idles and steals, and builds again, another's pieces. (A single
        pool-wide window of one chunk per actor let two chunks queue on one actor
        while another idled.)
        """
        spec = self._job_to_spec.get(job_id)
        if spec is None or self._closed:
            raise PoolError(f"job {job_id} is not open in this pool")
        o = np.asarray(order, dtype=np.int64).ravel()
        o = np.concatenate([o, np.setdiff1d(np.arange(spec.num_arms), o)])
        o = o[np.sort(np.unique(o, return_index=True)[1])]  # each arm once, first place kept
        blocks = o // spec.block_arms
        home_of = {b: self.scheduler.home(job_id, b) for b in dict.fromkeys(blocks.tolist())}
        homes = np.array([-1 if home_of[b] is None else home_of[b] for b in blocks.tolist()])
        seed = np.random.SeedSequence(0)  # a piece without samples draws nothing

        def chunks(arms: NDArray[np.int64]) -> list[NDArray[np.int64]]:
            head, tail = arms[:PREPARE_HEAD], arms[PREPARE_HEAD:]
            out: list[NDArray[np.int64]] = []
            cut = np.flatnonzero(np.diff(head // spec.block_arms)) + 1
            for run in np.split(head, cut) if head.size else []:
                out += [run[i : i + PREPARE_ARMS] for i in range(0, run.size, PREPARE_ARMS)]
            of = tail // spec.block_arms
            for b in dict.fromkeys(of.tolist()):
                mine = tail[of == b]
                out += [mine[i : i + PREPARE_ARMS] for i in range(0, mine.size, PREPARE_ARMS)]
            return out

        async def build(arms: NDArray[np.int64]) -> None:
            for part in chunks(arms):
                block = int(part[0]) // spec.block_arms
                piece = Piece(block, 0, np.arange(part.size), np.zeros(part.size, np.int64))
                await self._request(job_id, part, [piece], seed)
                ready(part)

        await asyncio.gather(*(build(o[homes == h]) for h in dict.fromkeys(homes.tolist())))

    async def _request(
        self,
        job_id: str,
        a: NDArray[np.int64],
        pieces: list[Piece],
        seed: np.random.SeedSequence,
    ) -> list[NDArray[np.float64]]:
        """Send ``pieces`` of a batch over arms ``a`` and wait for their rewards."""
        future: asyncio.Future[list[NDArray[np.float64]]] = (
            asyncio.get_running_loop().create_future()
        )
        req = self.ledger.submit(job_id, a.size, pieces, future)
        tasks = [
            PieceTask(
                job_id,
                req.rid,
                i,
                p.block,
                a[p.entries],
                p.counts,
                piece_seed_key(seed, p.block, p.part),
            )
            for i, p in enumerate(pieces)
        ]
        self.scheduler.enqueue(tasks)
        self._dispatch()
        try:
            return await future
        finally:
            # Done, failed or abandoned by the coordinator: waiting pieces are
            # dropped, and results still out will be discarded on arrival.
            self.ledger.finish(req.rid)
            if job_id in self.scheduler.jobs:
                self.scheduler.drop_request(job_id, req.rid)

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
        by_job: dict[str, list[PieceTask]] = {}  # get the pieces of this call from a job id
        for t in tasks:
            by_job.setdefault(t.job, []).append(t)
        kept = {j: self._specs.of_job(j) for j in by_job}  # get the stored spec from a job id
        work = [
            JobWork.pack(
                job_id,
                [kept[job_id].ref],
                [(t.key, t.arms, t.counts, t.seed) for t in ts],
                state=kept[job_id].key,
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
        alive = self.ledger.resendable(tasks)
        n = self.scheduler.requeue(alive)
        self.ledger.count_lost(alive, n)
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
                self._answered(aid, info.pid, info.node_id)
                self.scheduler.set_healthy(aid, True)
                log.info("actor %d is back (pid %d)", aid, info.pid)
                self._dispatch()
                return
        finally:
            slot.probing = False

    def _answered(self, aid: int, pid: int, node_id: str) -> None:
        if self.ledger.answered(aid, pid, node_id):
            # A new incarnation: whatever the old process had built is gone.
            self.scheduler.forget_actor(aid)

    def _fail(self, tasks: list[PieceTask], exc: BaseException) -> None:
        for req in self.ledger.open_requests(tasks):
            if not req.future.done():
                req.future.set_exception(PoolError(f"a sampler actor failed: {exc}"))

    def _deliver(
        self, aid: int, by_job: dict[str, list[PieceTask]], work: list[JobWork], report: CallReport
    ) -> None:
        """Count a call that came back and hand out the batches it completed."""
        self._answered(aid, report.pid, report.node_id)
        self.ledger.count_call(aid, report)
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
            rewards = jw.split(jr.values)
            for req in self.ledger.deliver(aid, report.node_id, tasks, jr, rewards):
                req.future.set_result(assemble(req.num_entries, req.pieces, req.results))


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

    async def prepare(self, order: ArrayLike, ready: Callable[[NDArray[np.int64]], None]) -> None:
        """Build the arms' line distributions in the actors, blocks in ``order``'s order,
        calling ``ready(arms)`` per block built (:meth:`SamplerPool.prepare`)."""
        await self.pool.prepare(self.job_id, order, ready)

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
