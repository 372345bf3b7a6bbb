"""Shapes: observations → fitted GPIS + centre of mass, content-addressed and cached.

A shape's id is a hash of its canonical request (observations and GPIS spec),
so identical observations always name the same shape and are fitted once. The
fitted record (the full ``gp``, centre of mass, torque scale) is stored with
the observations; a shape not in memory — after a restart, or evicted from the
LRU — is rebuilt with ``GPIS.from_params(record).fit(observations)``, which
fits nothing and gives the same posterior bit for bit.

Fitting runs in a worker thread (bounded by ``max_concurrent_fits``) so the
event loop keeps serving; two requests for the same new shape share one fit.

A job with a deadline fits its inline shape within a time budget
(:meth:`ShapeService.for_job`, ``FIT_DEADLINE_SHARE`` of the deadline left when
the fit starts, the conditioning and centre of mass included). A fit
the budget cut short serves that job but is never stored or cached as the
shape's fit; it is kept in memory as *provisional*. A second call with the same
observations uses it too and starts the full fit in the background, which is
stored and cached; later calls find it. (A robot that sends a new view on every
call never pays for a full fit it would not reuse.) A shape is stored only once
fully fitted, so its id reads 404 (``GET /v1/shapes/{id}``, a ``ShapeRef``)
until then.
A shape is visible to the keys that created (or referenced it by content);
others get a 404.
"""

from __future__ import annotations

import asyncio
import collections
import hashlib
import json
import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from graspbandit.api import (
    GPSpec,
    GridObservationsIn,
    PointObservationsIn,
    ShapeCreate,
    ShapeOut,
    WorkspaceIn,
)
from graspbandit.service.errors import field_prefix
from graspbandit.service.faults import InvalidRequest, LimitExceeded, NotFound
from graspbandit.service.metrics import Metrics
from graspbandit.service.settings import Settings
from graspbandit.service.store import ShapeRow, Store, StoreThread
from graspbandit.workers.errors import GraspBanditError, ValidationError
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.observations import GridObservations, PointObservations

__all__ = [
    "FittedShape",
    "PostFitCost",
    "ShapeService",
    "check_shape_limits",
    "fit_deadline_at",
    "shape_id",
    "to_core_observations",
]

log = logging.getLogger(__name__)

FIT_SEED = 0
"""Seed of every server-side GPIS fit (restarts and subsets), so a fit is reproducible."""

FIT_DEADLINE_SHARE = 0.6
"""Share of a job's deadline left when its inline shape's fit starts that the
whole fit may take (:func:`fit_deadline_at`): the hyperparameter optimisation,
then the conditioning and centre of mass (estimated beforehand,
:class:`PostFitCost`); set-up and sampling get the rest."""

FIT_OPTIMISATION_SHARE = 2 / 3
"""Of the fit's time, the most the hyperparameter optimisation may take (0.4 of
the time left): with a small conditioning estimate (25×25) the optimisation
keeps this, and only an estimate over the rest (64×64) cuts it further."""

POST_FIT_SMOOTHING = 0.3
"""Weight of the newest measurement in :class:`PostFitCost`'s moving average."""


def fit_deadline_at(arrived: float, deadline_s: float, now: float) -> float:
    """When the fit of a job's inline shape must end (``time.monotonic()`` instants).

    ``FIT_DEADLINE_SHARE`` of the deadline's time left when the fit starts: what
    the request's parsing, validation and store write took (a 1,000-grasp body:
    0.1–0.4 s on a loaded host) is not taken from the fit alone. Counted from the
    arrival instead, it left a 1-s plan of 1,000 grasps no budget at all, and a fit
    cut to its fixed stages named an arm 5 % short of the best in half the calls
    (against the full fit's ground truth) where the full fit did in 2 of 10.
    """
    return now + FIT_DEADLINE_SHARE * max(0.0, arrived + deadline_s - now)


PROVISIONAL_SHAPES = 64
"""Cut-short fits kept (newest first) for calls that arrive before the full fit lands."""

# matplotlib's pyplot keeps global state: one picture at a time.
_RENDER_LOCK = threading.Lock()


def canonical_json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def shape_id(body: ShapeCreate) -> str:
    """Content address of a shape request: ``shp_`` + 24 hex digits of SHA-256."""
    digest = hashlib.sha256(canonical_json(body.model_dump(mode="json")).encode()).hexdigest()
    return f"shp_{digest[:24]}"


