"""Jobs: admission, limits, execution, checkpoints, resume and the anytime view.

:class:`JobManager` runs each job as an asyncio task in the server's event
loop: it waits ``queued`` for one of ``max_running_jobs`` slots, fits (or
finds) its shape, builds the arms (a :class:`GraspEvaluator`) and drives a
:class:`~graspbandit.service.coordinator.Coordinator` against a sampler from
the configured :class:`SamplerBackend`. The numpy work happens in worker
threads (the local sampler) or on the Ray pool; the loop only schedules.

Every ``checkpoint_interval_s`` a running job's latest snapshot and
``Coordinator.checkpoint()`` are written to the store, and again at shutdown.
On start-up, jobs the store lists as ``queued`` or ``running`` are resumed —
from their checkpoint when they have one (samples continue from there, the
policy state restored exactly), else from scratch.

Sampler backends
----------------
``GRASPBANDIT_SAMPLER`` names one of :data:`SAMPLER_BACKENDS`, an import path
loaded only when chosen (so the app never imports Ray unless asked). A
backend has ``start()``/``close()``, ``ready``, ``size`` and
``sampler(evaluator, job_id=...) -> Sampler``; plugging in the Ray pool is
the one ``"ray"`` entry below.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import hashlib
import importlib
import logging
import math
import os
import secrets
import threading
import time
import weakref
from collections.abc import AsyncIterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from graspbandit.client.models import ArmOut, ArmsOut, JobCreate, JobOut, ShapeRef
from graspbandit.service.admission import WaitEstimator
from graspbandit.service.coordinator import (
    ArmSummary,
    Coordinator,
    JobConfig,
    Snapshot,
    StopReason,
    make_job_policy,
)
from graspbandit.service.errors import ApiError
from graspbandit.service.metrics import Metrics
from graspbandit.service.policies import DEFAULT_POLICY, get_policy_class, make_policy
from graspbandit.service.sampling import LocalSampler, Sampler, SamplerError
from graspbandit.service.settings import Settings
from graspbandit.service.shapes import FittedShape, ShapeService, canonical_json
from graspbandit.service.store import (
    ACTIVE_STATUSES,
    STORE_ERRORS,
    IdempotencyConflict,
    JobRow,
    Store,
    StoreThread,
)
from graspbandit.workers.candidates import random_grasp_plans
from graspbandit.workers.errors import GraspBanditError, ValidationError
from graspbandit.workers.evaluator import GraspEvaluator, validate_plans
from graspbandit.workers.heap import heap_thresholds, keep_freed_memory
from graspbandit.workers.quality import quality_upper_bound

__all__ = ["SAMPLER_BACKENDS", "JobManager", "LocalBackend", "SamplerBackend", "load_backend"]

log = logging.getLogger(__name__)

_STATUS_OF_STOP = {StopReason.CANCELLED: "cancelled", StopReason.FAILED: "failed"}


# ------------------------------------------------------------ sampler backends
@runtime_checkable
class SamplerBackend(Protocol):
    """Where jobs' pulls run. One per app; ``sampler()`` gives one job its sampler."""

    name: str

    async def start(self) -> None:
        """Bring the workers up (may take a while: ``/readyz`` waits for ``ready``)."""

    async def close(self) -> None: ...

    @property
    def ready(self) -> bool: ...

    @property
    def size(self) -> int:
        """Workers available (for ``graspbandit_pool_size``)."""

    def sampler(
        self,
        evaluator: GraspEvaluator,
        *,
        job_id: str,
        shared: bool = False,
        deadline_s: float | None = None,
    ) -> Sampler:
        """A :class:`Sampler` over ``evaluator``'s arms; ``shared``: other jobs will reuse
        the evaluator (and its line distributions); ``deadline_s``: the job's deadline
        (a backend may size its work by it)."""

    def release(self, sampler: Sampler) -> None:
        """The job of ``sampler`` has stopped: drop what the workers keep for it."""


class _SerialEvaluator:
    """An evaluator shared by several jobs, one pull at a time (its line cache grows)."""

    PREPARE_CHUNK = 8
    """Arms whose line distributions are built between two looks at ``abandoned``."""

    def __init__(self, inner: GraspEvaluator, lock: threading.Lock) -> None:
        self.inner = inner
        self.lock = lock

    def prepare(self, arms: Any, abandoned: threading.Event, *, finish: bool) -> bool:
        """Build the line distributions of ``arms`` a chunk at a time; False once abandoned.

        With ``finish`` (the evaluator is cached for later jobs) an abandoned
        set-up still completes: the next job on these grasps needs it. Rewards
        do not depend on what was built before (docs/core.md), so this only
        moves the set-up out of ``pull`` to where it can stop early.
        """
        todo = np.unique(np.asarray(arms, dtype=np.intp))
        for i in range(0, todo.size, self.PREPARE_CHUNK):
            if abandoned.is_set() and not finish:
                return False
            with self.lock:
                self.inner.prepare(todo[i : i + self.PREPARE_CHUNK])
        return not abandoned.is_set()

    @property
    def num_arms(self) -> int:
        return self.inner.num_arms

    @property
    def reward_bound(self) -> float:
        return self.inner.reward_bound

    def pull(self, arms: Any, counts: Any, rng: np.random.Generator) -> list[np.ndarray]:
        with self.lock:
            return self.inner.pull(arms, counts, rng)


