"""Ray actor pool: scaling, efficiency against the in-process sampler, latency, memory.

Run from the repository root::

    .venv/bin/python bench/bench_pool.py            # about 6 minutes on 2 cores

One GPIS (a bundled object), 64 random two-finger grasp plans, and the same
coordinator workload for every sampler: the ``uniform`` policy, batches of
``BATCH`` pulls, ``IN_FLIGHT`` batches out, ``BUDGET`` samples, on warm caches
(a warm-up job builds every arm first). Samplers, all in this one run:

* ``in-process``: :class:`~graspbandit.service.sampling.LocalSampler` over
  :class:`~graspbandit.workers.evaluator.GraspEvaluator` (one thread);
* ``in-process pieces``: :class:`~graspbandit.workers.pool.PieceSampler` (the
  pool's pieces and rewards, one thread, no Ray);
* ``pool, 1 actor`` and ``pool, 2 actors``: :class:`~graspbandit.workers.pool.RaySampler`
  with 50 ms calls (the shortest, what plans with short deadlines get); 1 and 2
  actors on *long jobs*: 200 ms calls (what jobs with deadlines of 4 s or more
  get, a quarter of the per-call driver work), fed with batches of the pool's
  preferred size (:func:`~graspbandit.workers.pool.suggested_batch`) and
  ``LONG_BUDGET`` samples per run; and 2 actors left with glibc's adaptive heap
  thresholds (what the actors had before they fixed them,
  :mod:`graspbandit.workers.heap`);
* the machine's ceiling: the ``in-process pieces`` workload in 1 and in 2
  independent spawned processes (no Ray), run before Ray starts.

Three phases, each with only its own pools alive (a service runs one pool,
and an idle actor still costs about 0.4 % of a core): 50 ms calls with the
in-process baselines, long jobs, and the heap A/B. Within a phase every round
runs each sampler once, in reverse order every other round, so a slow drift of
the shared host weighs on all of them alike. The verdicts are medians of
same-round ratios (2 actors over 1 actor; 2 actors per core over in-process):
a ratio within a round cancels the drift, and the median of several ignores a
round that another job disturbed. The table shows each sampler's best round,
and the best-round ratios are reported beside the medians. Also measured:
time from a cold job's start to its first anytime result, actor memory per
job (RSS and cache, 64 and 512 arms), per-actor utilisation and duplicate
builds under ``successive_elimination`` (the active
set shrinks). The actors run at this process's niceness (Ray's default for
workers is 15). ``OPENBLAS_NUM_THREADS=1`` everywhere (set here, before numpy
loads, and for the actors by the pool's settings). Writes
``bench/results/pool.md`` and ``bench/results/pool.png``; exits with status 1
if 2 actors are less than 1.8× one actor on long jobs (the pool's throughput
configuration) or the pool keeps less than 85 % of the in-process throughput
per core (both medians of same-round ratios). The 50 ms scaling is reported
beside it and logged as a warning when below 1.8×.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import asyncio
import datetime
import logging
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import psutil
import ray

from graspbandit.api.grasps import random_grasps
from graspbandit.service.coordinator import Coordinator, JobConfig, make_job_policy
from graspbandit.service.sampling import LocalSampler
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.heap import keep_freed_memory, minor_faults
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.objects import make_object
from graspbandit.workers.pool import (
    JobSpec,
    PieceSampler,
    PoolSettings,
    SamplerPool,
    connect,
    suggested_batch,
)

log = logging.getLogger("bench_pool")

OBJECT = "measuring_cup"
ARMS = 64
BIG_ARMS = 512
BATCH = 65_536
IN_FLIGHT = 4
BUDGET = 1_500_000
ROUNDS = 6
LONG_CALL_S = 0.2
LONG_BUDGET = 8_000_000  # long jobs: about 40 calls per actor at 2 actors
LONG_ROUNDS = 8
LONG_NAME = f"pool, 2 actors, {LONG_CALL_S * 1e3:.0f} ms calls"
LONG_ONE = f"pool, 1 actor, {LONG_CALL_S * 1e3:.0f} ms calls"
LONG_PIECES = "in-process pieces, long jobs"
LONG_ROWS = (LONG_PIECES, LONG_ONE, LONG_NAME)  # the long-job workload
GLIBC_NAME = "pool, 2 actors, glibc's heap thresholds"
TARGET_SCALING = 1.8
TARGET_EFFICIENCY = 0.85
OUT = Path(__file__).resolve().parent / "results"


@dataclass
class Run:
    name: str
    cores: int
    samples_per_s: float
    wall_s: float
    driver_cpu_s: float
    actor_cpu_s: float
    samples: int
    daemon_cpu_s: float = 0.0
    faults: int = 0  # minor page faults of the processes that sampled (driver or actors)

    @property
    def samples_per_cpu_s(self) -> float:
        """Samples per CPU second of every process doing the work (driver and actors)."""
        return self.samples / (self.driver_cpu_s + self.actor_cpu_s)


def _config(
    seed: int, budget: int = BUDGET, snapshot_interval_s: float = 0.1, batch: int = BATCH
) -> JobConfig:
    return JobConfig(
        seed=seed,
        budget=budget,
        batch_size=batch,
        max_in_flight=IN_FLIGHT,
        stop_on_single_arm=False,
        stop_on_confidence=False,
        snapshot_interval_s=snapshot_interval_s,
    )


async def _job(sampler: Any, config: JobConfig, policy: str = "uniform") -> tuple[float, Any]:
    coord = Coordinator(make_job_policy(policy, sampler, config), sampler, config)
    t0 = time.perf_counter()
    final = await coord.run()
    return time.perf_counter() - t0, final


async def _first_result(sampler: Any, config: JobConfig) -> float:
    """Seconds from a job's start to its first snapshot with samples."""
    coord = Coordinator(make_job_policy("uniform", sampler, config), sampler, config)
    sub = coord.subscribe()
    t0 = time.perf_counter()
    task = asyncio.ensure_future(coord.run())
    first = None
    async for snap in sub:
        if snap.samples > 0 and first is None:
            first = time.perf_counter() - t0
            coord.cancel()
    await task
    assert first is not None
    return first


