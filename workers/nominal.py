"""Nominal grasp quality: each plan's Ferrari–Canny quality on the posterior-mean shape.

A robot's call brings new grasps on every call, and under a deadline not every
arm's line distributions may be built before the answer is due
(:mod:`graspbandit.service.availability`). The arms built first are the ones
the bandit can sample longest, so they should be the promising ones. The
*nominal quality* of a plan ranks them: the SPEC §5 quality of the grasp on the
posterior **mean** SDF, with the SPEC §3 contact rule applied to the mean
along each line of action, the inward normal of the mean's gradient there,
and the friction distribution's mean.

It is not ``E[Q]`` (the quality of the mean shape is not the mean quality),
and the bandit never uses it as a reward: it only orders the set-up. On the
generated objects of ``bench/bench_robot.py`` (1,000 random plans each, 10
objects) its correlation with the exact-route ``E[Q]`` was 0.72–0.97 and the
best arm ranked 0–27 of 1,000 (an arm within 5 % of the best: 0–10).

Cost: the mean is predicted once on a grid over the lines' bounding box
(spacing a third of the kernel lengthscale, at most :data:`MAX_GRID` points a
side) and interpolated bilinearly along the lines, with the gradient from the
grid's central differences: at most ``MAX_GRID²`` kernel rows whatever the
number of plans (20–30 ms CPU for 1,000 plans at 25×25 on a loaded host),
against a predict per line point (``P·m·L`` rows) for the exact mean. The
values differ from that exact-mean computation by a few per cent (median 9 %
relative on force-closure plans of a star object, ranks correlated 0.95+),
which an order does not notice.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspbandit.workers.gpis import GPIS
from graspbandit.workers.lines import apply_contact_rule, discretise_lines
from graspbandit.workers.quality import ferrari_canny

__all__ = [
    "GRID_STEP_LENGTHSCALES",
    "MAX_GRID",
    "nominal_order",
    "nominal_order_of",
    "nominal_quality",
]

MAX_GRID = 96
"""Most grid points a side on which the posterior mean is predicted."""

GRID_STEP_LENGTHSCALES = 1 / 3
"""Grid spacing, in kernel lengthscales (bilinear error about (h/l)²/8 of the SDF's scale)."""

_PREDICT_ROWS = 4096  # points per predict call (bounds the kernel block's memory)


class _MeanGrid:
    """The posterior mean on a regular grid, interpolated bilinearly."""

    def __init__(self, gpis: GPIS, lo: NDArray[np.float64], hi: NDArray[np.float64]) -> None:
        ell = float(gpis.params_.lengthscale)
        span = np.maximum(hi - lo, 1e-12)
        n = np.clip(np.ceil(span / (GRID_STEP_LENGTHSCALES * ell)).astype(int) + 1, 3, MAX_GRID)
        self.lo = lo
        self.step = span / (n - 1)
        self.n = n
        xs = lo[0] + self.step[0] * np.arange(n[0])
        ys = lo[1] + self.step[1] * np.arange(n[1])
        pts = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
        f = np.concatenate(
            [gpis.predict(pts[i : i + _PREDICT_ROWS]) for i in range(0, len(pts), _PREDICT_ROWS)]
        )
        self.f = f.reshape(n[0], n[1])
        gx, gy = np.gradient(self.f, self.step[0], self.step[1])
        self.g = np.stack([gx, gy], axis=-1)

    def _weights(
        self, p: NDArray[np.float64]
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64], NDArray[np.float64]]:
        u = np.clip((p - self.lo) / self.step, 0.0, self.n - 1.000001)
        i = np.floor(u).astype(np.intp)
        t = u - i
        return i[..., 0], i[..., 1], t[..., 0], t[..., 1]

    def values(self, p: NDArray[np.float64], table: NDArray[np.float64]) -> NDArray[np.float64]:
        """Bilinear interpolation of the grid-shaped ``table`` at points ``p`` (..., 2)."""
        i, j, tx, ty = self._weights(p)
        if table.ndim == 3:
            tx, ty = tx[..., None], ty[..., None]
        return (
            (1 - tx) * (1 - ty) * table[i, j]
            + tx * (1 - ty) * table[i + 1, j]
            + (1 - tx) * ty * table[i, j + 1]
            + tx * ty * table[i + 1, j + 1]
        )


def nominal_quality(
    gpis: GPIS,
    plans: list[NDArray[np.float64]],
    *,
    line_points: int,
    center_of_mass: NDArray[np.float64],
    torque_scale: float,
    friction: float,
) -> NDArray[np.float64]:
    """Ferrari–Canny quality of every plan on the posterior-mean shape, shape (P,).

    Parameters
    ----------
    gpis : GPIS
        Fitted GPIS.
    plans : list of ndarray of shape (m_i, 2, 2)
        Validated grasp plans.
    line_points : int
        Points per line of action (the contact rule's discretisation, SPEC §3).
    center_of_mass, torque_scale :
        The job's (SPEC §4).
    friction : float
        Friction coefficient (the mean of the job's friction distribution).
    """
    if not plans:
        return np.empty(0)
    lines = np.concatenate(plans, axis=0)
    pts = discretise_lines(lines, line_points)  # (n, L, 2)
    flat = pts.reshape(-1, 2)
    grid = _MeanGrid(gpis, flat.min(axis=0), flat.max(axis=0))
    f = grid.values(pts, grid.f)  # (n, L)
    hit, _, _, contact = apply_contact_rule(pts, f)
    g = grid.values(contact, grid.g)  # (n, 2)
    norm = np.hypot(g[:, 0], g[:, 1])
    valid = hit & (norm > 0)
    normals = np.where(valid[:, None], -g / np.where(valid, norm, 1.0)[:, None], 0.0)
    m_of = np.array([len(p) for p in plans])
    start = np.concatenate([[0], np.cumsum(m_of)[:-1]])
    out = np.zeros(len(plans))
    for m in np.unique(m_of).tolist():
        arms = np.nonzero(m_of == m)[0]
        rows = (start[arms][:, None] + np.arange(m)).ravel()
        out[arms] = ferrari_canny(
            contact[rows].reshape(-1, m, 2),
            normals[rows].reshape(-1, m, 2),
            valid[rows].reshape(-1, m),
            center_of_mass,
            torque_scale,
            friction,
        )
    return out


def nominal_order(quality: NDArray[np.float64]) -> NDArray[np.int64]:
    """Arms by nominal quality, best first; ties (e.g. the many 0s) keep index order."""
    q = np.asarray(quality, dtype=float)
    return np.lexsort((np.arange(q.size), -q)).astype(np.int64)


def nominal_order_of(evaluator: Any) -> NDArray[np.int64]:
    """:func:`nominal_order` of a :class:`~graspbandit.workers.evaluator.GraspEvaluator`'s
    arms (its cached :meth:`nominal_quality`)."""
    return nominal_order(evaluator.nominal_quality())