class _LocalJobSampler:
    """One job's in-process sampler on the backend's thread pool.

    Rewards are exactly :class:`LocalSampler`'s (``pull_now`` with the batch
    seed); the difference is where it runs and what an abandoned batch costs:
    once the coordinator cancels it (the deadline passed) a batch stops after
    the chunk of line set-up in progress, or is skipped if no thread had
    picked it up, instead of being computed for nobody (and holding the GIL
    the server's event loop needs).
    """

    def __init__(
        self,
        evaluator: _SerialEvaluator,
        executor: ThreadPoolExecutor,
        concurrency: int,
        shared: bool,
    ) -> None:
        self.evaluator = evaluator
        self.shared = shared
        self.local = LocalSampler(evaluator, concurrency=concurrency)
        self.executor = executor
        self._limit = asyncio.Semaphore(concurrency)

    @property
    def num_arms(self) -> int:
        return self.local.num_arms

    @property
    def reward_bound(self) -> float:
        return self.local.reward_bound

    async def sample(
        self, arms: Any, counts: Any, seed: np.random.SeedSequence
    ) -> list[np.ndarray]:
        abandoned = threading.Event()

        def work() -> list[np.ndarray] | None:
            if not self.evaluator.prepare(arms, abandoned, finish=self.shared):
                return None
            return self.local.pull_now(arms, counts, seed)

        async with self._limit:
            fut = asyncio.get_running_loop().run_in_executor(self.executor, work)
            try:
                out = await fut
            except asyncio.CancelledError:
                abandoned.set()
                raise
        if out is None:  # pragma: no cover - only after a cancellation
            raise asyncio.CancelledError
        return out


class LocalBackend:
    """In-process sampling: each job's batches run on a pool of worker threads (no Ray).

    The pool (``local_workers`` threads, default one per CPU) is the backend's
    own, so sampling never queues behind store writes or shape fits. Starting
    it fixes this process's glibc heap thresholds (``heap_trim_mb``,
    ``heap_mmap_mb``; :mod:`graspbandit.workers.heap`), as the Ray actors do,
    so freed sampling buffers are reused rather than faulted in again.
    """

    name = "local"

    def __init__(self, settings: Settings) -> None:
        self.threads = settings.local_threads
        self.workers = settings.local_workers or os.cpu_count() or 1
        self.heap_mb = heap_thresholds(settings.heap_trim_mb, settings.heap_mmap_mb)
        self.heap_kept = False
        self._executor: ThreadPoolExecutor | None = None
        self._locks: weakref.WeakKeyDictionary[GraspEvaluator, threading.Lock] = (
            weakref.WeakKeyDictionary()
        )

    async def start(self) -> None:
        if self.heap_mb is not None:
            self.heap_kept = keep_freed_memory(*self.heap_mb)
        self._executor = ThreadPoolExecutor(self.workers, thread_name_prefix="graspbandit-pull")

    async def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)
            self._executor = None

    @property
    def ready(self) -> bool:
        return self._executor is not None

    @property
    def size(self) -> int:
        return self.workers

    def sampler(
        self,
        evaluator: GraspEvaluator,
        *,
        job_id: str,
        shared: bool = False,
        deadline_s: float | None = None,
    ) -> Sampler:
        assert self._executor is not None, "the backend is not started"
        lock = self._locks.setdefault(evaluator, threading.Lock())
        return _LocalJobSampler(
            _SerialEvaluator(evaluator, lock), self._executor, self.threads, shared
        )

    def release(self, sampler: Sampler) -> None:
        pass


class RayBackend:
    """The shared Ray actor pool (:class:`graspbandit.workers.pool.SamplerPool`).

    Ray is imported by :meth:`start`, never at import time. The pool joins
    ``ray_address`` or starts a local Ray; ``ready`` turns true once every
    actor answered.
    """

    name = "ray"

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.pool: Any = None

    async def start(self) -> None:
        from graspbandit.workers.pool import PoolSettings, SamplerPool

        pool_settings = (
            PoolSettings(address=self.settings.ray_address)
            if self.settings.ray_address
            else PoolSettings()
        )
        self.pool = await asyncio.to_thread(SamplerPool, pool_settings)

    async def close(self) -> None:
        if self.pool is not None:
            await asyncio.to_thread(self.pool.close)

    @property
    def ready(self) -> bool:
        return self.pool is not None and not self.pool.closed

    @property
    def size(self) -> int:
        return 0 if self.pool is None else int(self.pool.num_actors)

    def sampler(
        self,
        evaluator: GraspEvaluator,
        *,
        job_id: str,
        shared: bool = False,
        deadline_s: float | None = None,
    ) -> Sampler:
        return self.pool.open_job(evaluator, job_id=job_id, deadline_s=deadline_s)

    def release(self, sampler: Sampler) -> None:
        with contextlib.suppress(Exception):
            sampler.close()  # type: ignore[attr-defined]


SAMPLER_BACKENDS: dict[str, str] = {
    "local": "graspbandit.service.jobs:LocalBackend",
    "ray": "graspbandit.service.jobs:RayBackend",
}
"""Backend classes by ``GRASPBANDIT_SAMPLER`` value, as import paths loaded on demand."""


def load_backend(settings: Settings) -> SamplerBackend:
    """Instantiate the backend ``settings.sampler`` names (imported only now)."""
    target = SAMPLER_BACKENDS[settings.sampler]
    module, _, attr = target.partition(":")
    try:
        cls = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise RuntimeError(
            f"sampler backend {settings.sampler!r} ({target}) is not available: {exc}"
        ) from exc
    return cls(settings)


