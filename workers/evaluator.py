"""The arms of one job: a fitted GPIS, its grasp plans and their reward sampler.

:class:`GraspEvaluator` is what a worker holds for a job. ``pull`` draws
grasps ``g ~ p(g | Γ_i)`` for a batch of arms and returns their Ferrari–Canny
qualities (SPEC §3–6). The line distributions of an arm are built on its first
pull and kept in a :class:`LineCache`, so an arm's set-up cost is paid once.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np

from graspbandit.workers.errors import ValidationError
from graspbandit.workers.gpis import GPIS, SETUP_ROUTES, GPParams
from graspbandit.workers.lines import (
    DEFAULT_LINE_POINTS,
    LineDistributions,
    build_line_distributions,
    sample_contacts,
)
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.nominal import nominal_quality
from graspbandit.workers.observations import GridObservations, PointObservations, as_finite_array
from graspbandit.workers.quality import ferrari_canny, quality_upper_bound
from graspbandit.workers.uncertainty import FrictionDist, Perturbation, sample_copies

__all__ = ["DEFAULT_FRICTION", "GraspEvaluator", "build_evaluator", "validate_plans"]

log = logging.getLogger(__name__)

DEFAULT_FRICTION = 0.5


def validate_plans(plans: Any, field: str = "grasps") -> list[np.ndarray]:
    """Validate grasp plans into a list of arrays of shape (m_i, 2, 2), m_i ≥ 2.

    ``plans`` is an array (G, m, 2, 2) or a sequence of per-plan line lists.
    """
    if isinstance(plans, np.ndarray) and plans.ndim == 4:
        seq: Sequence[Any] = list(plans)
    else:
        seq = plans
    if len(seq) == 0:
        raise ValidationError(field, "needs at least one grasp plan")
    fast = _regular_plans(seq)
    if fast is not None:
        return fast
    out = []
    for i, plan in enumerate(seq):
        arr = as_finite_array(plan, f"{field}[{i}].lines")
        if arr.ndim != 3 or arr.shape[1:] != (2, 2):
            raise ValidationError(
                f"{field}[{i}].lines",
                f"must be a list of lines [[ax, ay], [bx, by]], got shape {arr.shape}",
            )
        if arr.shape[0] < 2:
            raise ValidationError(
                f"{field}[{i}].lines",
                f"a grasp plan needs at least 2 lines of action, got {arr.shape[0]}",
            )
        if np.any(np.all(arr[:, 0] == arr[:, 1], axis=1)):
            raise ValidationError(f"{field}[{i}].lines", "a line of action has a == b")
        out.append(arr)
    return out


def _regular_plans(seq: Any) -> list[np.ndarray] | None:
    """The plans of ``seq`` when they all have the same number of lines and pass every
    check, as views of one (G, m, 2, 2) array (1,000 plans: one conversion instead of
    1,000); None otherwise, and :func:`validate_plans` checks them one by one to name
    the first bad one."""
    try:
        whole = np.asarray(seq, dtype=float)
    except (ValueError, TypeError):
        return None
    if whole.ndim != 4 or whole.shape[1] < 2 or whole.shape[2:] != (2, 2):
        return None
    if not np.all(np.isfinite(whole)) or np.any(np.all(whole[:, :, 0] == whole[:, :, 1], axis=2)):
        return None
    return list(whole)


class LineCache:
    """Line distributions of the arms built so far, stored for fast batched access.

    All lines share one padded rank so any subset stacks without copying
    per-line arrays around; the pad grows when a line of higher rank arrives.
    """

    def __init__(self) -> None:
        self.dist: LineDistributions | None = None
        self.index: dict[int, int] = {}  # global line id -> row in dist

    def __contains__(self, line: int) -> bool:
        return line in self.index

    def add(self, line_ids: np.ndarray, dist: LineDistributions) -> None:
        start = 0 if self.dist is None else self.dist.factor.shape[0]
        parts = [dist] if self.dist is None else [self.dist, dist]
        self.dist = LineDistributions.concatenate(parts)
        for j, lid in enumerate(line_ids.tolist()):
            self.index[lid] = start + j

    def rows(self, line_ids: np.ndarray) -> np.ndarray:
        return np.fromiter(
            (self.index[i] for i in line_ids.tolist()), dtype=np.intp, count=line_ids.size
        )

    @property
    def nbytes(self) -> int:
        return 0 if self.dist is None else self.dist.nbytes


class GraspEvaluator:
    """Reward sampler over a fixed set of grasp plans (the arms of a job).

    Parameters
    ----------
    gpis : GPIS
        Fitted GPIS.
    plans : list of ndarray of shape (m_i, 2, 2)
        Grasp plans (validated by :func:`validate_plans`).
    friction : float or FrictionDist or dict
        Friction coefficient mu ≥ 0, or its distribution (drawn per sample).
    line_points : int
        Points per line of action (SPEC §3).
    center_of_mass : ndarray of shape (2,) or None
        Override of the expected centre of mass (SPEC §4).
    torque_scale : float or None
        Override of ρ.
    rank_rtol : float
        Eigen truncation of the line covariance (see :mod:`graspbandit.workers.lines`).
    perturbation : Perturbation or None
        Pose and finger noise: K perturbed copies of every plan are built and
        each sample draws one (see :mod:`graspbandit.workers.uncertainty`).
    setup : {"lowrank", "exact"} or None
        Set-up route of the line distributions (SPEC §3); default the GPIS's own
        ``setup`` (``lowrank``). :attr:`setup` holds the resolved name.
    """

    def __init__(
        self,
        gpis: GPIS,
        plans: list[np.ndarray],
        *,
        friction: float | FrictionDist | dict[str, Any] = DEFAULT_FRICTION,
        line_points: int = DEFAULT_LINE_POINTS,
        center_of_mass: np.ndarray | None = None,
        torque_scale: float | None = None,
        rank_rtol: float = 1e-10,
        perturbation: Perturbation | None = None,
        setup: str | None = None,
    ) -> None:
        if setup is not None and setup not in SETUP_ROUTES:
            raise ValidationError("setup", f"must be one of {list(SETUP_ROUTES)}, got {setup!r}")
        self.friction_dist = FrictionDist.of(friction)
        if line_points < 2:
            raise ValidationError("line_points", f"must be at least 2, got {line_points}")
        self.gpis = gpis
        self.plans = plans
        # A number stays a number (what the pool's spec and older callers read).
        self.friction = self.friction_dist.low if self.friction_dist.fixed else self.friction_dist
        self.perturbation = perturbation
        self.line_points = int(line_points)
        self.rank_rtol = rank_rtol
        self.setup = gpis.setup if setup is None else setup
        gpis.check_setup(self.setup)  # an exact route over the memory bound: refused now
        if center_of_mass is None or torque_scale is None:
            mp = mass_properties(gpis)
            center_of_mass = mp.center_of_mass if center_of_mass is None else center_of_mass
            torque_scale = mp.torque_scale if torque_scale is None else torque_scale
        com = as_finite_array(center_of_mass, "center_of_mass", ndim=1)
        if com.shape != (2,):
            raise ValidationError("center_of_mass", f"must be [x, y], got shape {com.shape}")
        if not np.isfinite(torque_scale) or torque_scale <= 0:
            raise ValidationError("torque_scale", f"must be positive, got {torque_scale}")
        self.center_of_mass = com
        self.torque_scale = float(torque_scale)
        self.arm_lines = [len(p) for p in plans]
        self.line_start = np.concatenate([[0], np.cumsum(self.arm_lines)[:-1]]).astype(np.intp)
        self.lines = np.concatenate(plans, axis=0)  # (total_lines, 2, 2)
        # Line id k·total + l is copy k of line l; without perturbation K = 1, copy 0 = the plan.
        self.copies = 1 if perturbation is None else perturbation.draws
        self.setup_lines = (
            self.lines
            if perturbation is None
            else perturbation.copies(self.lines, self.arm_lines, com).reshape(-1, 2, 2)
        )
        self.cache = LineCache()
        self._nominal: np.ndarray | None = None

    @property
    def num_arms(self) -> int:
        return len(self.plans)

    @property
    def reward_bound(self) -> float:
        """A-priori upper bound of any reward, ``sqrt(1 + mu_max²)`` (SPEC §5)."""
        return quality_upper_bound(self.friction_dist.upper)

    def nominal_quality(self) -> np.ndarray:
        """Each arm's quality on the posterior-mean shape, shape (A,); computed once.

        The planned lines, the friction distribution's mean; it orders the set-up
        (:mod:`graspbandit.workers.nominal`), it is never a reward.
        """
        if self._nominal is None:
            self._nominal = nominal_quality(
                self.gpis,
                self.plans,
                line_points=self.line_points,
                center_of_mass=self.center_of_mass,
                torque_scale=self.torque_scale,
                friction=self.friction_dist.expectation(lambda mu: mu),
            )
        return self._nominal

    def _line_ids(self, arms: np.ndarray) -> np.ndarray:
        return np.concatenate(
            [
                np.arange(self.line_start[a], self.line_start[a] + self.arm_lines[a])
                for a in arms.tolist()
            ]
        )

    def prepare(self, arms: np.ndarray) -> int:
        """Build the line distributions of ``arms`` not built yet; returns how many lines."""
        arms = self._check_arms(arms)
        ids = self._line_ids(arms) if arms.size else np.empty(0, np.intp)
        if self.copies > 1:
            ids = (np.arange(self.copies)[:, None] * len(self.lines) + ids).ravel()
        missing = np.unique([i for i in ids.tolist() if i not in self.cache])
        if missing.size:
            dist = build_line_distributions(
                self.gpis,
                self.setup_lines[missing],
                line_points=self.line_points,
                rank_rtol=self.rank_rtol,
                setup=self.setup,
            )
            self.cache.add(missing, dist)
        return int(missing.size)

    def _check_arms(self, arms: Any) -> np.ndarray:
        arms = np.asarray(arms, dtype=np.intp).ravel()
        if arms.size and (arms.min() < 0 or arms.max() >= self.num_arms):
            raise ValidationError("arms", f"arm indices must lie in [0, {self.num_arms})")
        return arms

    def sample_grasps(
        self, arms: np.ndarray, count: int, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Draw ``count`` grasps of each arm (all arms must have the same number of lines m).

        Returns
        -------
        contacts : ndarray of shape (A, count, m, 2)
        normals : ndarray of shape (A, count, m, 2)
        valid : ndarray of bool, shape (A, count, m)
        """
        arms = self._check_arms(arms)
        m = {self.arm_lines[a] for a in arms.tolist()}
        if len(m) != 1:
            raise ValidationError("arms", "sample_grasps needs arms with equal line counts")
        m = m.pop()
        self.prepare(arms)
        A = arms.size
        if self.perturbation is not None:
            ids = np.arange(self.copies)[:, None] * len(self.lines) + self._line_ids(arms)
            rows = self.cache.rows(ids.ravel()).reshape(self.copies, A, m)
            dist = self.cache.dist
            return sample_copies(
                lambda r, t: sample_contacts(dist, t, rng, rows=r), rows, count, rng
            )
        rows = self.cache.rows(self._line_ids(arms))
        c, n, v = sample_contacts(self.cache.dist, count, rng, rows=rows)
        # (A·m, count, ...) → (A, count, m, ...)
        c = c.reshape(A, m, count, 2).transpose(0, 2, 1, 3)
        n = n.reshape(A, m, count, 2).transpose(0, 2, 1, 3)
        v = v.reshape(A, m, count).transpose(0, 2, 1)
        return c, n, v

    def pull(self, arms: Any, counts: Any, rng: np.random.Generator) -> list[np.ndarray]:
        """Draw rewards: ``counts[i]`` qualities of arm ``arms[i]``.

        Parameters
        ----------
        arms : array_like of int, shape (A,)
        counts : array_like of int, shape (A,)
        rng : numpy.random.Generator

        Returns
        -------
        list of A ndarrays, the i-th of shape (counts[i],)
        """
        arms = self._check_arms(arms)
        counts = np.asarray(counts, dtype=np.intp).ravel()
        if counts.shape != arms.shape:
            raise ValidationError("counts", "must have one count per arm")
        if counts.size and counts.min() < 0:
            raise ValidationError("counts", "must be non-negative")
        out: list[np.ndarray] = [np.empty(0)] * arms.size
        m_of = np.asarray(self.arm_lines, dtype=np.intp)[arms] if arms.size else arms
        # Arms with the same (count, m) share one stacked draw: the hot path has
        # no Python loop over arms or samples.
        keys = np.stack([counts, m_of], axis=1) if arms.size else np.empty((0, 2), np.intp)
        for key in np.unique(keys, axis=0):
            count = int(key[0])
            sel = np.nonzero((keys == key).all(axis=1))[0]
            if count == 0:
                for i in sel.tolist():
                    out[i] = np.empty(0)
                continue
            c, n, v = self.sample_grasps(arms[sel], count, rng)
            A, _, m, _ = c.shape
            mu = self.friction_dist.draw(rng, A * count)  # after the shape draw: none when fixed
            q = ferrari_canny(
                c.reshape(A * count, m, 2),
                n.reshape(A * count, m, 2),
                v.reshape(A * count, m),
                self.center_of_mass,
                self.torque_scale,
                mu,
            )
            q = q.reshape(A, count)
            for j, i in enumerate(sel.tolist()):
                out[i] = q[j]
        return out

    def expected_quality(
        self, arms: Any, samples: int, rng: np.random.Generator, chunk: int = 500
    ) -> np.ndarray:
        """Monte-Carlo estimate of ``E[Q(Γ)]`` (Eq. 11) for each arm, shape (A,)."""
        arms = self._check_arms(arms)
        total = np.zeros(arms.size)
        done = 0
        while done < samples:
            step = min(chunk, samples - done)
            q = self.pull(arms, np.full(arms.size, step), rng)
            total += np.array([x.sum() for x in q])
            done += step
        return total / samples


