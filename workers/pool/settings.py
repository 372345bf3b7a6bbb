"""Settings of the Ray actor pool, read once from ``GRASPBANDIT_RAY_*`` variables.

Defaults work on a laptop: with nothing set, :func:`connect` starts a local Ray
sized to the machine, with a small object store and no dashboard, and the pool
runs one sampler actor per CPU Ray reports.
"""

from __future__ import annotations

import logging
import os

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from graspbandit.workers.heap import heap_thresholds

__all__ = ["PoolSettings", "connect"]

log = logging.getLogger(__name__)

MIB = 2**20


class PoolSettings(BaseSettings):
    """How the pool connects to Ray and sizes its work (env prefix ``GRASPBANDIT_RAY_``).

    Attributes
    ----------
    address : str or None
        ``GRASPBANDIT_RAY_ADDRESS``: an existing cluster (``auto`` on a cluster
        node, or ``host:port`` of its GCS). None starts a local Ray.
    num_actors : int or None
        Sampler actors; default the CPUs Ray reports (rounded down by ``actor_cpus``).
    actor_cpus : float
        CPUs each actor reserves (default 1).
    actor_resources : dict of str to float
        Extra custom resources each actor reserves (pins actors to labelled nodes).
    spread : bool
        Place actors with the ``SPREAD`` strategy, one per node first (default True).
    local_cpus : int or None
        CPUs of the embedded local Ray (default ``os.cpu_count()``).
    object_store_mb : int
        Object store of the embedded local Ray, MiB (default 256).
    worker_niceness : int or None
        Niceness of the worker processes of the embedded local Ray (Ray's own
        default, None, is 15: actors yield the CPU to everything else, the
        in-process sampler does not).
    inline_results_kb : int
        Largest call result the embedded local Ray returns inline instead of
        through the object store (Ray's default is 100 KiB; ours 4 MiB). A
        50 ms call returns about 270 KB of rewards and a 200 ms call about
        1.1 MB; through the object store each costs the raylet about a
        millisecond of CPU on a core the actors use (with 200 ms calls on 2
        cores, a 1 MiB limit left the raylet 0.02 cores, 4 MiB 0.005).
        0 keeps Ray's default.
    cache_mb : float
        Bound of one job's line-distribution cache in one actor, MiB (default 256).
    max_jobs_per_actor : int
        Job states (distinct specs) one actor keeps; the least recently used is
        dropped (default 8).
    retain_s : float
        How long the actors keep a spec's state after its last job ended, so a
        job re-planning the same grasps finds them built (default 60; 0 drops
        it with the job).
    target_call_s : float
        Sampling time one actor call aims at, seconds (default 0.05).
    max_call_s : float
        Longest call a job with time to spare gets (default 0.2): a job's
        calls aim at ``deadline_fraction`` of its deadline, between
        ``target_call_s`` and this. Each call wakes the driver and the raylet
        on a core the actors use: on 2 cores, 200 ms calls gave 11–33 % more
        samples per second than 50 ms ones in ``bench/bench_pool.py`` (three
        pools live), 3–5 % with one pool (docs/benchmarks.md).
    deadline_fraction : float
        Share of a job's deadline one call may take (default 0.05, so a 0.5-s
        plan keeps 50 ms calls and a job of 4 s or more gets 200 ms).
    max_calls_per_actor : int
        Calls in flight per actor: one running, one queued behind it (default 2).
    call_timeout_s : float
        A call not back after this long is presumed lost and its work re-sent (default 60).
    start_timeout_s : float
        The actors must all answer within this long at start-up (default 120).
    task_retries : int
        Ray-level retries of a sample call (default 0: the pool re-sends lost
        work itself, to any live actor, instead of waiting for the same actor).
    blas_threads : int
        BLAS threads per actor (``OPENBLAS_NUM_THREADS`` etc., default 1).
    heap_trim_mb, heap_mmap_mb : float
        glibc heap thresholds the actors fix at start-up
        (:func:`~graspbandit.workers.heap.keep_freed_memory`; defaults 64 and
        32 MiB): freed sampling buffers stay in the process instead of being
        returned to the kernel and faulted in again on the next piece, which
        left glibc's adaptive thresholds cost one of two actors 45 % of its
        rate (docs/benchmarks.md). Dropping a job state hands its memory back
        (``malloc_trim``). 0 for either keeps glibc's behaviour.
    task_events : bool
        Report the actors' sample calls to Ray's task-event store (default
        False). Every call would otherwise be kept by the GCS for the state
        API and dashboard: at a steady plan load that grew ``gcs_server`` by
        5–15 MiB a minute (docs/reliability.md, F5). Actor creation and
        restarts are reported either way.
    gcs_max_task_events : int
        Bound of the embedded local Ray's GCS task-event store, tasks (Ray's
        ``task_events_max_num_task_in_gcs``; Ray's default is 100,000; ours
        10,000). A joined cluster keeps its own setting.
    log_to_driver : bool
        Forward actor logs to the driver (default True).
    namespace : str or None
        Ray namespace of the driver.
    """

    model_config = SettingsConfigDict(env_prefix="GRASPBANDIT_RAY_", frozen=True, extra="ignore")

    address: str | None = None
    num_actors: int | None = Field(default=None, ge=1)
    actor_cpus: float = Field(default=1.0, ge=0)
    actor_resources: dict[str, float] = Field(default_factory=dict)
    spread: bool = True
    local_cpus: int | None = Field(default=None, ge=1)
    object_store_mb: int = Field(default=256, ge=64)
    worker_niceness: int | None = Field(default=None, ge=0, le=19)
    inline_results_kb: int = Field(default=4096, ge=0)
    cache_mb: float = Field(default=256.0, gt=0)
    max_jobs_per_actor: int = Field(default=8, ge=1)
    retain_s: float = Field(default=60.0, ge=0)
    target_call_s: float = Field(default=0.05, gt=0)
    max_call_s: float = Field(default=0.2, gt=0)
    deadline_fraction: float = Field(default=0.05, ge=0, le=1)
    max_calls_per_actor: int = Field(default=2, ge=1)
    call_timeout_s: float = Field(default=60.0, gt=0)
    start_timeout_s: float = Field(default=120.0, gt=0)
    task_retries: int = Field(default=0, ge=-1)
    blas_threads: int = Field(default=1, ge=1)
    heap_trim_mb: float = Field(default=64.0, ge=0)
    heap_mmap_mb: float = Field(default=32.0, ge=0)
    task_events: bool = False
    gcs_max_task_events: int = Field(default=10_000, ge=0)
    log_to_driver: bool = True
    namespace: str | None = None

    def call_s_for(self, deadline_s: float | None) -> float:
        """Call length of a job with this deadline (``target_call_s`` if None)."""
        if deadline_s is None:
            return self.target_call_s
        long = max(self.target_call_s, self.max_call_s)
        return min(long, max(self.target_call_s, self.deadline_fraction * deadline_s))

    @property
    def cache_bytes(self) -> int:
        return int(self.cache_mb * MIB)

    @property
    def heap_thresholds_mb(self) -> tuple[float, float] | None:
        """``(trim, mmap)`` for :func:`~graspbandit.workers.heap.keep_freed_memory`, or None."""
        return heap_thresholds(self.heap_trim_mb, self.heap_mmap_mb)

    def actor_env(self) -> dict[str, str]:
        """Environment of the actor processes (thread counts of the numeric libraries)."""
        n = str(self.blas_threads)
        return {"OPENBLAS_NUM_THREADS": n, "OMP_NUM_THREADS": n, "MKL_NUM_THREADS": n}