def _daemon_cpu(actor_pids: set[int]) -> float:
    """CPU seconds so far of this process's Ray daemons (raylet, GCS, agents), not actors."""
    total = 0.0
    for p in psutil.Process().children(recursive=True):
        if p.pid in actor_pids:
            continue
        try:
            t = p.cpu_times()
        except psutil.Error:
            continue
        total += t.user + t.system
    return total


def _throughput(
    name: str, cores: int, run: Callable[[], Any], pool: SamplerPool | None = None
) -> Run:
    before = pool.stats() if pool is not None else None
    pids = {a.pid for a in before.actors} if before is not None else set()
    d0 = _daemon_cpu(pids) if pool is not None else 0.0
    cpu0 = time.process_time()
    f0 = minor_faults()
    wall, final = asyncio.run(run())
    driver = time.process_time() - cpu0
    faults = minor_faults() - f0
    actors = daemons = 0.0
    if pool is not None and before is not None:
        after = pool.stats().actors
        actors = sum(a.cpu_s - b.cpu_s for a, b in zip(after, before.actors, strict=True))
        faults = sum(
            a.minor_faults - b.minor_faults for a, b in zip(after, before.actors, strict=True)
        )
        daemons = _daemon_cpu(pids) - d0
    return Run(
        name, cores, final.samples / wall, wall, driver, actors, final.samples, daemons, faults
    )