def build_evaluator(
    observations: GridObservations | PointObservations,
    plans: Any,
    *,
    gp: GPParams | dict[str, Any] | None = None,
    friction: float | FrictionDist | dict[str, Any] = DEFAULT_FRICTION,
    line_points: int = DEFAULT_LINE_POINTS,
    center_of_mass: Any = None,
    torque_scale: float | None = None,
    seed: int = 0,
    perturbation: Perturbation | None = None,
    setup: str | None = None,
    **gpis_kwargs: Any,
) -> GraspEvaluator:
    """Fit a GPIS to ``observations`` (unless ``gp`` fixes it) and wrap ``plans`` as arms."""
    if isinstance(gp, (GPParams, dict)) and _complete(gp):
        gpis = GPIS.from_params(gp, seed=seed, **gpis_kwargs)
    elif isinstance(gp, dict):
        gpis = GPIS(
            mean=gp.get("mean"),
            variance=gp.get("variance"),
            lengthscale=gp.get("lengthscale"),
            noise_floor=gp.get("noise_floor"),
            seed=seed,
            **gpis_kwargs,
        )
    else:
        gpis = GPIS(seed=seed, **gpis_kwargs)
    gpis.fit(observations)
    return GraspEvaluator(
        gpis,
        validate_plans(plans),
        friction=friction,
        line_points=line_points,
        center_of_mass=center_of_mass,
        torque_scale=torque_scale,
        perturbation=perturbation,
        setup=setup,
    )


def _complete(gp: GPParams | dict[str, Any]) -> bool:
    if isinstance(gp, GPParams):
        return True
    return all(gp.get(k) is not None for k in ("mean", "variance", "lengthscale", "noise_floor"))