def connect(settings: PoolSettings | None = None) -> bool:
    """Connect this process to Ray unless it already is; returns whether it connected now.

    With ``settings.address`` set, joins that cluster; otherwise starts the
    embedded local Ray (``local_cpus`` CPUs, ``object_store_mb`` of object
    store, no dashboard, warnings only).
    """
    import ray

    settings = PoolSettings() if settings is None else settings
    if ray.is_initialized():
        return False
    common = {
        "logging_level": logging.WARNING,
        "log_to_driver": settings.log_to_driver,
        "namespace": settings.namespace,
    }
    if settings.address:
        log.info("joining the Ray cluster at %s", settings.address)
        ray.init(address=settings.address, **common)
    else:
        cpus = settings.local_cpus or os.cpu_count() or 1
        log.info(
            "starting a local Ray: %d CPUs, %d MiB object store", cpus, settings.object_store_mb
        )
        system: dict[str, int | bool] = {}
        if settings.worker_niceness is not None:
            system["worker_niceness"] = settings.worker_niceness
        system["task_events_max_num_task_in_gcs"] = settings.gcs_max_task_events
        if settings.inline_results_kb:
            system["max_direct_call_object_size"] = settings.inline_results_kb * 1024
        # No prestarted workers: the pool runs only actors, each in a worker of
        # its own runtime env (actor_env), so a worker Ray starts ahead for the
        # driver's env is never used. With local_cpus above the pool's size,
        # each one idled at about 0.5 % of a core (bench/bench_pool.py's Ray).
        system["prestart_worker_first_driver"] = False
        system["enable_worker_prestart"] = False
        # address="local": a new Ray of our own. With no address ray.init() joins
        # the newest cluster it finds on the machine (RAY_ADDRESS, then
        # /tmp/ray/ray_current_cluster), whoever started it: a server started
        # beside a test's or another user's cluster joined it, and its actors
        # waited for CPUs that cluster had given away.
        ray.init(
            address="local",
            num_cpus=cpus,
            include_dashboard=False,
            object_store_memory=settings.object_store_mb * MIB,
            _system_config=system or None,
            **common,
        )
    return True