def _ceiling_child(spec: JobSpec, barrier: Any, out: Any) -> None:
    """One plain process (no Ray) running the in-process pieces workload, timed."""
    keep_freed_memory(*PoolSettings().heap_thresholds_mb)  # as the actors do
    pieces = PieceSampler(spec)
    asyncio.run(_job(pieces, _config(99, budget=ARMS * 256)))
    for r in range(ROUNDS):
        barrier.wait()
        cpu0 = time.process_time()
        wall, final = asyncio.run(_job(pieces, _config(r)))
        out.put((r, final.samples, wall, time.process_time() - cpu0))


def _machine_ceiling(spec: JobSpec) -> dict[str, float]:
    """Throughput of the same work in 1 and in 2 independent processes, no Ray.

    The most any pool can scale to on this machine: two processes that share
    nothing but the hardware (caches, memory bandwidth, the hypervisor's
    scheduling of the two vCPUs).
    """
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    rates: dict[int, list[float]] = {}
    for n in (1, 2):
        barrier, out = ctx.Barrier(n), ctx.Queue()
        procs = [ctx.Process(target=_ceiling_child, args=(spec, barrier, out)) for _ in range(n)]
        for p in procs:
            p.start()
        got = [out.get(timeout=300) for _ in range(n * ROUNDS)]
        for p in procs:
            p.join()
        for r in range(ROUNDS):
            rows = [g for g in got if g[0] == r]
            rates.setdefault(n, []).append(sum(g[1] for g in rows) / max(g[2] for g in rows))
    one, two = max(rates[1]), max(rates[2])
    return {"one": one, "two": two, "scaling": two / one}


