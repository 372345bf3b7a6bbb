"""Admission: request limits, quotas, policy resolution and deadline admission.

Everything :meth:`~graspbandit.service.jobs.JobManager.submit` checks before a
job is stored, as functions of the settings and the request that raise the
service's domain errors (:mod:`graspbandit.service.faults`:
:class:`LimitExceeded`, :class:`TooManyJobs`, :class:`Saturated`, ...);
:mod:`graspbandit.service.errors` maps them to HTTP.

Deadline admission
------------------

A job with a deadline that waits ``queued`` behind other jobs is answered
late however well it samples once it runs: a 0.5-s plan admitted behind
sixty others comes back after seconds. :class:`WaitEstimator` predicts the
wait so that :meth:`~graspbandit.service.jobs.JobManager.submit` can refuse the
job at once (:class:`Saturated`, with a time to retry after) instead (the robot backs off
or asks another replica), while the wait is still small against the
deadline.

The prediction replays the queue in order: every running job frees its slot
after its *expected run time* minus the time it has run so far, and every
queued job ahead of the new one then holds the earliest free slot for its
expected run time. A job's expected run time is its deadline times a ratio
learned from finished jobs (an exponentially weighted mean of run time ÷
deadline, since most jobs stop at their deadline and some stop earlier, on
their budget or confidence target); before any job has finished the ratio
is 1. Run time counts from the slot being taken, fitting included.

Across replicas
---------------

The per-key limit (``max_jobs_per_key``) and the cluster-wide cap
(``max_cluster_jobs``: queued + running jobs of every replica) are counted in
the shared store, in the transaction that creates the job
(:meth:`~graspbandit.service.store.Store.create_job`); :func:`cluster_full` is
the 503 of the latter. The room (:func:`check_capacity`) and the expected wait
are this replica's own, and rightly so: a job waits only for its own
replica's slots, and samples only on its own replica's sampler actors (each
replica's Ray pool starts actors of its own, each reserving its CPU), so
other replicas' jobs neither delay its start nor share its workers
(docs/reliability.md, "Admission across replicas").
"""

from __future__ import annotations

import hashlib
import heapq
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from graspbandit.api import JobCreate
from graspbandit.api.models import ShapeRef
from graspbandit.service.faults import (
    InvalidRequest,
    LimitExceeded,
    NotReady,
    Saturated,
    TooManyJobs,
)
from graspbandit.service.policies import DEFAULT_POLICY, get_policy_class, make_policy
from graspbandit.service.settings import Settings
from graspbandit.service.shapes import canonical_json
from graspbandit.workers.errors import ValidationError
from graspbandit.workers.gpis import MEMORY_LIMIT_BYTES
from graspbandit.workers.quality import quality_upper_bound
from graspbandit.workers.uncertainty import FrictionDist, Perturbation

__all__ = [
    "WaitEstimator",
    "batch_growth",
    "check_capacity",
    "check_exact_memory",
    "check_in_time",
    "check_job_limits",
    "check_ready",
    "cluster_full",
    "job_settings",
    "max_batch_size",
    "policy_args",
    "request_hash",
    "resolve_policy",
    "resolve_uncertainty",
]


@dataclass
class WaitEstimator:
    """Expected queueing delay of a new job, from the live jobs' deadlines.

    Parameters
    ----------
    slots : int
        Jobs that run at once (``max_running_jobs``).
    smoothing : float
        Weight of the newest finished job in the run-time ratio (0 < smoothing ≤ 1).
    max_ratio : float
        Ratios above this are clipped (a job whose shape had to be fitted
        first can run several times its deadline; one such job must not shut
        admission for minutes).
    """

    slots: int
    smoothing: float = 0.2
    max_ratio: float = 2.0
    ratio: float = 1.0
    observed: int = 0

    def __post_init__(self) -> None:
        if self.slots < 1:
            raise ValueError(f"slots must be at least 1, got {self.slots}")
        if not 0 < self.smoothing <= 1:
            raise ValueError(f"smoothing must be in (0, 1], got {self.smoothing}")

    def observe(self, run_s: float, deadline_s: float) -> None:
        """A job that held a slot for ``run_s`` seconds under a ``deadline_s`` deadline."""
        if not deadline_s > 0 or not run_s >= 0:
            return
        r = min(self.max_ratio, run_s / deadline_s)
        self.ratio = (
            r if self.observed == 0 else ((1 - self.smoothing) * self.ratio + self.smoothing * r)
        )
        self.observed += 1

    def expected_run_s(self, deadline_s: float) -> float:
        """Expected slot time of a job with this deadline."""
        return self.ratio * deadline_s

    def expected_wait_s(
        self, running: Iterable[tuple[float, float]], queued: Iterable[float]
    ) -> float:
        """Seconds until a new job would get a slot.

        Parameters
        ----------
        running : iterable of (elapsed_s, deadline_s)
            The jobs holding slots: how long each has run, and its deadline.
        queued : iterable of float
            Deadlines of the jobs waiting ahead of the new one, in queue order.
        """
        free = [max(0.0, self.expected_run_s(d) - e) for e, d in running]
        free += [0.0] * max(0, self.slots - len(free))
        heapq.heapify(free)
        while len(free) > self.slots:  # more running than slots (slots were lowered)
            heapq.heappop(free)
        for d in queued:
            t = heapq.heappop(free)
            heapq.heappush(free, t + self.expected_run_s(d))
        return free[0]


