"""Jobs: the lifecycle of a job (submit, run, checkpoint, resume, cancel).

:class:`JobManager` runs each job as an asyncio task in the server's event
loop: it waits ``queued`` for one of ``max_running_jobs`` slots, fits (or
finds) its shape, builds the arms (a :class:`GraspEvaluator`) and drives a
:class:`~graspbandit.service.coordinator.Coordinator` against a sampler from
the configured :class:`~graspbandit.service.backends.SamplerBackend`. The
numpy work happens in worker threads (the local sampler) or on the Ray pool;
the loop only schedules, and every store call runs on the
:class:`~graspbandit.service.store.StoreThread`.

A job's ``deadline_s`` counts from the request's arrival: the wait for a
slot, the fit of an inline shape and the arms' set-up are inside it, and the
coordinator starts with that time already spent. The set-up overlaps the
sampling (:mod:`~graspbandit.service.availability`); a stopped job's answer
carries ``timings`` (``fit_s``, ``setup_s``, ``sampling_s``, ``queued_s``).

Every ``checkpoint_interval_s`` a running job's latest answer and
``Coordinator.checkpoint()`` are written to the store, and again at shutdown.
On start-up, jobs the store lists as ``queued`` or ``running`` are resumed —
from their checkpoint when they have one (samples continue from there, the
policy state restored exactly), else from scratch.

What is checked before a job is stored is in :mod:`~graspbandit.service.admission`;
what a job looks like to a caller, in :mod:`~graspbandit.service.views` and
:mod:`~graspbandit.service.reads`.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import secrets
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graspbandit.api import JobCreate, JobStatus, ShapeCreate, ShapeRef
from graspbandit.api.grasps import random_grasps
from graspbandit.service import admission
from graspbandit.service.admission import WaitEstimator
from graspbandit.service.backends import CountingSampler, SamplerBackend
from graspbandit.service.coordinator import (
    Answer,
    Coordinator,
    JobConfig,
    StopReason,
    make_job_policy,
)
from graspbandit.service.evaluators import EvaluatorCache
from graspbandit.service.faults import JobConflict, NotFound, ServiceFault
from graspbandit.service.metrics import Metrics
from graspbandit.service.sampling import Sampler, SamplerError
from graspbandit.service.settings import Settings
from graspbandit.service.shapes import ShapeService, fit_deadline_at
from graspbandit.service.store import (
    ACTIVE_STATUSES,
    STORE_ERRORS,
    ClusterJobLimit,
    IdempotencyConflict,
    JobRow,
    Store,
    StoreThread,
)
from graspbandit.service.views import answer_fields, arms_table
from graspbandit.workers.errors import GraspBanditError
from graspbandit.workers.evaluator import validate_plans
from graspbandit.workers.nominal import nominal_order_of

__all__ = ["JobManager", "LiveJob"]

log = logging.getLogger(__name__)

_STATUS_OF_STOP = {StopReason.CANCELLED: JobStatus.CANCELLED, StopReason.FAILED: JobStatus.FAILED}


@dataclass
class LiveJob:
    """A job this process is running (or about to)."""

    row: JobRow
    task: asyncio.Task[None] | None = None
    coordinator: Coordinator | None = None
    plans: list[np.ndarray] | None = None
    sampler: Sampler | None = None
    running_since: float | None = None  # time.monotonic() when it took a slot
    arrived: float | None = None  # time.monotonic() of the request (None: resumed)
    fit_s: float | None = None  # seconds spent fitting (or finding) the shape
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

    def answer(self) -> dict[str, Any] | None:
        """The anytime answer of the coordinator (None before its first batch); its
        ``stop_reason`` stays None until the row records the end."""
        coord = self.coordinator
        if coord is None or coord.latest is None:
            return None
        fields = answer_fields(coord.latest, self.plans, coord.policy.active_)
        fields["timings"] = self.timings()
        if self.row.status in ACTIVE_STATUSES:
            fields["stop_reason"] = None
        return fields

    def timings(self) -> dict[str, float | None]:
        """Where the job's time went so far: ``queued_s`` (arrival to a slot), ``fit_s``
        (the shape), ``setup_s`` (the arms' line distributions, overlapping the sampling;
        None while it runs), ``sampling_s`` (first batch sent to the stop)."""
        coord = self.coordinator
        queued = None
        if self.arrived is not None and self.running_since is not None:
            queued = self.running_since - self.arrived
        out: dict[str, float | None] = {"queued_s": queued, "fit_s": self.fit_s}
        out["setup_s"] = None if coord is None else coord.setup.setup_s()
        out["sampling_s"] = None
        if coord is not None and coord.first_batch_s is not None:
            out["sampling_s"] = coord.elapsed_s - coord.first_batch_s
        return out


class JobManager:
    """Submits, runs, checkpoints, resumes and cancels jobs (reading them: ``JobReads``)."""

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
        self.live: dict[str, LiveJob] = {}  # the jobs this process runs, by job id
        self._slots = asyncio.Semaphore(settings.max_running_jobs)
        self._waits = WaitEstimator(settings.max_running_jobs)
        self._backend_ready = asyncio.Event()
        self._closing = False
        self._writes: set[asyncio.Future[None]] = set()
        self._reserved: collections.Counter[str] = collections.Counter()
        self._reserving: list[float] = []  # deadlines of the rows being written
        self._evaluators = EvaluatorCache(settings.evaluator_cache_size)
        metrics.jobs_running.set_function(lambda: self._count(JobStatus.RUNNING))
        metrics.jobs_queued.set_function(lambda: self._count(JobStatus.QUEUED))
        metrics.expected_wait.set_function(self.expected_wait_s)

    def _count(self, status: str) -> int:
        return sum(1 for j in self.live.values() if j.status == status)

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
        tasks = [j.task for j in self.live.values() if j.task is not None]
        for t in tasks:
            t.cancel()
        if tasks:
            await asyncio.gather(*tasks, return_exceptions=True)
        if self._writes:
            await asyncio.gather(*self._writes, return_exceptions=True)

    # ---------------------------------------------------------- admission
    async def submit(
        self,
        owner: str,
        body: JobCreate,
        idempotency_key: str | None = None,
        *,
        arrived: float | None = None,
    ) -> JobRow:
        """Validate, admit and start a job; returns its row at once (status ``queued``).

        ``arrived`` (``time.monotonic()``, default now): when the request came; the
        job's deadline counts from it.

        Raises the domain errors of :mod:`~graspbandit.service.admission`,
        :class:`NotFound` for an unknown shape and :class:`JobConflict` for a
        reused ``Idempotency-Key``.
        """
        arrived = time.monotonic() if arrived is None else arrived
        st = self.settings
        admission.check_ready(st, self.backend.name, self.backend.ready)
        admission.check_job_limits(st, body)
        policy = admission.resolve_policy(st, body)
        plans: list[np.ndarray] | None = None
        if body.grasps is not None:
            plans = validate_plans([g.lines for g in body.grasps], "body.grasps")
        if isinstance(body.shape, ShapeRef):
            sid = body.shape.id
            stored_shape = await self.db(self.store.get_shape, sid, owner)
            if stored_shape is None:
                raise NotFound("shape", sid, "body.shape.id")
            if body.setup == "exact":
                shape = ShapeCreate.model_validate(stored_shape.request)
                admission.check_exact_memory(shape.observations)
        else:
            sid = self.shapes.prepare(body.shape, "body.shape")
        idem: tuple[str, str] | None = None
        if idempotency_key is not None:
            idem = (idempotency_key, admission.request_hash(body))
            try:
                existing = await self.db(self.store.find_idempotent, owner, *idem)
            except IdempotencyConflict as exc:
                raise JobConflict(exc.job_id) from None
            if existing is not None:
                return existing
        mine = sum(1 for j in self.live.values() if j.row.owner == owner)
        mine += self._reserved[owner]
        admission.check_capacity(st, mine, len(self.live) + sum(self._reserved.values()))
        deadline = body.budget.deadline_s or st.default_deadline_s
        if body.budget.deadline_s is not None:  # a job that asked for an answer in time
            try:
                admission.check_in_time(st, deadline, self.expected_wait_s())
            except ServiceFault:
                self.metrics.jobs_rejected_late.inc()
                raise
        row = JobRow(
            id=f"job_{secrets.token_hex(10)}",
            owner=owner,
            status=JobStatus.QUEUED,
            request=body.model_dump(mode="json"),
            settings=admission.job_settings(st, body, policy, self.backend.name),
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
            self._launch(stored, plans, arrived)
            return stored
        except IdempotencyConflict as exc:
            raise JobConflict(exc.job_id) from None
        except ClusterJobLimit as exc:  # max_cluster_jobs, counted in the shared store
            raise admission.cluster_full(st, exc.active, exc.limit) from None
        finally:
            self._reserved[owner] -= 1
            self._reserving.remove(deadline)

    def expected_wait_s(self) -> float:
        """Seconds a job submitted now would wait ``queued`` for a running slot."""
        now = time.monotonic()
        running = [
            (now - j.running_since, j.deadline_s)
            for j in self.live.values()
            if j.running_since is not None
        ]
        # Jobs ahead: queued ones, in submission order, then rows being written.
        queued = [j.deadline_s for j in self.live.values() if j.running_since is None]
        return self._waits.expected_wait_s(running, queued + self._reserving)

    def _launch(
        self, row: JobRow, plans: list[np.ndarray] | None = None, arrived: float | None = None
    ) -> LiveJob:
        live = LiveJob(row=row, plans=plans, arrived=arrived)
        self.live[row.id] = live
        live.task = asyncio.create_task(self._run(live), name=f"job {row.id}")
        return live

    # ---------------------------------------------------------- execution
    async def _set(self, live: LiveJob, *, wait: bool = True, **fields: Any) -> None:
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

    async def _run(self, live: LiveJob) -> None:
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
                    status=JobStatus.RUNNING,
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
            await self._end_without_result(live, JobStatus.CANCELLED, None)
        except (ServiceFault, GraspBanditError) as exc:
            reason = exc.message if isinstance(exc, ServiceFault) else str(exc)
            log.warning("job %s failed: %s", live.id, reason)
            await self._end_without_result(live, JobStatus.FAILED, reason)
        except Exception as exc:
            log.exception("job %s failed", live.id)
            await self._end_without_result(live, JobStatus.FAILED, f"{type(exc).__name__}: {exc}")
        finally:
            if live.sampler is not None:
                self.backend.release(live.sampler)
            live.started.set()
            live.done.set()
            self.live.pop(live.id, None)

    async def _prepare(self, live: LiveJob) -> Coordinator:
        """Shape, plans, arms, sampler and policy of a job (restored from its checkpoint)."""
        row = live.row
        if not row.request:  # a light row: load the body
            full = await self.db(self.store.get_job, row.id)
            assert full is not None
            row.request, row.plans, row.checkpoint = full.request, full.plans, full.checkpoint
        body = JobCreate.model_validate(row.request)
        t0 = time.monotonic()
        fit: dict[str, Any] | None = None  # how the inline shape was fitted, for the settings
        if not isinstance(body.shape, ShapeRef):
            # A job that asked for a deadline bounds its shape's fit (docs/core.md).
            fit_deadline = None
            if body.budget.deadline_s is not None:
                start = t0 if live.arrived is None else live.arrived
                fit_deadline = fit_deadline_at(start, body.budget.deadline_s, t0)
            fitted, source = await self.shapes.for_job(row.owner, body.shape, "shape", fit_deadline)
            fit = {"source": source, "cut_short": fitted.cut_short}
            if source == "fitted" and fitted.fit is not None:
                fit.update((k, fitted.fit[k]) for k in ("time_budget_s", "seconds", "stages"))
        else:
            assert row.shape_id is not None
            fitted = await self.shapes.fitted(row.shape_id)
        live.fit_s = time.monotonic() - t0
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
            plans = list(random_grasps(com, rho, body.generate.count, rng))
        live.plans = plans
        settings = dict(
            row.settings, center_of_mass=[float(c) for c in com], torque_scale=float(rho)
        )
        if fit is not None:
            settings["fit"] = fit
        update: dict[str, Any] = {"settings": settings}
        if row.plans is None:
            update["plans"] = [p.tolist() for p in plans]
        await self._set(live, wait=False, **update)
        # Cheap (no line set-up happens here): on the loop, not behind numpy work in a pool.
        evaluator = self._evaluators.get(fitted, plans, body, com, rho)
        live.sampler = self.backend.sampler(
            evaluator,
            job_id=row.id,
            shared=self.settings.evaluator_cache_size > 0,
            deadline_s=live.deadline_s,
        )
        sampler = CountingSampler(live.sampler, self.metrics)
        s = row.settings
        overlap = body.budget.deadline_s is not None
        order = None
        if overlap and s.get("setup_order") == "nominal":
            # Most promising plans built first: tens of ms for 1,000 plans, off the loop.
            order = tuple((await asyncio.to_thread(nominal_order_of, evaluator)).tolist())
        config = JobConfig(
            seed=body.seed,
            budget=s["budget"]["samples"],
            deadline_s=s["budget"]["deadline_s"],
            batch_size=s["batch_size"],
            max_batch_size=s.get("max_batch_size"),
            batch_growth=s.get("batch_growth"),  # absent in jobs stored before #15
            max_in_flight=s["max_in_flight"],
            snapshot_interval_s=self.settings.snapshot_interval_s,
            top_k=body.top_k,
            # Set-up overlaps sampling for a job that asked for a deadline (the robot's
            # call); without one, arms build in their pulls and a seeded job repeats.
            overlap_setup=overlap,
            setup_order=order,
        )
        if row.checkpoint:
            return Coordinator.from_checkpoint(row.checkpoint, sampler, config)
        name, params = admission.policy_args(self.settings, body)
        policy = make_job_policy(name, sampler, config, **params)
        # The deadline counts from the request's arrival: the queue and the fit are spent.
        spent = 0.0 if live.arrived is None else time.monotonic() - live.arrived
        return Coordinator(policy, sampler, config, elapsed_s=spent)

    async def _checkpoints(self, live: LiveJob, coord: Coordinator) -> None:
        """Write the latest snapshot and checkpoint every ``checkpoint_interval_s``."""
        while True:
            await asyncio.sleep(self.settings.checkpoint_interval_s)
            snap = coord.latest
            if snap is None or coord.final is not None:
                continue
            fields = answer_fields(snap, live.plans, coord.policy.active_)
            ckpt = coord.checkpoint()
            now = time.time()
            live.row.snapshot, live.row.updated_at = fields, now
            try:
                await self.db(
                    self.store.update_job, live.id, snapshot=fields, checkpoint=ckpt, updated_at=now
                )
            except STORE_ERRORS as exc:  # e.g. a full disk: keep sampling, retry next time
                log.warning("could not checkpoint job %s: %s", live.id, exc)

    async def _finish(self, live: LiveJob, coord: Coordinator, final: Answer) -> None:
        status = _STATUS_OF_STOP.get(final.stop_reason, JobStatus.DONE)
        fields = answer_fields(final, live.plans, coord.policy.active_)
        fields["timings"] = live.timings()
        result = {"job": fields, "arms": arms_table(coord.policy)}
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

    async def _end_without_result(self, live: LiveJob, status: str, error: str | None) -> None:
        coord = live.coordinator
        update: dict[str, Any] = {
            "status": status,
            "error": error,
            "finished_at": time.time(),
            "checkpoint": None,
        }
        if coord is not None and coord.latest is not None:
            update["snapshot"] = answer_fields(coord.latest, live.plans, coord.policy.active_)
            update["snapshot"]["timings"] = live.timings()
            update["result"] = {"job": update["snapshot"], "arms": arms_table(coord.policy)}
        try:
            await self._set(live, **update)
        except STORE_ERRORS as exc:  # the answer stays in memory for waiting callers
            log.error("could not record the end of job %s: %s", live.id, exc)
        self.metrics.jobs_finished.labels(status, status).inc()

    def _persist_for_resume(self, live: LiveJob, coord: Coordinator | None) -> None:
        """At shutdown: keep the job queued/running with its checkpoint (synchronous)."""
        update: dict[str, Any] = {}
        if coord is not None:
            update["checkpoint"] = coord.checkpoint()
            snap = coord.latest
            if snap is not None:
                fields = answer_fields(snap, live.plans, coord.policy.active_)
                fields["stop_reason"] = None
                update["snapshot"] = fields
        try:
            if update:
                self.store.update_job(live.id, **update)
        except Exception:
            log.exception("could not checkpoint job %s at shutdown", live.id)

    # ------------------------------------------------------------- control
    def own(self, job_id: str, owner: str) -> LiveJob | None:
        """The live job ``job_id`` of ``owner`` (None: not live here); :class:`NotFound` for
        a live job of another owner."""
        live = self.live.get(job_id)
        if live is not None and live.row.owner != owner:
            raise NotFound("job", job_id)
        return live

    async def cancel(self, job_id: str, owner: str) -> None:
        """Stop a live job (status ``cancelled``); a stopped job is left as it is."""
        live = self.own(job_id, owner)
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

    async def wait(self, job_id: str) -> None:
        """Until the job stops (returns at once for a finished job).

        A job running on another replica (or waiting for one to take it over) is
        followed through the store, every ``snapshot_interval_s``."""
        while True:
            live = self.live.get(job_id)
            if live is not None:
                await live.done.wait()
            # Stopped here, but its final row may not be stored (the store was down): the
            # answer is what the store says, so follow it until the row is final.
            row = await self.db(self.store.get_job, job_id, light=True)
            if row is None or row.status not in ACTIVE_STATUSES:
                return
            await asyncio.sleep(self.settings.snapshot_interval_s)

    def abandon(self, job_id: str) -> None:
        """Stop a job another replica took over, without writing it (the fence refuses)."""
        live = self.live.get(job_id)
        if live is not None and live.task is not None and not live.done.is_set():
            live.task.cancel()

    def resume(self, row: JobRow) -> None:
        """Run a job this replica just took over (from its checkpoint)."""
        if row.id not in self.live:
            log.info("resuming job %s taken over from another replica", row.id)
            self._launch(row)