def _evaluator(gpis: GPIS, n: int, seed: int) -> GraspEvaluator:
    mp = mass_properties(gpis)
    plans = random_grasps(mp.center_of_mass, mp.torque_scale, n, np.random.default_rng(seed))
    return GraspEvaluator(
        gpis, list(plans), center_of_mass=mp.center_of_mass, torque_scale=mp.torque_scale
    )


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    logging.getLogger("graspbandit").setLevel(logging.WARNING)
    load0 = os.getloadavg()
    # The in-process samplers run with the heap the service's local backend
    # gives them (workers/heap.py), as the actors do.
    keep_freed_memory(*PoolSettings().heap_thresholds_mb)
    obj = make_object(OBJECT, 25, seed=0)
    gpis = GPIS(seed=0).fit(obj.observations)
    ev = _evaluator(gpis, ARMS, 1)
    spec = JobSpec.from_evaluator(ev)
    warm = _config(99, budget=ARMS * 256)

    # In-process samplers, warmed once (their caches then stay warm).
    local = LocalSampler(ev)
    pieces = PieceSampler(spec)
    asyncio.run(_job(local, warm))
    asyncio.run(_job(pieces, warm))
    ceiling = _machine_ceiling(spec)
    log.info("machine ceiling: %s", ceiling)

    # Ray runs its workers at nice 15; the in-process samplers run at this
    # process's niceness, so the actors get the same, or the comparison is not
    # like for like.
    connect(PoolSettings(local_cpus=4, worker_niceness=max(0, os.nice(0))))
    runs: dict[str, list[Run]] = {}
    pool_stats: dict[str, Any] = {}

    def pools(**kinds: tuple[int, PoolSettings]) -> dict[str, tuple[SamplerPool, Any, int]]:
        """Open each pool and a warm job on it (retain_s=0: a job's state goes with it)."""
        out = {}
        for name, (n, settings) in kinds.items():
            pool = SamplerPool(settings.model_copy(update={"num_actors": n, "retain_s": 0}))
            sampler = pool.open_job(spec, job_id=f"bench-{len(runs)}-{n}-{name}")
            asyncio.run(_job(sampler, warm))
            out[name] = (pool, sampler, n)
        return out

    def phase(
        live: dict[str, tuple[SamplerPool, Any, int]],
        into: dict[str, list[Run]],
        baselines: dict[str, Any] | None = None,
        rounds: int = ROUNDS,
        config: Callable[[int], JobConfig] = _config,
    ) -> None:
        """``rounds`` rounds over ``live`` and the in-process ``baselines``, interleaved.

        Odd rounds run the samplers in reverse order (A B C, C B A, ...): a
        drift of the shared host over a pair of rounds then weighs on every
        sampler alike, and round ``r`` of one sampler pairs with round ``r``
        of another (:func:`_paired`).
        """
        order = [*(baselines or {}).items(), *live.items()]
        for r in range(rounds):
            log.info("%s: round %d/%d", ", ".join(live), r + 1, rounds)
            for name, what in order if r % 2 == 0 else order[::-1]:
                if isinstance(what, tuple):
                    pool, sampler, n = what
                    run = _throughput(name, n, lambda r=r, s=sampler: _job(s, config(r)), pool)
                else:
                    run = _throughput(name, 1, lambda r=r, b=what: _job(b, config(r)))
                into.setdefault(name, []).append(run)

    def close(live: dict[str, tuple[SamplerPool, Any, int]]) -> None:
        for pool, sampler, _ in live.values():
            sampler.close()
            pool.close()

    # Each comparison is one phase with only its own pools alive, as a service
    # runs one pool: an idle actor still costs its node about 0.4 % of a core.
    default = PoolSettings()
    long = default.model_copy(update={"target_call_s": LONG_CALL_S})
    live = pools(**{"pool, 1 actor": (1, default), "pool, 2 actors": (2, default)})
    try:
        p2 = live["pool, 2 actors"][0]
        util_before = p2.stats()
        phase(live, runs, baselines={"in-process": local, "in-process pieces": pieces})
        two_wall = sum(r.wall_s for r in runs["pool, 2 actors"])
        pool_stats["uniform_util"] = [
            (a.busy_s - b.busy_s) / two_wall
            for a, b in zip(p2.stats().actors, util_before.actors, strict=True)
        ]
        pool_stats["uniform_job"] = live["pool, 2 actors"][1].stats()
    finally:
        close(live)
    # Long jobs: 200 ms calls, fed as docs/ray.md says a job must feed the pool
    # (batches of the pool's preferred size, so every actor's two slots hold
    # full calls). With BATCH-sized batches the waiting work per free slot
    # would cut the calls to 60-90 ms.
    live = pools(**{LONG_ONE: (1, long), LONG_NAME: (2, long)})
    try:
        long_batch = suggested_batch(live[LONG_NAME][1])
        pool_stats["long_batch"] = long_batch
        phase(
            live,
            runs,
            baselines={LONG_PIECES: pieces},
            rounds=LONG_ROUNDS,
            config=lambda r: _config(r, budget=LONG_BUDGET, batch=long_batch),
        )
    finally:
        close(live)
    # The heap A/B: the same pool with glibc's adaptive heap thresholds (what the
    # actors had before they fixed them: workers/heap.py) against a fresh default one.
    heap: dict[str, list[Run]] = {}
    live = pools(glibc=(2, default.model_copy(update={"heap_trim_mb": 0})), fixed=(2, default))
    try:
        phase(live, heap)
    finally:
        close(live)
    runs[GLIBC_NAME] = heap["glibc"]
    pool_stats["heap_fixed"] = max(heap["fixed"], key=lambda r: r.samples_per_s)

    pool2 = SamplerPool(PoolSettings(num_actors=2, retain_s=0))
    try:
        # Shrinking active set: successive elimination on a cold job.
        before = pool2.stats()
        se = pool2.open_job(spec, job_id="bench-se")
        se_wall, se_final = asyncio.run(
            _job(se, _config(7, budget=4_000_000), "successive_elimination")
        )
        pool_stats["se_util"] = pool2.stats().utilisation(before)
        pool_stats["se_job"] = se.stats()
        pool_stats["se_final"] = se_final
        pool_stats["se_wall"] = se_wall
        se.close()

        # Time to the first anytime result on a cold job (builds included).
        now = _config(5, snapshot_interval_s=0.0)
        first = {
            "in-process": asyncio.run(_first_result(LocalSampler(spec.evaluator()), now)),
            "in-process pieces": asyncio.run(_first_result(PieceSampler(spec), now)),
        }
        cold = pool2.open_job(spec, job_id="bench-cold", retain_s=60)
        first["pool, 2 actors"] = asyncio.run(_first_result(cold, now))
        cold.close()
        # The same grasps planned again: the actors kept the spec's line caches.
        again = pool2.open_job(spec, job_id="bench-again")
        first["pool, 2 actors, same grasps again"] = asyncio.run(_first_result(again, now))
        again.close()
        pool2.release_idle(older_than_s=0)

        memory = _memory(pool2, gpis)
    finally:
        pool2.close()
    load1 = os.getloadavg()
    return _report(runs, pool_stats, first, memory, spec, (load0, load1), ceiling)