# ------------------------------------------------------------------- requests
def request_hash(body: JobCreate) -> str:
    """SHA-256 of the canonical request body (an ``Idempotency-Key`` binds to it)."""
    return hashlib.sha256(canonical_json(body.model_dump(mode="json")).encode()).hexdigest()


def check_job_limits(settings: Settings, body: JobCreate) -> None:
    """Raise :class:`LimitExceeded` for a job over the configured limits, naming the field
    (``size``: a count of grasps or lines, else a value)."""
    n = body.num_grasps
    if n > settings.max_grasps:
        name = "body.grasps" if body.grasps is not None else "body.generate.count"
        raise LimitExceeded(
            name, f"{n} grasp plans exceed the limit of {settings.max_grasps}", size=True
        )
    lines = 2 * n
    if body.grasps is not None:
        for i, g in enumerate(body.grasps):
            if len(g.lines) > settings.max_lines_per_grasp:
                raise LimitExceeded(
                    f"body.grasps[{i}].lines",
                    f"{len(g.lines)} lines of action exceed the limit of "
                    f"{settings.max_lines_per_grasp} per grasp plan",
                )
        lines = sum(len(g.lines) for g in body.grasps)
    if lines > settings.max_total_lines:
        raise LimitExceeded(
            "body.grasps",
            f"{lines} lines of action in all exceed the limit of {settings.max_total_lines}",
            size=True,
        )
    if body.line_points > settings.max_line_points:
        raise LimitExceeded(
            "body.line_points",
            f"{body.line_points} exceeds the limit of {settings.max_line_points}",
        )
    if body.setup == "exact" and not isinstance(body.shape, ShapeRef):
        check_exact_memory(body.shape.observations)  # a stored shape: at submit, from its row
    if body.budget.samples is not None and body.budget.samples > settings.max_budget_samples:
        raise LimitExceeded(
            "body.budget.samples",
            f"{body.budget.samples} exceeds the limit of {settings.max_budget_samples}",
        )
    if body.budget.deadline_s is not None and body.budget.deadline_s > settings.max_deadline_s:
        raise LimitExceeded(
            "body.budget.deadline_s",
            f"{body.budget.deadline_s} s exceeds the limit of {settings.max_deadline_s:g} s",
        )