def check_shape_limits(settings: Settings, body: ShapeCreate, prefix: str) -> None:
    """A size :class:`LimitExceeded` for a workspace or training set over the limits
    (checked before any numpy work)."""
    obs = body.observations
    field = f"{prefix}.observations"
    if obs.cells > settings.max_grid_cells:
        name = "sdf" if isinstance(obs, GridObservationsIn) else "workspace.size"
        raise LimitExceeded(
            f"{field}.{name}",
            f"{obs.cells} workspace cells exceed the limit of {settings.max_grid_cells}",
            size=True,
        )
    if isinstance(obs, GridObservationsIn):
        n = obs.cells if obs.observed is None else sum(sum(r) for r in obs.observed)
        name = "observed"
    else:
        n = len(obs.points)
        name = "points"
    if n > settings.max_training_points:
        raise LimitExceeded(
            f"{field}.{name}",
            f"{n} observed cells or points exceed the limit of "
            f"{settings.max_training_points} (the GPIS costs O(N³))",
            size=True,
        )


def to_core_observations(
    obs: GridObservationsIn | PointObservationsIn, prefix: str
) -> GridObservations | PointObservations:
    """Validate wire observations into the core's (``ValidationError`` names the field)."""
    with field_prefix(prefix):
        if isinstance(obs, GridObservationsIn):
            return GridObservations.create(
                obs.sdf, obs.origin, obs.resolution, observed=obs.observed, noise=obs.noise
            )
        return PointObservations.create(
            obs.points, obs.values, obs.workspace.model_dump(), noise=obs.noise
        )


def _gpis_for(spec: GPSpec | None) -> GPIS:
    if spec is None:
        return GPIS(seed=FIT_SEED)
    mean = None if spec.mean is None else spec.mean.model_dump(exclude_none=True)
    return GPIS(
        mean=mean,
        variance=spec.variance,
        lengthscale=spec.lengthscale,
        noise_floor=spec.noise_floor,
        seed=FIT_SEED,
    )


@dataclass
class FittedShape:
    """A shape ready for jobs: the conditioned GPIS and its mass properties."""

    id: str
    gpis: GPIS
    center_of_mass: np.ndarray
    torque_scale: float
    observed: np.ndarray | None  # grid form: which cells were measured (for pictures)
    fit: dict[str, Any] | None = None  # FitReport.to_dict() of a fit made here, else None

    @property
    def cut_short(self) -> bool:
        """The hyperparameter fit stopped at its time budget: not the shape's full fit."""
        return bool(self.fit and self.fit.get("cut_short"))


class PostFitCost:
    """Wall seconds a fit spends after its hyperparameter optimisation, learned online.

    The conditioning on every training point and the centre of mass are not
    bounded by the optimisation's time budget, so a job's fit share of its
    deadline would be overrun by them. Their cost grows with the training set
    and with the host's load: an exponential moving average per half-octave of
    training points (``POST_FIT_SMOOTHING``) of what the last fits of that size
    took, which the next budgeted fit subtracts from its budget. A size never
    seen uses the nearest seen size's figure scaled by the size ratio (0 before
    any fit).
    """

    def __init__(self) -> None:
        self._by_size: dict[int, float] = {}
        self._lock = threading.Lock()  # fits run in worker threads

    @staticmethod
    def _bucket(points: int) -> int:
        return round(2 * math.log2(max(points, 1)))

    def estimate(self, points: int) -> float:
        """Seconds expected after the optimisation of a fit on ``points`` training points."""
        b = self._bucket(points)
        with self._lock:
            if b in self._by_size:
                return self._by_size[b]
            if not self._by_size:
                return 0.0
            near = min(self._by_size, key=lambda k: abs(k - b))
            return self._by_size[near] * 2 ** ((b - near) / 2)

    def record(self, points: int, seconds: float) -> None:
        b = self._bucket(points)
        with self._lock:
            old = self._by_size.get(b)
            self._by_size[b] = (
                seconds if old is None else old + POST_FIT_SMOOTHING * (seconds - old)
            )


def _finite(value: Any) -> bool:
    try:
        return bool(np.all(np.isfinite(np.asarray(value, dtype=float))))
    except (TypeError, ValueError):
        return False


