"""Expected centre of mass and torque scale of the uncertain shape (SPEC §4).

Only the cells near the surface need the posterior standard deviation. Where
``|μ(x)| ≥ TAIL_SDS · σ̄(x)`` for an upper bound ``σ̄ ≥ σ``, the occupancy
``Φ(-μ/σ)`` is within ``Φ(-TAIL_SDS)`` (6e-16) of the indicator ``μ(x) < 0``,
so it is taken as that indicator and σ is never computed there. The bound is
the posterior of the same GP conditioned on the cell's
:data:`BOUND_NEIGHBOURS` nearest training points only (conditioning on fewer
points never lowers the variance), plus a slack that covers the low-rank
route's own error: a batch of 4×4 solves, against one whitened kernel column
per cell for σ itself. Most cells of a 64×64 workspace are far from the
surface (56–72 % skipped on the bundled objects); where the basis is large this
halves the centre of mass's CPU time (tape_roll at 64×64: 106 → 60 ms), where
it is small the kernel block dominates and little changes. One kernel block
per chunk of cells serves both the mean and σ. The torque scale needs no σ at
all: ``P(x) ≥ ½`` is ``μ(x) ≤ 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import ndtr

from graspbandit.workers.gpis import GPIS
from graspbandit.workers.kernel import se_kernel

__all__ = [
    "BOUND_NEIGHBOURS",
    "TAIL_SDS",
    "MassProperties",
    "mass_properties",
    "occupancy_probability",
    "posterior_sd_bound",
]

TAIL_SDS = 8.0
"""Cells with ``|μ| ≥ TAIL_SDS · σ̄`` take the indicator: off by at most Φ(-8) = 6.2e-16."""

BOUND_NEIGHBOURS = 4
"""Training points the standard-deviation bound conditions on (nearest first)."""

BOUND_SLACK = 1e-6
"""Added to the bound's variance, as a share of the prior variance: the low-rank
route's variance may exceed the exact one by the neglected covariance (at most
1e-12 of the prior variance per training point, module :mod:`~graspbandit.workers.lowrank`)."""

_CHUNK = 4096  # cells per predict call (bounds the kernel block's memory)


def posterior_sd_bound(gpis: GPIS, X: np.ndarray) -> np.ndarray:
    """An upper bound on the latent posterior standard deviation at points X, shape (n,).

    The exact posterior variance given each point's :data:`BOUND_NEIGHBOURS`
    nearest training points, plus ``BOUND_SLACK`` of the prior variance. Where
    those small systems cannot be solved (duplicate points with no noise) the
    prior standard deviation, which bounds every posterior one.
    """
    p = gpis.params_
    s2, ell = float(p.variance), float(p.lengthscale)
    Xt = gpis.X_train_
    X = np.asarray(X, dtype=float)
    k = min(BOUND_NEIGHBOURS, Xt.shape[0])
    dist, idx = cKDTree(Xt).query(X, k=k)
    dist, idx = dist.reshape(len(X), k), idx.reshape(len(X), k)
    P = Xt[idx]  # (n, k, 2)
    d2 = np.sum((P[:, :, None, :] - P[:, None, :, :]) ** 2, axis=-1)  # (n, k, k)
    K = s2 * np.exp(-0.5 * d2 / ell**2)
    diag = np.arange(k)
    K[:, diag, diag] += gpis.noise_[idx]
    kx = s2 * np.exp(-0.5 * dist**2 / ell**2)  # (n, k)
    try:
        sol = np.linalg.solve(K, kx[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return np.full(len(X), np.sqrt(s2))
    var = s2 - np.einsum("nk,nk->n", kx, sol)
    if not np.all(np.isfinite(var)):
        return np.full(len(X), np.sqrt(s2))
    return np.sqrt(np.clip(var, 0.0, s2) + BOUND_SLACK * s2)


def _occupancy(mu: np.ndarray, sd: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        p = ndtr(-mu / sd)
    return np.where(sd > 0, p, 0.5 * (1.0 - np.sign(mu)))


def occupancy_probability(gpis: GPIS, *, exact: bool = False) -> np.ndarray:
    """``P(x) = Φ(-μ(x)/σ(x))`` on every workspace cell, shape (rows, cols).

    σ is the latent posterior standard deviation (no measurement noise); where
    σ is 0 the probability is the indicator ``μ(x) < 0`` (½ on the surface).
    Cells with ``|μ| ≥ TAIL_SDS · σ̄`` (:func:`posterior_sd_bound`) take the
    indicator, within Φ(-8) = 6e-16 of ``Φ(-μ/σ)``; ``exact=True`` computes σ
    on every cell (the reference the tests compare against).
    """
    ws = gpis.workspace_
    X = ws.cell_centers()
    n = X.shape[0]
    if exact:
        out = np.empty(n)
        for i in range(0, n, _CHUNK):
            mu, sd = gpis.predict(X[i : i + _CHUNK], return_std=True)
            out[i : i + _CHUNK] = _occupancy(mu, sd)
        return out.reshape(ws.size)
    p, b = gpis.params_, gpis.basis_
    bound = posterior_sd_bound(gpis, X)
    out = np.empty(n)
    for i in range(0, n, _CHUNK):
        # One kernel block per chunk serves the mean of every cell and σ of the near ones
        # (what GPIS.predict computes, without a second block for the near cells).
        Xc = X[i : i + _CHUNK]
        Ks = se_kernel(Xc, b.points, p.variance, p.lengthscale)  # (c, M)
        mu = p.mean(Xc) + Ks @ b.alpha
        near = np.abs(mu) < TAIL_SDS * bound[i : i + _CHUNK]
        occ = (mu < 0).astype(float)
        if near.any():
            V = b.whiten(Ks[near].T)  # (r, c_near)
            sd = np.sqrt(np.maximum(p.variance - np.einsum("ij,ij->j", V, V), 0.0))
            occ[near] = _occupancy(mu[near], sd)
        out[i : i + _CHUNK] = occ
    return out.reshape(ws.size)


@dataclass(frozen=True)
class MassProperties:
    """Attributes
    ----------
    center_of_mass : ndarray of shape (2,)
        ``z = Σ x P(x) / Σ P(x)`` (paper Eq. 16), metres.
    torque_scale : float
        ρ: largest ``|x - z|`` over cells with ``P(x) ≥ 0.5``, else half the diagonal.
    occupancy : ndarray of shape (rows, cols)
        ``P(x)``.
    """

    center_of_mass: np.ndarray
    torque_scale: float
    occupancy: np.ndarray


def mass_properties(gpis: GPIS, *, exact: bool = False) -> MassProperties:
    """Centre of mass and torque scale of a fitted GPIS (SPEC §4).

    ``exact=True``: σ on every cell (:func:`occupancy_probability`); the default
    differs from it by at most Φ(-8) = 6e-16 per cell's occupancy.
    """
    ws = gpis.workspace_
    P = occupancy_probability(gpis, exact=exact)
    X = ws.cell_centers()
    w = P.ravel()
    total = float(w.sum())
    # With nothing occupied at all the ratio is undefined; the workspace centre
    # is the only neutral choice.
    z = (w @ X) / total if total > 0 else X.mean(axis=0)
    inside = w >= 0.5
    if inside.any():
        rho = float(np.max(np.linalg.norm(X[inside] - z, axis=1)))
    else:
        rho = 0.5 * ws.diagonal
    if rho <= 0:
        rho = 0.5 * ws.diagonal
    return MassProperties(center_of_mass=z, torque_scale=rho, occupancy=P)