def check_exact_memory(obs: Any) -> None:
    """:class:`LimitExceeded` on ``body.setup`` when the exact route's N×N factor for
    these observations would pass the core's memory bound (refused before any work)."""
    n = len(obs.points) if hasattr(obs, "points") else obs.cells
    if getattr(obs, "observed", None) is not None:
        n = sum(sum(r) for r in obs.observed)
    need = 24 * n * n
    if need > MEMORY_LIMIT_BYTES:
        raise LimitExceeded(
            "body.setup",
            f"the exact route for {n:,} training points needs about {need / 2**30:.1f} GiB, "
            f"over the memory limit of {MEMORY_LIMIT_BYTES / 2**30:.1f} GiB; use 'lowrank'",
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
            raise InvalidRequest(
                "give the confidence target in 'confidence', not in 'policy_params'",
                [(f"body.policy_params.{k}", "conflicts with 'confidence'") for k in clash],
            )
        params["epsilon"] = body.confidence.epsilon
        params["delta"] = body.confidence.delta
    return name, params


def resolve_uncertainty(body: JobCreate) -> tuple[FrictionDist, Perturbation | None]:
    """The job's friction distribution and its pose and finger perturbation (None when
    the lines stay as planned); the perturbation's copies are seeded by the job's seed."""

    def plain(model: Any) -> Any:
        return model.model_dump() if hasattr(model, "model_dump") else model

    try:
        friction = FrictionDist.of(plain(body.friction))
        perturbation = Perturbation.of(
            plain(body.pose_uncertainty),
            plain(body.finger_noise),
            body.perturbation_draws,
            seed=body.seed,
        )
    except ValidationError as exc:
        field = f"body.{exc.field}"
        raise InvalidRequest(f"{field}: {exc.reason}", [(field, exc.reason)]) from None
    return friction, perturbation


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
        bound = quality_upper_bound(resolve_uncertainty(body)[0].upper)
        policy = make_policy(name, body.num_grasps, bound, **probe)
    except ValidationError as exc:
        raise InvalidRequest(
            f"{_policy_field(exc.field)}: {exc.reason}",
            [(_policy_field(exc.field), exc.reason)],
            code="invalid_input",
        ) from None
    except TypeError as exc:  # an unknown keyword
        raise InvalidRequest(
            f"body.policy_params: {exc}", [("body.policy_params", str(exc))], code="invalid_input"
        ) from None
    full = {k: v for k, v in policy.params().items() if k != "seed"}
    return name, full


# ------------------------------------------------------------ quotas and room
def check_ready(settings: Settings, backend: str, ready: bool) -> None:
    """:class:`NotReady` while the ``backend`` sampler is starting."""
    if not ready:
        raise NotReady(
            f"the {backend} sampler is starting; retry shortly (see /readyz)",
            settings.retry_after_s,
        )


def check_capacity(settings: Settings, mine: int, live: int) -> None:
    """:class:`TooManyJobs` when the caller's key already has ``mine`` queued or running
    jobs at its limit; :class:`Saturated` when the server holds ``live`` jobs, as many as
    it runs and queues."""
    if mine >= settings.max_jobs_per_key:
        raise TooManyJobs(
            f"this key already has {mine} queued or running jobs (the limit is "
            f"{settings.max_jobs_per_key}); wait for one to finish",
            settings.retry_after_s,
        )
    capacity = settings.max_running_jobs + settings.max_queued_jobs
    if live >= capacity:
        raise Saturated(
            f"the server is running and queueing {capacity} jobs (max_running_jobs + "
            "max_queued_jobs); retry later",
            settings.retry_after_s,
        )


def cluster_full(settings: Settings, active: int, limit: int) -> Saturated:
    """The :class:`Saturated` (503) of a job the store refused: ``active`` queued or running
    jobs of every replica, at the cluster-wide cap ``limit`` (``max_cluster_jobs``)."""
    return Saturated(
        f"the service is running and queueing {active} jobs across its replicas (the "
        f"cluster-wide limit max_cluster_jobs is {limit}); retry later",
        settings.retry_after_s,
    )


def check_in_time(settings: Settings, deadline_s: float, wait_s: float) -> None:
    """:class:`Saturated` for a job that would wait ``wait_s`` for a running slot, more
    than ``admission_max_wait`` of its deadline (0 turns this off)."""
    limit = settings.admission_max_wait * deadline_s
    if limit <= 0 or wait_s <= limit:
        return
    raise Saturated(
        f"a running slot is expected to free in {wait_s:.2f} s, more than "
        f"{settings.admission_max_wait:.0%} of this job's {deadline_s:g}-s "
        "deadline; retry later or elsewhere",
        max(1, min(settings.retry_after_s, math.ceil(wait_s))),
    )


# ------------------------------------------------------------- job settings
def max_batch_size(settings: Settings, backend: str, deadline_s: float) -> int | None:
    """``JobConfig.max_batch_size`` of a job with this deadline (None: fixed batches).

    On the Ray pool a job with a deadline of at least
    ``pool_auto_batch_deadline_s`` follows the pool's preferred batch size
    (full calls for every actor), up to ``pool_max_batch_size``; shorter
    plans keep ``pool_batch_size``, which serves many of them at once best.
    """
    st = settings
    if (
        backend == "local"
        or deadline_s < st.pool_auto_batch_deadline_s
        or st.pool_max_batch_size <= st.pool_batch_size
    ):
        return None
    return st.pool_max_batch_size


def batch_growth(settings: Settings, backend: str, deadline_s: float) -> float | None:
    """``JobConfig.batch_growth`` of a job with this deadline: ``pool_batch_growth`` for
    the jobs whose batches follow the pool's size (:func:`max_batch_size`), else None."""
    if max_batch_size(settings, backend, deadline_s) is None or settings.pool_batch_growth <= 0:
        return None
    return settings.pool_batch_growth


def job_settings(
    settings: Settings,
    body: JobCreate,
    policy: tuple[str, dict[str, Any]],
    backend: str,
) -> dict[str, Any]:
    """What a job runs with, resolved at admission and stored with it (``JobOut.settings``)."""
    name, params = policy
    deadline = body.budget.deadline_s or settings.default_deadline_s
    friction, perturbation = resolve_uncertainty(body)
    moved = {} if perturbation is None else perturbation.to_dict()
    return {
        "policy": name,
        "policy_params": params,
        "friction": friction.to_dict(),
        "pose_uncertainty": moved.get("pose_uncertainty") if body.pose_uncertainty else None,
        "finger_noise": moved.get("finger_noise") if body.finger_noise else None,
        "perturbation_draws": moved.get("perturbation_draws"),
        "line_points": body.line_points,
        "setup": body.setup,
        # The order of the set-up that overlaps sampling (jobs with a deadline only).
        "setup_order": settings.setup_order if body.budget.deadline_s is not None else None,
        "center_of_mass": body.center_of_mass,
        "torque_scale": body.torque_scale,
        "budget": {"samples": body.budget.samples, "deadline_s": deadline},
        "confidence": None if body.confidence is None else body.confidence.model_dump(),
        "seed": body.seed,
        "top_k": body.top_k,
        "num_grasps": body.num_grasps,
        "generate": None if body.generate is None else body.generate.model_dump(),
        "batch_size": settings.batch_size if backend == "local" else settings.pool_batch_size,
        "max_batch_size": max_batch_size(settings, backend, deadline),
        "batch_growth": batch_growth(settings, backend, deadline),
        "max_in_flight": settings.max_in_flight,
        "sampler": backend,
        "reward_bound": quality_upper_bound(friction.upper),
    }