def _memory(pool: SamplerPool, gpis: GPIS) -> list[dict[str, Any]]:
    """RSS of the actors before, while and after holding one job of 64 and 512 arms."""
    out = []
    for n in (ARMS, BIG_ARMS):
        ev = _evaluator(gpis, n, 3)
        idle = asyncio.run(pool.memory())
        sampler = pool.open_job(ev, job_id=f"mem-{n}")
        asyncio.run(_job(sampler, _config(11, budget=n * 256)))
        held = asyncio.run(pool.memory())
        stats = sampler.stats()
        key = stats.state_key
        sampler.close()
        time.sleep(0.3)
        freed = asyncio.run(pool.memory())
        out.append(
            {
                "arms": n,
                "spec_mb": stats.spec_bytes / 2**20,
                "cache_mb": sum(m.cache_bytes.get(key, 0) for m in held) / 2**20,
                "rss_idle_mb": sum(m.rss_bytes for m in idle) / 2**20,
                "rss_held_mb": sum(m.rss_bytes for m in held) / 2**20,
                "rss_after_mb": sum(m.rss_bytes for m in freed) / 2**20,
                "actors": len(held),
                "dup": stats.duplicate_build_ratio,
            }
        )
    return out


def _paired(
    runs: dict[str, list[Run]], num: str, den: str, *, per_core: bool = False
) -> list[float]:
    """``num``'s rate over ``den``'s, round by round (per core of ``num`` if asked)."""
    return [
        a.samples_per_s / (a.cores if per_core else 1) / b.samples_per_s
        for a, b in zip(runs[num], runs[den], strict=True)
    ]


def _spread(x: list[float], fmt: str = "{:.2f}") -> str:
    """``"median (min–max)"`` of ``x``."""
    return f"{fmt.format(float(np.median(x)))} ({fmt.format(min(x))}–{fmt.format(max(x))})"