class _CountingSampler:
    """Counts each completed batch's pulls into the metrics."""

    def __init__(self, inner: Sampler, metrics: Metrics) -> None:
        self.inner = inner
        self.metrics = metrics

    @property
    def num_arms(self) -> int:
        return self.inner.num_arms

    @property
    def reward_bound(self) -> float:
        return self.inner.reward_bound

    @property
    def preferred_batch_size(self) -> int | None:
        return getattr(self.inner, "preferred_batch_size", None)

    async def sample(
        self, arms: Any, counts: Any, seed: np.random.SeedSequence
    ) -> list[np.ndarray]:
        out = await self.inner.sample(arms, counts, seed)
        self.metrics.add_samples(int(np.sum(counts)))
        return out


# ------------------------------------------------------------------- requests
def request_hash(body: JobCreate) -> str:
    return hashlib.sha256(canonical_json(body.model_dump(mode="json")).encode()).hexdigest()


def check_job_limits(settings: Settings, body: JobCreate) -> None:
    """413/422 for a job over the configured limits, naming the field."""
    n = body.num_grasps
    if n > settings.max_grasps:
        name = "body.grasps" if body.grasps is not None else "body.generate.count"
        raise ApiError.limit(
            413, name, f"{n} grasp plans exceed the limit of {settings.max_grasps}"
        )
    lines = 2 * n
    if body.grasps is not None:
        for i, g in enumerate(body.grasps):
            if len(g.lines) > settings.max_lines_per_grasp:
                raise ApiError.limit(
                    422,
                    f"body.grasps[{i}].lines",
                    f"{len(g.lines)} lines of action exceed the limit of "
                    f"{settings.max_lines_per_grasp} per grasp plan",
                )
        lines = sum(len(g.lines) for g in body.grasps)
    if lines > settings.max_total_lines:
        raise ApiError.limit(
            413,
            "body.grasps",
            f"{lines} lines of action in all exceed the limit of {settings.max_total_lines}",
        )
    if body.line_points > settings.max_line_points:
        raise ApiError.limit(
            422,
            "body.line_points",
            f"{body.line_points} exceeds the limit of {settings.max_line_points}",
        )
    if body.budget.samples is not None and body.budget.samples > settings.max_budget_samples:
        raise ApiError.limit(
            422,
            "body.budget.samples",
            f"{body.budget.samples} exceeds the limit of {settings.max_budget_samples}",
        )
    if body.budget.deadline_s is not None and body.budget.deadline_s > settings.max_deadline_s:
        raise ApiError.limit(
            422,
            "body.budget.deadline_s",
            f"{body.budget.deadline_s} s exceeds the limit of {settings.max_deadline_s:g} s",
        )


def _policy_field(field: str) -> str:
    if field == "policy":
        return "body.policy"
    if field.startswith("policy."):
        return "body.policy_params." + field.removeprefix("policy.")
    return f"body.policy_params.{field}"


def policy_args(settings: Settings, body: JobCreate) -> tuple[str, dict[str, Any]]:
    """The policy a job runs and the parameters it passes (the confidence target included)."""
    if body.policy is not None:
        name = body.policy
    elif body.confidence is not None:
        name = settings.confidence_policy
    else:
        name = settings.default_policy or DEFAULT_POLICY
    params = dict(body.policy_params)
    if body.confidence is not None:
        clash = sorted({"epsilon", "epsilon_rel", "delta"} & set(params))
        if clash:
            raise ApiError(
                422,
                "invalid_request",
                "give the confidence target in 'confidence', not in 'policy_params'",
                [(f"body.policy_params.{k}", "conflicts with 'confidence'") for k in clash],
            )
        params["epsilon"] = body.confidence.epsilon
        params["delta"] = body.confidence.delta
    return name, params


def resolve_policy(settings: Settings, body: JobCreate) -> tuple[str, dict[str, Any]]:
    """Validate the policy by building it once; returns its name and full parameters."""
    name, params = policy_args(settings, body)
    try:
        cls = get_policy_class(name)
        if body.confidence is not None and not cls.valid_bounds:
            raise ValidationError(
                "policy",
                f"{name!r} has no valid confidence bounds, so it cannot meet a 'confidence' target",
            )
        probe = dict(params)
        probe.setdefault("seed", 0)
        if name == "sequential_halving" and body.budget.samples is not None:
            probe.setdefault("budget", body.budget.samples)
        policy = make_policy(name, body.num_grasps, quality_upper_bound(body.friction), **probe)
    except ValidationError as exc:
        raise ApiError(
            422,
            "invalid_input",
            f"{_policy_field(exc.field)}: {exc.reason}",
            [(_policy_field(exc.field), exc.reason)],
        ) from None
    except TypeError as exc:  # an unknown keyword
        raise ApiError(
            422, "invalid_input", f"body.policy_params: {exc}", [("body.policy_params", str(exc))]
        ) from None
    full = {k: v for k, v in policy.params().items() if k != "seed"}
    return name, full


def _plans_digest(plans: list[np.ndarray]) -> str:
    h = hashlib.sha256()
    for p in plans:
        h.update(np.int64(p.shape[0]).tobytes())
        h.update(np.ascontiguousarray(p, dtype=np.float64).tobytes())
    return h.hexdigest()