def _fit(
    sid: str,
    body: ShapeCreate,
    record: dict[str, Any] | None,
    prefix: str,
    fit_deadline: float | None = None,
    post_fit: PostFitCost | None = None,
) -> tuple[FittedShape, dict[str, Any]]:
    """Fit (or, given a stored ``record``, rebuild) one shape; runs in a worker thread.

    ``fit_deadline`` (``time.monotonic()``) bounds the whole fit: of the time
    left when this thread starts (after any wait for a fit slot) the
    hyperparameter optimisation gets ``FIT_OPTIMISATION_SHARE``, or less where
    ``post_fit``'s estimate of the conditioning and centre of mass after it
    needs more of the rest; each fit's measured cost after the optimisation is
    recorded in ``post_fit``.
    """
    obs = to_core_observations(body.observations, prefix)
    t0 = time.perf_counter()
    budget = None
    points = 0
    if fit_deadline is not None:
        points = obs.training_set()[0].shape[0]
        after = 0.0 if post_fit is None else post_fit.estimate(points)
        left = fit_deadline - time.monotonic()
        budget = max(0.0, min(FIT_OPTIMISATION_SHARE * left, left - after))
    report = None
    try:
        if record is not None:
            gpis = GPIS.from_params(record["gp"], seed=FIT_SEED).fit(obs)
            com = np.asarray(record["center_of_mass"], dtype=float)
            rho = float(record["torque_scale"])
        else:
            with field_prefix(prefix):
                gpis = _gpis_for(body.gp).fit(obs, time_budget_s=budget)
            if gpis.fit_report_ is not None:
                report = gpis.fit_report_.to_dict()
            mp = mass_properties(gpis)
            com, rho = mp.center_of_mass, float(mp.torque_scale)
            if report is not None:
                # Conditioning and centre of mass: what the optimisation's budget left out.
                report["post_fit_s"] = max(0.0, time.perf_counter() - t0 - report["seconds"])
                if post_fit is not None and budget is not None:
                    post_fit.record(points, report["post_fit_s"])
    except ValidationError:
        raise
    except (GraspBanditError, ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
        raise InvalidRequest(
            f"the GPIS could not be fitted to these observations ({type(exc).__name__}: {exc})",
            [(f"{prefix}.observations", str(exc) or type(exc).__name__)],
            code="fit_failed",
        ) from None
    seconds = time.perf_counter() - t0
    gp = gpis.params_.to_dict()
    if not (
        _finite([gp["variance"], gp["lengthscale"], gp["noise_floor"]])
        and _finite(com)
        and np.isfinite(rho)
        and rho > 0
    ):
        raise InvalidRequest(
            "the GPIS fit to these observations is not finite (check their scale)",
            [(f"{prefix}.observations", "non-finite fit")],
            code="fit_failed",
        )
    observed = obs.observed if isinstance(obs, GridObservations) else None
    fitted = FittedShape(sid, gpis, com, rho, observed, report)
    out = record or {
        "fit": report,
        "gp": gp,
        "center_of_mass": com.tolist(),
        "torque_scale": rho,
        "workspace": obs.workspace.to_dict(),
        "training_points": int(gpis.X_train_.shape[0]),
        "log_marginal_likelihood": float(gpis.log_marginal_likelihood_value_),
        "fit_seconds": seconds,
    }
    return fitted, out


class ShapeService:
    """Creates, caches and draws shapes."""

    def __init__(self, store: Store, settings: Settings, metrics: Metrics, db: StoreThread) -> None:
        self.store = store
        self.db = db
        self.settings = settings
        self.metrics = metrics
        self._cache: collections.OrderedDict[str, FittedShape] = collections.OrderedDict()
        self._inflight: dict[str, asyncio.Task[FittedShape]] = {}  # full fits under way
        # Cut-short fits by shape id, used only until the shape's full fit lands.
        self._provisional: collections.OrderedDict[str, FittedShape] = collections.OrderedDict()
        self._fits = asyncio.Semaphore(settings.max_concurrent_fits)
        self.post_fit = PostFitCost()  # what a budgeted fit leaves for the conditioning

    # ----------------------------------------------------------- creation
    def prepare(self, body: ShapeCreate, prefix: str) -> str:
        """Limits and validation of a shape request (cheap); returns its id."""
        check_shape_limits(self.settings, body, prefix)
        if body.gp is not None:
            with field_prefix(prefix):
                _gpis_for(body.gp)  # parameter checks only
        to_core_observations(body.observations, prefix)
        return shape_id(body)

    async def ensure(
        self, owner: str, body: ShapeCreate, prefix: str = "body"
    ) -> tuple[ShapeRow, bool]:
        """The shape of ``body``, fitted now or found; returns ``(row, cached)``."""
        sid = self.prepare(body, prefix)
        row = await self.db(self.store.get_shape, sid)
        if row is not None:
            self.metrics.shape_cache.labels("hit").inc()
            await self.db(self.store.add_shape_owner, sid, owner)
            return row, True
        await self._fitted(sid, body, None, prefix, owner)
        row = await self.db(self.store.get_shape, sid)
        assert row is not None
        return row, False

    async def for_job(
        self, owner: str, body: ShapeCreate, prefix: str, fit_deadline: float | None
    ) -> tuple[FittedShape, str]:
        """The fitted shape of a job's inline ``body``, its fit ending by ``fit_deadline``.

        Returns ``(fitted, source)``, ``source`` one of ``found`` (cached, stored, or
        another call's full fit), ``fitted`` (by this call) and ``provisional``.

        ``fit_deadline`` is a ``time.monotonic()`` instant (None: no bound, the full
        fit). Found shapes are returned at once; a full fit under way is awaited
        until ``fit_deadline``; then the provisional (cut-short) fit of an earlier
        call is used if there is one, and the shape's full fit is started in the
        background; otherwise the shape is fitted within the time left. A fit cut
        short is returned (``FittedShape.cut_short``) and kept as provisional; only
        a full fit is stored.
        """
        sid = self.prepare(body, prefix)
        hit = self._cache.get(sid)
        row = None if hit is not None else await self.db(self.store.get_shape, sid)
        if hit is not None or row is not None:
            self.metrics.shape_cache.labels("hit").inc()
            await self.db(self.store.add_shape_owner, sid, owner)
            return (hit if hit is not None else await self.fitted(sid)), "found"
        if fit_deadline is None:
            found = sid in self._inflight
            fitted = await self._fitted(sid, body, None, prefix, owner)
            return fitted, "found" if found else "fitted"
        task = self._inflight.get(sid)
        provisional = self._provisional.get(sid)
        if task is not None:
            wait = max(0.0, fit_deadline - time.monotonic())
            try:
                fitted = await asyncio.wait_for(asyncio.shield(task), wait)
            except TimeoutError:
                pass
            else:
                await self.db(self.store.add_shape_owner, sid, owner)
                return fitted, "found"
        if provisional is not None:
            # A second call with these observations: they are reused, so their full fit
            # is worth finishing (in the background; a robot that sends a new view on
            # every call never pays for it).
            self._finish_in_background(sid, body, prefix, owner)
            self.metrics.shape_cache.labels("provisional").inc()
            return provisional, "provisional"
        async with self._fits:
            fitted, rec = await asyncio.to_thread(
                _fit, sid, body, None, prefix, fit_deadline, self.post_fit
            )
        if not fitted.cut_short:
            await self._keep(sid, body, fitted, rec, owner)
            return fitted, "fitted"
        self.metrics.shape_cache.labels("cut_short").inc()
        self._provisional[sid] = fitted
        while len(self._provisional) > PROVISIONAL_SHAPES:
            self._provisional.popitem(last=False)
        return fitted, "fitted"

    def _finish_in_background(
        self, sid: str, body: ShapeCreate, prefix: str, owner: str | None
    ) -> None:
        """Start the full fit of a shape whose fit was cut short (once)."""
        if sid in self._inflight:
            return
        task = asyncio.create_task(
            self._fit(sid, body, None, prefix, owner), name=f"full fit {sid}"
        )
        self._inflight[sid] = task
        task.add_done_callback(lambda t: self._full_fit_done(sid, t))

    def _full_fit_done(self, sid: str, task: asyncio.Task[FittedShape]) -> None:
        self._inflight.pop(sid, None)
        self._provisional.pop(sid, None)
        if not task.cancelled() and task.exception() is not None:
            log.warning("background full fit of %s failed: %s", sid, task.exception())

    async def fitted(self, sid: str) -> FittedShape:
        """The fitted shape ``sid`` from memory, or rebuilt from its stored record."""
        hit = self._cache.get(sid)
        if hit is not None:
            self._cache.move_to_end(sid)
            return hit
        row = await self.db(self.store.get_shape, sid)
        if row is None:
            raise NotFound("shape", sid)
        return await self._fitted(
            sid, ShapeCreate.model_validate(row.request), row.record, "shape", None
        )

    async def _fitted(
        self,
        sid: str,
        body: ShapeCreate,
        record: dict[str, Any] | None,
        prefix: str,
        owner: str | None,
    ) -> FittedShape:
        hit = self._cache.get(sid)
        if hit is None:
            task = self._inflight.get(sid)
            if task is None:
                # Its own task: a caller that gives up (a cancelled job) does not cancel a
                # fit that other callers of the same shape wait for.
                task = asyncio.create_task(
                    self._fit(sid, body, record, prefix, owner), name=f"fit {sid}"
                )
                self._inflight[sid] = task
                task.add_done_callback(lambda _: self._inflight.pop(sid, None))
            hit = await asyncio.shield(task)
        else:
            self._cache.move_to_end(sid)
        if owner is not None:
            await self.db(self.store.add_shape_owner, sid, owner)
        return hit

    async def _fit(
        self,
        sid: str,
        body: ShapeCreate,
        record: dict[str, Any] | None,
        prefix: str,
        owner: str | None,
    ) -> FittedShape:
        async with self._fits:
            fitted, rec = await asyncio.to_thread(_fit, sid, body, record, prefix)
        if record is None:
            await self._keep(sid, body, fitted, rec, owner)
        else:
            self.metrics.shape_cache.labels("refit").inc()
            self._remember(fitted)
        return fitted

    async def _keep(
        self,
        sid: str,
        body: ShapeCreate,
        fitted: FittedShape,
        rec: dict[str, Any],
        owner: str | None,
    ) -> None:
        """Store and cache a shape's full fit (never one cut short)."""
        assert not fitted.cut_short
        self.metrics.fit_seconds.observe(rec["fit_seconds"])
        self.metrics.shape_cache.labels("miss").inc()
        row = ShapeRow(
            id=sid, request=body.model_dump(mode="json"), record=rec, created_at=time.time()
        )
        await self.db(self.store.put_shape, row, owner or "")
        self._provisional.pop(sid, None)
        self._remember(fitted)

    def _remember(self, fitted: FittedShape) -> None:
        self._cache[fitted.id] = fitted
        self._cache.move_to_end(fitted.id)
        while len(self._cache) > self.settings.shape_cache_size:
            self._cache.popitem(last=False)

    # --------------------------------------------------------------- reads
    async def get(self, sid: str, owner: str) -> ShapeRow:
        row = await self.db(self.store.get_shape, sid, owner)
        if row is None:
            raise NotFound("shape", sid)
        return row

    @staticmethod
    def to_out(row: ShapeRow, cached: bool = False) -> ShapeOut:
        rec = row.record
        return ShapeOut(
            id=row.id,
            gp=GPSpec.model_validate(rec["gp"]),
            center_of_mass=tuple(rec["center_of_mass"]),
            torque_scale=rec["torque_scale"],
            workspace=WorkspaceIn.model_validate(rec["workspace"]),
            training_points=rec["training_points"],
            created_at=row.created_at,
            cached=cached,
            fit_seconds=rec.get("fit_seconds"),
            log_marginal_likelihood=rec.get("log_marginal_likelihood"),
        )

    async def render(
        self, sid: str, grasps: list[np.ndarray], labels: list[str], samples: int
    ) -> tuple[bytes, int]:
        """The GPIS picture as PNG; returns ``(png, sampled outlines drawn)``.

        Sampled outlines need the joint posterior over every workspace cell
        (O(cells³)); above ``max_image_cells`` only the mean outline is drawn.
        """
        from graspbandit.workers.render import render_png  # matplotlib: load on first use

        fitted = await self.fitted(sid)
        rows, cols = fitted.gpis.workspace_.size
        if rows * cols > self.settings.max_image_cells:
            samples = 0

        def draw() -> bytes:
            with _RENDER_LOCK:
                return render_png(
                    fitted.gpis,
                    center_of_mass=fitted.center_of_mass,
                    grasps=grasps,
                    labels=labels or None,
                    shape_samples=samples,
                    observed=fitted.observed,
                    rng=np.random.default_rng(0),
                )

        async with self._fits:
            return await asyncio.to_thread(draw), samples