def _report(
    runs: dict[str, list[Run]],
    ps: dict[str, Any],
    first: dict[str, float],
    memory: list[dict[str, Any]],
    spec: JobSpec,
    load: tuple[tuple[float, ...], tuple[float, ...]],
    ceiling: dict[str, float],
) -> int:
    best = {k: max(v, key=lambda r: r.samples_per_s) for k, v in runs.items()}
    base = best["in-process"].samples_per_s
    base_pieces = best["in-process pieces"].samples_per_s
    one, two = best["pool, 1 actor"].samples_per_s, best["pool, 2 actors"].samples_per_s
    # The verdicts: medians of same-round ratios (drift cancels within a round).
    # The best-round ratios are reported beside them.
    pairs_long = _paired(runs, LONG_NAME, LONG_ONE)
    pairs = _paired(runs, "pool, 2 actors", "pool, 1 actor")
    pairs_eff = _paired(runs, "pool, 2 actors", "in-process", per_core=True)
    scaling_long, scaling, eff_paired = (
        float(np.median(x)) for x in (pairs_long, pairs, pairs_eff)
    )
    best_scaling_long = best[LONG_NAME].samples_per_s / best[LONG_ONE].samples_per_s
    best_scaling = two / one
    two_run = best["pool, 2 actors"]
    one_rate = best["pool, 1 actor"].samples / best["pool, 1 actor"].actor_cpu_s  # per CPU-s
    overhead_cores = 2 * one_rate * (two_run.driver_cpu_s + two_run.daemon_cpu_s) / two_run.samples
    # Per core against the in-process samplers on the same workload (long-job
    # rows: larger pieces, so more samples per CPU-second for everyone).
    base_long = best[LONG_PIECES].samples_per_s
    efficiency = {
        k: r.samples_per_s / r.cores / (base_long if k in LONG_ROWS else base)
        for k, r in best.items()
    }
    vs_pieces = {
        k: r.samples_per_s / r.cores / (base_long if k in LONG_ROWS else base_pieces)
        for k, r in best.items()
    }
    two_proc_base = max(ceiling["one"], base, base_pieces)
    strict = {k: r.samples_per_s / r.cores / max(base, base_pieces) for k, r in best.items()}
    cpu = platform.processor() or platform.machine()
    with open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    lines = [
        "# Ray actor pool benchmark",
        "",
        f"`.venv/bin/python bench/bench_pool.py` — {datetime.date.today().isoformat()}, "
        f"{cpu}, {os.cpu_count()} cores shared with other jobs (load average "
        f"{load[0][0]:.1f} at the start, {load[1][0]:.1f} at the end); Python "
        f"{platform.python_version()}, numpy {np.__version__}, ray {ray.__version__}.",
        "",
        f"Workload: {OBJECT} GPIS, {ARMS} grasp plans ({spec.num_blocks} blocks of "
        f"{spec.block_arms} arms, pieces of at most {spec.piece_samples} samples), `uniform` "
        f"policy, batches of {BATCH:,} pulls, {IN_FLIGHT} in flight, {BUDGET:,} samples per "
        f"run, warm caches; {ROUNDS} rounds, the samplers' order reversed every other "
        f"round, each row its best round. Long-job rows: batches "
        f"of {ps['long_batch']:,} pulls, {LONG_BUDGET:,} samples per run, "
        f"{LONG_ROUNDS} rounds, compared per core with the in-process pieces sampler on that work "
        f"(larger pieces: more samples per CPU-second for every sampler).",
        "",
        "| sampler | cores | samples/s | per core vs in-process | per core vs in-process "
        "pieces | best run (s) | driver CPU (s) | actor CPU (s) | samples per CPU-s | "
        "page faults per M samples |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for k, r in best.items():
        plain = "—" if k in LONG_ROWS else f"{efficiency[k]:.0%}"
        lines.append(
            f"| {k} | {r.cores} | {r.samples_per_s:,.0f} | {plain} | "
            f"{vs_pieces[k]:.0%} | {r.wall_s:.2f} | "
            f"{r.driver_cpu_s:.2f} | {r.actor_cpu_s:.2f} | "
            f"{r.samples_per_cpu_s:,.0f} | {1e6 * r.faults / r.samples:,.0f} |"
        )
    uj, sj, hf = ps["uniform_job"], ps["se_job"], ps["heap_fixed"]
    lines += [
        "",
        f"- Scaling 1 → 2 actors, the median of same-round ratios (range over the "
        f"rounds; best round against best round): **{_spread(pairs_long)}×** on long jobs "
        f"({LONG_CALL_S * 1e3:.0f} ms calls, the service's jobs with deadlines of 4 s or more "
        f"and its default jobs; batches of {ps['long_batch']:,} pulls, the pool's preferred "
        f"size for 2 actors, {LONG_BUDGET:,} samples per run, {LONG_ROUNDS} rounds; best "
        f"against best {best_scaling_long:.2f}×), **{_spread(pairs)}×** with 50 ms calls "
        f"(plans with deadlines up to 1 s, which trade 4× the calls for latency: each call "
        f"costs the driver about 2 ms of CPU on a core the actors use; best against best "
        f"{best_scaling:.2f}×); target ≥ {TARGET_SCALING}×. The 1-actor pool uses more than "
        f"one core (its driver and Ray's daemons run on the other), so on 2 cores this "
        f"ratio understates the scaling.",
        f"- The machine's ceiling: the same work in 2 independent processes without Ray "
        f"gave {ceiling['two']:,.0f} samples/s ({ceiling['two'] / two_proc_base:.2f}× the "
        f"best single-process rate, {two_proc_base:,.0f}; one spawned process alone: "
        f"{ceiling['one']:,.0f}). The 2-actor pool delivers **{two / ceiling['two']:.0%}** "
        f"of it. On long jobs 2 actors keep {vs_pieces[LONG_NAME]:.0%} per core of the "
        f"in-process pieces sampler on the same work ({best[LONG_NAME].samples_per_s:,.0f} "
        f"against {base_long:,.0f} samples/s).",
        f"- Per-core throughput of 2 actors: **{_spread(pairs_eff, '{:.0%}')}** of the "
        f"in-process sampler in the same round (target ≥ {TARGET_EFFICIENCY:.0%}); best "
        f"against best {efficiency['pool, 2 actors']:.0%}, "
        f"{strict['pool, 2 actors']:.0%} of the faster of the two in-process samplers; "
        f"in-process pieces vs the plain evaluator: {base_pieces / base:.2f}×.",
        f"- Cores the actors got (actor CPU s / wall s): 1 actor "
        f"{best['pool, 1 actor'].actor_cpu_s / best['pool, 1 actor'].wall_s:.2f}, 2 actors "
        f"{best['pool, 2 actors'].actor_cpu_s / best['pool, 2 actors'].wall_s:.2f}; "
        f"samples per actor CPU-second: 1 actor "
        f"{best['pool, 1 actor'].samples / best['pool, 1 actor'].actor_cpu_s:,.0f}, 2 actors "
        f"{best['pool, 2 actors'].samples / best['pool, 2 actors'].actor_cpu_s:,.0f}.",
        f"- Overhead outside the actors, 2 actors, per million samples: driver "
        f"{1e6 * two_run.driver_cpu_s / two_run.samples:.3f} CPU-s, Ray daemons "
        f"{1e6 * two_run.daemon_cpu_s / two_run.samples:.3f} CPU-s; at the 1-actor rate on "
        f"two idle cores that is {overhead_cores:.2f} of the 2 cores.",
        f"- Heap thresholds (workers/heap.py), a 2-actor pool left with glibc's adaptive "
        f"ones against a fresh default one, rounds interleaved: "
        f"{best[GLIBC_NAME].samples_per_s:,.0f} against {hf.samples_per_s:,.0f} samples/s "
        f"(**{hf.samples_per_s / best[GLIBC_NAME].samples_per_s:.2f}×**); page faults per "
        f"million samples {1e6 * best[GLIBC_NAME].faults / best[GLIBC_NAME].samples:,.0f} "
        f"against {1e6 * hf.faults / hf.samples:,.0f}; samples per actor CPU-second "
        f"{best[GLIBC_NAME].samples / best[GLIBC_NAME].actor_cpu_s:,.0f} against "
        f"{hf.samples / hf.actor_cpu_s:,.0f}.",
        f"- Utilisation, 2 actors, uniform runs: "
        f"{', '.join(f'{u:.0%}' for u in ps['uniform_util'])}; duplicate-build ratio "
        f"{uj.duplicate_build_ratio:.2f} ({uj.builds} builds of {uj.arms_built} arms).",
        f"- Shrinking active set (`successive_elimination`, cold job, "
        f"{ps['se_final'].samples:,} samples in {ps['se_wall']:.2f} s, "
        f"{ps['se_final'].active} arm(s) left): utilisation "
        f"{', '.join(f'{u:.0%}' for u in ps['se_util'])}; duplicate-build ratio "
        f"{sj.duplicate_build_ratio:.2f} ({sj.builds} builds of {sj.arms_built} arms); "
        f"busy s by actor {', '.join(f'{v:.2f}' for v in sj.busy_by_actor.values())}.",
        "",
        "Time from a cold job's start to its first anytime result (first batch of "
        f"{BATCH:,} pulls over {ARMS} arms; every arm is built first):",
        "",
        "| sampler | first result (s) |",
        "|---|---:|",
    ]
    lines += [f"| {k} | {v:.3f} |" for k, v in first.items()]
    lines += [
        "",
        "Actor memory per job (2 actors, summed; RSS from psutil):",
        "",
        "| arms | spec (MB) | line cache (MB) | RSS idle (MB) | RSS holding the job "
        "(MB) | RSS after it ended (MB) | duplicate builds |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for m in memory:
        lines.append(
            f"| {m['arms']} | {m['spec_mb']:.2f} | {m['cache_mb']:.1f} | "
            f"{m['rss_idle_mb']:.0f} | {m['rss_held_mb']:.0f} | "
            f"{m['rss_after_mb']:.0f} | {m['dup']:.2f} |"
        )
    text = "\n".join(lines) + "\n"
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "pool.md").write_text(text)
    sys.stdout.write(text)
    _plot(best, ps, efficiency)
    # The targets: throughput scaling on long jobs (the pool's throughput
    # configuration) and per-core efficiency. The 50 ms row is the latency
    # configuration; it is reported, and flagged when below the target.
    ok = scaling_long >= TARGET_SCALING and eff_paired >= TARGET_EFFICIENCY
    if not ok:
        log.error(
            "below target: scaling %.2f on long jobs (%.0f ms calls), efficiency %.2f",
            scaling_long,
            LONG_CALL_S * 1e3,
            eff_paired,
        )
    if scaling < TARGET_SCALING:
        log.warning("with 50 ms calls the scaling is %.2f (below %.1f)", scaling, TARGET_SCALING)
    return 0 if ok else 1


def _plot(best: dict[str, Run], ps: dict[str, Any], efficiency: dict[str, float]) -> None:
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    names = list(best)
    vals = [best[k].samples_per_s / 1e3 for k in names]
    bars = ax1.bar(
        range(len(names)),
        vals,
        color=["#888", "#aaa", "#4a7ab5", "#2b5b95", "#bbb", "#6a9ad5", "#1b3b65", "#c06040"][
            : len(names)
        ],
    )
    for b, k in zip(bars, names, strict=True):
        ax1.text(
            b.get_x() + b.get_width() / 2,
            b.get_height(),
            f"{efficiency[k]:.0%}/core",
            ha="center",
            va="bottom",
            fontsize=8,
        )
    ax1.set_xticks(range(len(names)), [n.replace(", ", "\n") for n in names], fontsize=8)
    ax1.set_ylabel("thousand samples / s")
    ax1.set_title("throughput (warm caches)")
    width = 0.35
    for i, (key, label) in enumerate(
        (("uniform_util", "uniform"), ("se_util", "successive elimination"))
    ):
        u = ps[key]
        ax2.bar(np.arange(len(u)) + i * width, [100 * x for x in u], width, label=label)
    ax2.set_xticks(
        np.arange(len(ps["uniform_util"])) + width / 2,
        [f"actor {i}" for i in range(len(ps["uniform_util"]))],
    )
    ax2.set_ylabel("busy %")
    ax2.set_ylim(0, 105)
    ax2.set_title("utilisation, 2 actors")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(OUT / "pool.png", dpi=120)


if __name__ == "__main__":
    sys.exit(main())