# ----------------------------------------------------------------- live state
@dataclass
class _Live:
    """A job this process is running (or about to)."""

    row: JobRow
    task: asyncio.Task[None] | None = None
    coordinator: Coordinator | None = None
    plans: list[np.ndarray] | None = None
    sampler: Sampler | None = None
    running_since: float | None = None  # time.monotonic() when it took a slot
    started: asyncio.Event = field(default_factory=asyncio.Event)
    done: asyncio.Event = field(default_factory=asyncio.Event)
    cancel_requested: bool = False

    @property
    def id(self) -> str:
        return self.row.id

    @property
    def status(self) -> str:
        return self.row.status

    @property
    def deadline_s(self) -> float:
        return float(self.row.settings["budget"]["deadline_s"])


def _arm(a: ArmSummary, plans: list[np.ndarray] | None, active: bool = True) -> dict[str, Any]:
    return {
        "index": a.arm,
        "mean": a.mean,
        "ci": [a.lower, a.upper],
        "pulls": a.pulls,
        "active": active,
        "lines": None if plans is None else plans[a.arm].tolist(),
    }


def snapshot_fields(
    snap: Snapshot, plans: list[np.ndarray] | None, active: np.ndarray | None = None
) -> dict[str, Any]:
    """The anytime part of a :class:`JobOut` from a coordinator snapshot."""

    def is_active(i: int) -> bool:
        return True if active is None else bool(active[i])

    return {
        "samples": snap.samples,
        "elapsed_s": snap.elapsed_s,
        "best": _arm(snap.recommendation, plans, is_active(snap.recommendation.arm)),
        "active": snap.active,
        "top": [_arm(a, plans, is_active(a.arm)) for a in snap.top_k],
        "stop_reason": None if snap.stop_reason is None else snap.stop_reason.value,
        "error": snap.error,
        "batches": snap.batches,
        "retries": snap.retries,
    }


def _arms_table(policy: Any) -> dict[str, list[Any]]:
    return {
        "mean": policy.means_.tolist(),
        "lower": policy.lower_.tolist(),
        "upper": policy.upper_.tolist(),
        "pulls": policy.counts_.tolist(),
        "active": policy.active_.tolist(),
    }


