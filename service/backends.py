"""Sampler backends: where jobs' pulls run (in-process threads or the Ray pool).

``GRASPBANDIT_SAMPLER`` names one of :data:`SAMPLER_BACKENDS`, an import path
loaded only when chosen (so the app never imports Ray unless asked). A
backend has ``start()``/``close()``, ``ready``, ``size`` and
``sampler(evaluator, job_id=...) -> Sampler``; plugging in the Ray pool is
the one ``"ray"`` entry below. The job samplers here wrap another sampler or
evaluator through :class:`SamplerWrapper`, which passes on ``num_arms``,
``reward_bound`` and ``preferred_batch_size``.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import logging
import os
import threading
import time
import weakref
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Protocol, runtime_checkable

import numpy as np

from graspbandit.service.metrics import Metrics
from graspbandit.service.sampling import LocalSampler, Sampler
from graspbandit.service.settings import Settings
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.heap import keep_freed_memory

__all__ = [
    "SAMPLER_BACKENDS",
    "CountingSampler",
    "LocalBackend",
    "RayBackend",
    "SamplerBackend",
    "SamplerWrapper",
    "load_backend",
]

log = logging.getLogger(__name__)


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


class SamplerWrapper:
    """Base of a sampler (or evaluator) that wraps another: passes on its arms, bound and
    preferred batch size (None where ``inner`` states none)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    @property
    def num_arms(self) -> int:
        return self.inner.num_arms

    @property
    def reward_bound(self) -> float:
        return self.inner.reward_bound

    @property
    def preferred_batch_size(self) -> int | None:
        # Every Sampler states it; an Evaluator or an older sampler may not.
        return getattr(self.inner, "preferred_batch_size", None)

    @property
    def prepare(self) -> Any:
        """``inner``'s set-up coroutine ``prepare(order, ready)``, or None
        (:mod:`~graspbandit.service.availability`)."""
        return getattr(self.inner, "prepare", None)


class _SerialEvaluator(SamplerWrapper):
    """An evaluator shared by several jobs, one pull at a time (its line cache grows)."""

    PREPARE_CHUNK = 8
    """Arms whose line distributions are built between two looks at ``abandoned``."""
    SETUP_CHUNK_S = 0.04
    """A job's set-up (:meth:`build`) builds its arms in chunks of about this many seconds
    (the first of ``SETUP_FIRST`` arms, each at most twice the last): the first arms are
    ready soon, a stopped job's set-up ends within a chunk, and the line cache is
    concatenated only so often."""
    SETUP_FIRST = 2

    def __init__(self, inner: GraspEvaluator, lock: threading.Lock) -> None:
        super().__init__(inner)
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

    def build(
        self, order: Any, ready: Callable[[np.ndarray], None], abandoned: threading.Event
    ) -> None:
        """Build the arms in ``order`` in growing chunks, calling ``ready(chunk)`` after each
        (from this thread); stops between chunks once ``abandoned``."""
        order = np.asarray(order, dtype=np.intp)
        chunk, i = self.SETUP_FIRST, 0
        while i < order.size and not abandoned.is_set():
            part = order[i : i + chunk]
            t0 = time.perf_counter()
            with self.lock:
                self.inner.prepare(part)
            per_arm = (time.perf_counter() - t0) / part.size
            ready(part)
            i += part.size
            fit = int(self.SETUP_CHUNK_S / per_arm) if per_arm > 0 else 2 * chunk
            chunk = max(self.SETUP_FIRST, min(2 * chunk, fit))

    def pull(self, arms: Any, counts: Any, rng: np.random.Generator) -> list[np.ndarray]:
        with self.lock:
            return self.inner.pull(arms, counts, rng)


class _LocalJobSampler(SamplerWrapper):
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
        self.local = LocalSampler(evaluator, concurrency=concurrency)
        super().__init__(self.local)
        self.evaluator = evaluator
        self.shared = shared
        self.executor = executor
        self._limit = asyncio.Semaphore(concurrency)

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

    async def prepare(self, order: Any, ready: Callable[[np.ndarray], None]) -> None:
        """Build the job's arms in ``order`` on one of the backend's threads, in chunks,
        calling ``ready(arms)`` on the event loop as each chunk is built; the other
        threads sample the arms ready meanwhile. Cancelled, it stops after the chunk
        in progress."""
        loop = asyncio.get_running_loop()
        abandoned = threading.Event()

        def tell(arms: np.ndarray) -> None:
            if not abandoned.is_set():
                with contextlib.suppress(RuntimeError):  # the loop closed
                    loop.call_soon_threadsafe(ready, arms.astype(np.int64))

        fut = loop.run_in_executor(self.executor, self.evaluator.build, order, tell, abandoned)
        try:
            await fut
        except asyncio.CancelledError:
            abandoned.set()
            raise


class LocalBackend:
    """In-process sampling: each job's batches run on a pool of worker threads (no Ray).

    The pool (``local_workers`` threads, default one per CPU) is the backend's
    own, so sampling never queues behind store writes or shape fits. Starting
    it fixes this process's glibc heap thresholds (the pool's ``heap_trim_mb``,
    ``heap_mmap_mb``; :mod:`graspbandit.workers.heap`), as the Ray actors do,
    so freed sampling buffers are reused rather than faulted in again.
    """

    name = "local"

    def __init__(self, settings: Settings) -> None:
        self.threads = settings.local_threads
        self.workers = settings.local_workers or os.cpu_count() or 1
        self.heap_mb = settings.pool.heap_thresholds_mb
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
        from graspbandit.workers.pool import SamplerPool

        pool_settings = self.settings.pool
        if self.settings.ray_address:
            pool_settings = pool_settings.model_copy(update={"address": self.settings.ray_address})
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
        try:
            sampler.close()  # type: ignore[attr-defined]
        except Exception:  # the job has ended either way; the pool drops its specs later
            log.warning("could not release the Ray sampler of a job", exc_info=True)


SAMPLER_BACKENDS: dict[str, str] = {
    "local": "graspbandit.service.backends:LocalBackend",
    "ray": "graspbandit.service.backends:RayBackend",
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


class CountingSampler(SamplerWrapper):
    """Counts each completed batch's pulls into the metrics."""

    def __init__(self, inner: Sampler, metrics: Metrics) -> None:
        super().__init__(inner)
        self.metrics = metrics

    async def sample(
        self, arms: Any, counts: Any, seed: np.random.SeedSequence
    ) -> list[np.ndarray]:
        out = await self.inner.sample(arms, counts, seed)
        self.metrics.add_samples(int(np.sum(counts)))
        return out