class JobManager:
    """Submits, runs, checkpoints, resumes, cancels and reports jobs."""

    def __init__(
        self,
        settings: Settings,
        store: Store,
        shapes: ShapeService,
        backend: SamplerBackend,
        metrics: Metrics,
        db: StoreThread,
    ) -> None:
        self.settings = settings
        self.store = store
        self.db = db
        self.shapes = shapes
        self.backend = backend
        self.metrics = metrics
        self._live: dict[str, _Live] = {}
        self._slots = asyncio.Semaphore(settings.max_running_jobs)
        self._waits = WaitEstimator(settings.max_running_jobs)
        self._backend_ready = asyncio.Event()
        self._closing = False
        self._writes: set[asyncio.Future[None]] = set()
        self._reserved: collections.Counter[str] = collections.Counter()
        self._reserving: list[float] = []  # deadlines of the rows being written
        self._evaluators: collections.OrderedDict[tuple[Any, ...], GraspEvaluator] = (
            collections.OrderedDict()
        )
        metrics.jobs_running.set_function(lambda: self._count("running"))
        metrics.jobs_queued.set_function(lambda: self._count("queued"))
        metrics.expected_wait.set_function(self.expected_wait_s)

    def _count(self, status: str) -> int:
        return sum(1 for j in self._live.values() if j.status == status)

    # ---------------------------------------------------------- lifecycle
    async def start(self) -> int:
        """Resume every job the store lists as queued or running; returns how many."""
        rows = await self.db(self.store.jobs_with_status, ACTIVE_STATUSES)
        for row in rows:
            log.info(
                "resuming job %s (%s, %s)",
                row.id,
                row.status,
                "from its checkpoint" if row.checkpoint else "from scratch",
            )
            self._launch(row)
        return len(rows)

    def backend_ready(self) -> None:
        """Called once the sampler backend is up: queued jobs may start sampling."""
        self._backend_ready.set()

    async def close(self) -> None:
        """Stop every live job and checkpoint it, so the next start resumes it."""
        self._closing = True
        tasks = [j.task for j in self._live.values() if j.task is not None]
        for t in tasks:
            t.cancel()
        if tasks:
            await asyncio.gather(*tasks, return_exceptions=True)
        if self._writes:
            await asyncio.gather(*self._writes, return_exceptions=True)

    # ---------------------------------------------------------- admission
    async def submit(
        self, owner: str, body: JobCreate, idempotency_key: str | None = None
    ) -> JobRow:
        """Validate, admit and start a job; returns its row at once (status ``queued``)."""
        if not self.backend.ready:
            raise ApiError(
                503,
                "not_ready",
                f"the {self.backend.name} sampler is starting; retry shortly (see /readyz)",
                headers={"Retry-After": str(self.settings.retry_after_s)},
            )
        check_job_limits(self.settings, body)
        name, params = resolve_policy(self.settings, body)
        plans: list[np.ndarray] | None = None
        if body.grasps is not None:
            plans = validate_plans([g.lines for g in body.grasps], "body.grasps")
        if isinstance(body.shape, ShapeRef):
            sid = body.shape.id
            if await self.db(self.store.get_shape, sid, owner) is None:
                raise ApiError.not_found("shape", sid, "body.shape.id")
        else:
            sid = self.shapes.prepare(body.shape, "body.shape")
        idem: tuple[str, str] | None = None
        if idempotency_key is not None:
            idem = (idempotency_key, request_hash(body))
            existing = self._idempotent(owner, idem)
            if existing is not None:
                return existing
        mine = sum(1 for j in self._live.values() if j.row.owner == owner)
        mine += self._reserved[owner]
        if mine >= self.settings.max_jobs_per_key:
            raise ApiError(
                429,
                "too_many_jobs",
                f"this key already has {mine} queued or running jobs (the limit is "
                f"{self.settings.max_jobs_per_key}); wait for one to finish",
                headers={"Retry-After": str(self.settings.retry_after_s)},
            )
        capacity = self.settings.max_running_jobs + self.settings.max_queued_jobs
        if len(self._live) + sum(self._reserved.values()) >= capacity:
            raise ApiError(
                503,
                "saturated",
                f"the server is running and queueing {capacity} jobs; retry later",
                headers={"Retry-After": str(self.settings.retry_after_s)},
            )
        deadline = body.budget.deadline_s or self.settings.default_deadline_s
        if body.budget.deadline_s is not None:  # a job that asked for an answer in time
            self._admit_in_time(deadline)
        resolved = {
            "policy": name,
            "policy_params": params,
            "friction": body.friction,
            "line_points": body.line_points,
            "center_of_mass": body.center_of_mass,
            "torque_scale": body.torque_scale,
            "budget": {"samples": body.budget.samples, "deadline_s": deadline},
            "confidence": None if body.confidence is None else body.confidence.model_dump(),
            "seed": body.seed,
            "top_k": body.top_k,
            "num_grasps": body.num_grasps,
            "generate": None if body.generate is None else body.generate.model_dump(),
            "batch_size": (
                self.settings.batch_size
                if self.backend.name == "local"
                else self.settings.pool_batch_size
            ),
            "max_batch_size": self._max_batch_size(deadline),
            "max_in_flight": self.settings.max_in_flight,
            "sampler": self.backend.name,
            "reward_bound": quality_upper_bound(body.friction),
        }
        row = JobRow(
            id=f"job_{secrets.token_hex(10)}",
            owner=owner,
            status="queued",
            request=body.model_dump(mode="json"),
            settings=resolved,
            shape_id=sid,
            plans=None if plans is None else [p.tolist() for p in plans],
        )
        self._reserved[owner] += 1  # counted by concurrent submits while the row is written
        self._reserving.append(deadline)
        try:
            stored = await self.db(self.store.create_job, row, idem)
            if stored.id != row.id:  # a concurrent retry under the same key won the race
                return stored
            self.metrics.jobs_submitted.inc()
            self._launch(stored, plans)
            return stored
        except IdempotencyConflict as exc:
            raise self._idempotency_conflict(exc) from None
        finally:
            self._reserved[owner] -= 1
            self._reserving.remove(deadline)

    def expected_wait_s(self) -> float:
        """Seconds a job submitted now would wait ``queued`` for a running slot."""
        now = time.monotonic()
        running = [
            (now - j.running_since, j.deadline_s)
            for j in self._live.values()
            if j.running_since is not None
        ]
        # Jobs ahead: queued ones, in submission order, then rows being written.
        queued = [j.deadline_s for j in self._live.values() if j.running_since is None]
        return self._waits.expected_wait_s(running, queued + self._reserving)

    def _max_batch_size(self, deadline_s: float) -> int | None:
        """``JobConfig.max_batch_size`` of a job with this deadline (None: fixed batches).

        On the Ray pool a job with a deadline of at least
        ``pool_auto_batch_deadline_s`` follows the pool's preferred batch size
        (full calls for every actor), up to ``pool_max_batch_size``; shorter
        plans keep ``pool_batch_size``, which serves many of them at once best.
        """
        st = self.settings
        if (
            self.backend.name == "local"
            or deadline_s < st.pool_auto_batch_deadline_s
            or st.pool_max_batch_size <= st.pool_batch_size
        ):
            return None
        return st.pool_max_batch_size

    def _admit_in_time(self, deadline_s: float) -> None:
        """503 a job that would wait more than ``admission_max_wait`` of its deadline."""
        limit = self.settings.admission_max_wait * deadline_s
        if limit <= 0:
            return
        wait = self.expected_wait_s()
        if wait > limit:
            self.metrics.jobs_rejected_late.inc()
            raise ApiError(
                503,
                "saturated",
                f"a running slot is expected to free in {wait:.2f} s, more than "
                f"{self.settings.admission_max_wait:.0%} of this job's {deadline_s:g}-s "
                "deadline; retry later or elsewhere",
                headers={
                    "Retry-After": str(max(1, min(self.settings.retry_after_s, math.ceil(wait))))
                },
            )

    def _idempotent(self, owner: str, idem: tuple[str, str]) -> JobRow | None:
        try:
            return self.store.find_idempotent(owner, *idem)
        except IdempotencyConflict as exc:
            raise self._idempotency_conflict(exc) from None

    @staticmethod
    def _idempotency_conflict(exc: IdempotencyConflict) -> ApiError:
        return ApiError(
            409,
            "idempotency_key_reused",
            f"this Idempotency-Key was used for job {exc.job_id} with a different request body",
            [("header.Idempotency-Key", "reused with another body")],
        )

    def _launch(self, row: JobRow, plans: list[np.ndarray] | None = None) -> _Live:
        live = _Live(row=row, plans=plans)
        self._live[row.id] = live
        live.task = asyncio.create_task(self._run(live), name=f"job {row.id}")
        return live

    # ---------------------------------------------------------- execution
    async def _set(self, live: _Live, *, wait: bool = True, **fields: Any) -> None:
        """Update the live row now and the store after; ``wait=False`` does not wait for
        the write (writes run in order on one thread, so a later awaited write implies it)."""
        fields.setdefault("updated_at", time.time())
        for k, v in fields.items():
            setattr(live.row, k, v)
        write = asyncio.ensure_future(self.db(self.store.update_job, live.id, **fields))
        if wait:
            await write
            return
        self._writes.add(write)
        write.add_done_callback(self._written)

    def _written(self, write: asyncio.Future[None]) -> None:
        self._writes.discard(write)
        if not write.cancelled() and write.exception() is not None:
            log.error("a job update failed: %r", write.exception())

    async def _run(self, live: _Live) -> None:
        coord: Coordinator | None = None
        try:
            await self._backend_ready.wait()
            async with self._slots:
                if live.cancel_requested:
                    raise asyncio.CancelledError
                live.running_since = time.monotonic()
                await self._set(
                    live,
                    wait=False,
                    status="running",
                    started_at=live.row.started_at or time.time(),
                )
                coord = await self._prepare(live)
                live.coordinator = coord
                live.started.set()
                if live.cancel_requested:
                    coord.cancel()
                saver = asyncio.create_task(self._checkpoints(live, coord))
                try:
                    try:
                        final = await coord.run()
                    except SamplerError:
                        final = coord.final
                        assert final is not None
                finally:
                    saver.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await saver
                await self._finish(live, coord, final)
                self._waits.observe(time.monotonic() - live.running_since, live.deadline_s)
        except asyncio.CancelledError:
            if self._closing:
                self._persist_for_resume(live, coord)
                raise
            await self._end_without_result(live, "cancelled", None)
        except (ApiError, GraspBanditError) as exc:
            reason = exc.message if isinstance(exc, ApiError) else str(exc)
            log.warning("job %s failed: %s", live.id, reason)
            await self._end_without_result(live, "failed", reason)
        except Exception as exc:
            log.exception("job %s failed", live.id)
            await self._end_without_result(live, "failed", f"{type(exc).__name__}: {exc}")
        finally:
            if live.sampler is not None:
                self.backend.release(live.sampler)
            live.started.set()
            live.done.set()
            self._live.pop(live.id, None)

    async def _prepare(self, live: _Live) -> Coordinator:
        """Shape, plans, arms, sampler and policy of a job (restored from its checkpoint)."""
        row = live.row
        if not row.request:  # a light row: load the body
            full = await self.db(self.store.get_job, row.id)
            assert full is not None
            row.request, row.plans, row.checkpoint = full.request, full.plans, full.checkpoint
        body = JobCreate.model_validate(row.request)
        if not isinstance(body.shape, ShapeRef):
            await self.shapes.ensure(row.owner, body.shape, "shape")
        assert row.shape_id is not None
        fitted = await self.shapes.fitted(row.shape_id)
        com = (
            np.asarray(body.center_of_mass, dtype=float)
            if body.center_of_mass is not None
            else fitted.center_of_mass
        )
        rho = body.torque_scale if body.torque_scale is not None else fitted.torque_scale
        plans = live.plans
        if plans is None and row.plans is not None:
            plans = [np.asarray(p, dtype=float) for p in row.plans]
        if plans is None:
            assert body.generate is not None
            rng = np.random.default_rng(np.random.SeedSequence(body.generate.seed))
            plans = list(random_grasp_plans(com, rho, body.generate.count, rng))
        live.plans = plans
        settings = dict(
            row.settings, center_of_mass=[float(c) for c in com], torque_scale=float(rho)
        )
        update: dict[str, Any] = {"settings": settings}
        if row.plans is None:
            update["plans"] = [p.tolist() for p in plans]
        await self._set(live, wait=False, **update)
        # Cheap (no line set-up happens here): on the loop, not behind numpy work in a pool.
        evaluator = self._evaluator(fitted, plans, body, com, rho)
        live.sampler = self.backend.sampler(
            evaluator,
            job_id=row.id,
            shared=self.settings.evaluator_cache_size > 0,
            deadline_s=live.deadline_s,
        )
        sampler = _CountingSampler(live.sampler, self.metrics)
        s = row.settings
        config = JobConfig(
            seed=body.seed,
            budget=s["budget"]["samples"],
            deadline_s=s["budget"]["deadline_s"],
            batch_size=s["batch_size"],
            max_batch_size=s.get("max_batch_size"),
            max_in_flight=s["max_in_flight"],
            snapshot_interval_s=self.settings.snapshot_interval_s,
            top_k=body.top_k,
        )
        if row.checkpoint:
            return Coordinator.from_checkpoint(row.checkpoint, sampler, config)
        name, params = policy_args(self.settings, body)
        return Coordinator(make_job_policy(name, sampler, config, **params), sampler, config)

    def _evaluator(
        self,
        fitted: FittedShape,
        plans: list[np.ndarray],
        body: JobCreate,
        com: np.ndarray,
        rho: float,
    ) -> GraspEvaluator:
        """The arms of a job; an identical grasp set on the same shape reuses its line cache."""
        key = (
            fitted.id,
            _plans_digest(plans),
            body.line_points,
            body.friction,
            tuple(float(c) for c in com),
            float(rho),
        )
        hit = self._evaluators.get(key)
        if hit is not None:
            self._evaluators.move_to_end(key)
            return hit
        ev = GraspEvaluator(
            fitted.gpis,
            plans,
            friction=body.friction,
            line_points=body.line_points,
            center_of_mass=com,
            torque_scale=rho,
        )
        if self.settings.evaluator_cache_size > 0:
            self._evaluators[key] = ev
            while len(self._evaluators) > self.settings.evaluator_cache_size:
                self._evaluators.popitem(last=False)
        return ev

    async def _checkpoints(self, live: _Live, coord: Coordinator) -> None:
        """Write the latest snapshot and checkpoint every ``checkpoint_interval_s``."""
        while True:
            await asyncio.sleep(self.settings.checkpoint_interval_s)
            snap = coord.latest
            if snap is None or coord.final is not None:
                continue
            fields = snapshot_fields(snap, live.plans, coord.policy.active_)
            ckpt = coord.checkpoint()
            now = time.time()
            live.row.snapshot, live.row.updated_at = fields, now
            try:
                await self.db(
                    self.store.update_job, live.id, snapshot=fields, checkpoint=ckpt, updated_at=now
                )
            except STORE_ERRORS as exc:  # e.g. a full disk: keep sampling, retry next time
                log.warning("could not checkpoint job %s: %s", live.id, exc)

    async def _finish(self, live: _Live, coord: Coordinator, final: Snapshot) -> None:
        status = _STATUS_OF_STOP.get(final.stop_reason, "done")
        fields = snapshot_fields(final, live.plans, coord.policy.active_)
        result = {"job": fields, "arms": _arms_table(coord.policy)}
        try:
            await self._set(
                live,
                status=status,
                snapshot=fields,
                result=result,
                checkpoint=None,
                error=final.error,
                finished_at=time.time(),
            )
        except STORE_ERRORS as exc:
            # The answer is in the live row for callers waiting now; the store keeps
            # the job running with its last checkpoint, so a restart finishes it again.
            log.error("could not record the result of job %s: %s", live.id, exc)
        self.metrics.jobs_finished.labels(status, fields["stop_reason"] or "").inc()
        self.metrics.job_duration.observe(final.elapsed_s)

    async def _end_without_result(self, live: _Live, status: str, error: str | None) -> None:
        coord = live.coordinator
        update: dict[str, Any] = {
            "status": status,
            "error": error,
            "finished_at": time.time(),
            "checkpoint": None,
        }
        if coord is not None and coord.latest is not None:
            update["snapshot"] = snapshot_fields(coord.latest, live.plans, coord.policy.active_)
            update["result"] = {"job": update["snapshot"], "arms": _arms_table(coord.policy)}
        try:
            await self._set(live, **update)
        except STORE_ERRORS as exc:  # the answer stays in memory for waiting callers
            log.error("could not record the end of job %s: %s", live.id, exc)
        self.metrics.jobs_finished.labels(status, status).inc()

    def _persist_for_resume(self, live: _Live, coord: Coordinator | None) -> None:
        """At shutdown: keep the job queued/running with its checkpoint (synchronous)."""
        update: dict[str, Any] = {}
        if coord is not None:
            update["checkpoint"] = coord.checkpoint()
            snap = coord.latest
            if snap is not None:
                fields = snapshot_fields(snap, live.plans, coord.policy.active_)
                fields["stop_reason"] = None
                update["snapshot"] = fields
        try:
            if update:
                self.store.update_job(live.id, **update)
        except Exception:
            log.exception("could not checkpoint job %s at shutdown", live.id)

    # ------------------------------------------------------------- control
    def _row(self, job_id: str, owner: str) -> JobRow:
        live = self._live.get(job_id)
        row = live.row if live is not None else self.store.get_job(job_id, light=True)
        if row is None or row.owner != owner:
            raise ApiError.not_found("job", job_id)
        return row

    async def cancel(self, job_id: str, owner: str) -> JobOut:
        """Stop a job (status ``cancelled``); a finished job is returned unchanged."""
        self._row(job_id, owner)
        live = self._live.get(job_id)
        if live is not None:
            live.cancel_requested = True
            if live.coordinator is not None:
                live.coordinator.cancel()
            elif live.task is not None:
                live.task.cancel()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(live.done.wait(), timeout=5.0)
        elif hasattr(self.store, "cancel_elsewhere"):  # running on another replica
            await self.db(self.store.cancel_elsewhere, job_id)
        return self.job_out(job_id, owner)

    async def wait(self, job_id: str) -> None:
        """Until the job stops (returns at once for a finished job).

        A job running on another replica (or waiting for one to take it over) is
        followed through the store, every ``snapshot_interval_s``."""
        while True:
            live = self._live.get(job_id)
            if live is not None:
                await live.done.wait()
                return
            row = await self.db(self.store.get_job, job_id, light=True)
            if row is None or row.status not in ACTIVE_STATUSES:
                return
            await asyncio.sleep(self.settings.snapshot_interval_s)

    def abandon(self, job_id: str) -> None:
        """Stop a job another replica took over, without writing it (the fence refuses)."""
        live = self._live.get(job_id)
        if live is not None and live.task is not None and not live.done.is_set():
            live.task.cancel()

    def resume(self, row: JobRow) -> None:
        """Run a job this replica just took over (from its checkpoint)."""
        if row.id not in self._live:
            log.info("resuming job %s taken over from another replica", row.id)
            self._launch(row)

    # ---------------------------------------------------------------- views
    def job_out(self, job_id: str, owner: str) -> JobOut:
        row = self._row(job_id, owner)
        return self._out(row, self._live.get(job_id))

    def _out(self, row: JobRow, live: _Live | None) -> JobOut:
        fields: dict[str, Any] = dict(row.snapshot or {})
        if live is not None and live.coordinator is not None and live.coordinator.latest:
            coord = live.coordinator
            fields = snapshot_fields(coord.latest, live.plans, coord.policy.active_)
            if row.status in ACTIVE_STATUSES:
                fields["stop_reason"] = None
        return JobOut(
            id=row.id,
            status=row.status,
            settings=row.settings,
            shape_id=row.shape_id,
            created_at=row.created_at,
            updated_at=row.updated_at,
            started_at=row.started_at,
            finished_at=row.finished_at,
            error=fields.pop("error", None) or row.error,
            **fields,
        )

    def list(
        self, owner: str, *, limit: int, cursor: str | None, status: str | None
    ) -> tuple[list[JobOut], str | None]:
        before = None
        if cursor is not None:
            try:
                before = int(cursor)
            except ValueError:
                raise ApiError(
                    422,
                    "invalid_request",
                    "cursor: not a cursor of this server",
                    [("query.cursor", "not a cursor of this server")],
                ) from None
        rows = self.store.list_jobs(owner, limit=limit + 1, before=before, status=status)
        more = len(rows) > limit
        rows = rows[:limit]
        items = [
            self._out(self._live[r.id].row if r.id in self._live else r, self._live.get(r.id))
            for r in rows
        ]
        nxt = str(rows[-1].seq) if more and rows else None
        return items, nxt

    def arms(self, job_id: str, owner: str, include_lines: bool) -> ArmsOut:
        row = self._row(job_id, owner)
        live = self._live.get(job_id)
        table: dict[str, list[Any]] | None = None
        plans = live.plans if live is not None else None
        full: JobRow | None = None
        if live is not None and live.coordinator is not None:
            table = _arms_table(live.coordinator.policy)
        else:
            full = self.store.get_job(job_id)
            assert full is not None
            if full.result is not None:
                table = full.result.get("arms")
        samples = int((row.snapshot or {}).get("samples", 0))
        if table is None:
            assert full is not None
            ckpt = full.checkpoint
            if ckpt:
                st = ckpt["policy"]["state"]
                table = {
                    "mean": st["means"],
                    "lower": st["lower"],
                    "upper": st["upper"],
                    "pulls": st["counts"],
                    "active": st["active"],
                }
            else:
                k = int(row.settings["num_grasps"])
                b = float(row.settings["reward_bound"])
                table = {
                    "mean": [0.0] * k,
                    "lower": [0.0] * k,
                    "upper": [b] * k,
                    "pulls": [0] * k,
                    "active": [True] * k,
                }
        if live is not None and live.coordinator is not None and live.coordinator.latest:
            samples = live.coordinator.latest.samples
        if include_lines and plans is None:
            full = full or self.store.get_job(job_id)
            if full is not None and full.plans is not None:
                plans = [np.asarray(p) for p in full.plans]
        arms = [
            ArmOut(
                index=i,
                mean=m,
                ci=(lo, hi),
                pulls=n,
                active=a,
                lines=None if not include_lines or plans is None else plans[i].tolist(),
            )
            for i, (m, lo, hi, n, a) in enumerate(
                zip(
                    table["mean"],
                    table["lower"],
                    table["upper"],
                    table["pulls"],
                    table["active"],
                    strict=True,
                )
            )
        ]
        return ArmsOut(job_id=job_id, arms=arms, status=row.status, samples=samples)

    async def plans_of(self, job_id: str, owner: str) -> list[np.ndarray] | None:
        self._row(job_id, owner)
        live = self._live.get(job_id)
        if live is not None and live.plans is not None:
            return live.plans
        full = await self.db(self.store.get_job, job_id)
        if full is None or full.plans is None:
            return None
        return [np.asarray(p, dtype=float) for p in full.plans]

    async def events(self, job_id: str, owner: str) -> AsyncIterator[tuple[str, JobOut]]:
        """``("snapshot", job)`` while the job runs, then one ``("end", job)``."""
        self._row(job_id, owner)
        live = self._live.get(job_id)
        seen = None
        while live is None:  # not running here: follow the store (another replica runs it)
            out = self.job_out(job_id, owner)
            if out.status not in ACTIVE_STATUSES:
                yield "end", out
                return
            if out.updated_at != seen:
                seen = out.updated_at
                yield "snapshot", out
            await asyncio.sleep(self.settings.snapshot_interval_s)
            live = self._live.get(job_id)  # taken over by this replica meanwhile
        yield "snapshot", self.job_out(job_id, owner)
        if not live.started.is_set():
            await live.started.wait()
        coord = live.coordinator
        if coord is not None and not live.done.is_set():
            sub = coord.subscribe()
            try:
                async for snap in sub:
                    if snap.done:
                        break
                    fields = snapshot_fields(snap, live.plans, coord.policy.active_)
                    row = live.row
                    yield (
                        "snapshot",
                        JobOut(
                            id=row.id,
                            status=row.status,
                            settings=row.settings,
                            shape_id=row.shape_id,
                            created_at=row.created_at,
                            updated_at=row.updated_at,
                            started_at=row.started_at,
                            **fields,
                        ),
                    )
            finally:
                coord.unsubscribe(sub)
        await live.done.wait()
        yield "end", self._out(live.row, None)
